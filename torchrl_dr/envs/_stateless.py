"""Specs, done flags, resets and seeding shared by the stateless simulator-shaped envs.

Both :class:`~torchrl_dr.envs.SimulatorEnv` (the true generative model P) and
:class:`~torchrl_dr.envs.GPModelEnv` (the learned nominal model P_f̂) expose the same keys
(docs/CONTRACTS.md): ``observation`` (the state s), ``action`` (in the simulator's action box),
``reward`` [..., 1], ``done``/``terminated``/``truncated`` [..., 1] (never terminated, truncated when
``step_count`` reaches the horizon H) and ``step_count`` [..., 1]. :class:`StatelessSimulatorEnvMixin`
holds that shared part once; the envs only add their transition (and extra observation entries).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data.tensor_specs import Bounded, Categorical, Composite, TensorSpec, Unbounded

__all__ = ["StatelessSimulatorEnvMixin"]


class StatelessSimulatorEnvMixin:
    """Mixin for a TorchRL env with a ``simulator`` attribute whose whole state is in the tensordict.

    The host class must be a TorchRL ``EnvBase`` (it uses ``batch_size``, ``device`` and the spec
    setters), set ``self.simulator`` before calling :meth:`_make_specs`, then call
    :meth:`_init_rng` (which sets ``self.rng``).
    """

    simulator: object
    rng: torch.Generator | None = None

    def _make_specs(self, extra_observations: dict[str, TensorSpec] | None = None) -> None:
        """Set observation/state/action/reward/done specs from the simulator's dims, box and dtype.

        Args:
            extra_observations: additional observation entries (e.g. the K next-state samples).
        """
        sim, shape, dtype, dev = self.simulator, self.batch_size, self.simulator.dtype, self.device
        obs = Unbounded(shape=(*shape, sim.state_dim), dtype=dtype, device=dev)
        count = Unbounded(shape=(*shape, 1), dtype=torch.int64, device=dev)
        entries = {"observation": obs, "step_count": count, **(extra_observations or {})}
        self.observation_spec = Composite(**entries, shape=shape, device=dev)
        self.state_spec = Composite(observation=obs.clone(), step_count=count.clone(), shape=shape, device=dev)
        low, high = sim.action_bounds
        self.action_spec = Bounded(
            low=low.expand(*shape, sim.action_dim),
            high=high.expand(*shape, sim.action_dim),
            shape=(*shape, sim.action_dim),
            dtype=dtype,
            device=dev,
        )
        self.reward_spec = Unbounded(shape=(*shape, 1), dtype=dtype, device=dev)
        flag = Categorical(2, shape=(*shape, 1), dtype=torch.bool, device=dev)
        self.full_done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=shape, device=dev
        )

    def _flags(self, step_count: torch.Tensor) -> dict[str, torch.Tensor]:
        """``done``/``terminated``/``truncated`` for a ``step_count`` (truncated at the horizon H)."""
        truncated = step_count >= self.simulator.horizon
        return {"done": truncated.clone(), "terminated": torch.zeros_like(truncated), "truncated": truncated}

    def _zero_step_count(self, shape: torch.Size) -> torch.Tensor:
        return torch.zeros(*shape, 1, dtype=torch.int64, device=self.device)

    def _next_step_count(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``step_count + 1`` (a tensordict without ``step_count`` counts from 0)."""
        step_count = tensordict.get("step_count", None)
        if step_count is None:
            step_count = self._zero_step_count(tensordict.batch_size)
        return step_count + 1

    def _reset_state(
        self, tensordict: TensorDictBase | None, set_state: bool, keys: tuple[str, ...] = ("observation",)
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The state and step count a reset starts from.

        With ``set_state`` the state is read from the first of ``keys`` present in ``tensordict``
        (validated: floating, trailing dim ds, finite, leading shape = the tensordict's batch shape)
        and ``step_count`` from the tensordict (0 when absent); otherwise the state is drawn from the
        simulator's initial-state distribution with the env's generator.

        Raises:
            ValueError: no state entry, or a state of the wrong shape or with NaN/inf values.
        """
        shape = tensordict.batch_size if tensordict is not None else self.batch_size
        sim = self.simulator
        if not set_state:
            state = sim.sample_initial_state(tuple(shape), generator=self.rng).to(self.device, sim.dtype)
            return state, self._zero_step_count(shape)
        key = next((k for k in keys if tensordict is not None and k in tensordict.keys()), None)
        if key is None:
            names = " (or ".join(repr(k) for k in keys) + ")" * (len(keys) - 1)
            raise ValueError(f"reset(set_state=True) needs an {names} entry in the tensordict")
        state = sim.validate_tensor(tensordict.get(key), key, sim.state_dim)
        if state.shape[:-1] != shape:
            raise ValueError(
                f"{key} has leading shape {tuple(state.shape[:-1])}, expected the tensordict batch shape {tuple(shape)}"
            )
        state = state.to(device=self.device, dtype=sim.dtype)
        step_count = tensordict.get("step_count", None)
        if step_count is None:
            step_count = self._zero_step_count(shape)
        else:
            step_count = step_count.to(device=self.device, dtype=torch.int64).reshape(*shape, 1)
        return state, step_count

    def _init_rng(self, seed: int | None) -> None:
        """Seeds the env's own generator (None: a seed drawn from torch's global generator)."""
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self.set_seed(seed)

    def _set_seed(self, seed: int | None) -> None:
        # a CPU generator on every device: the simulator draws s_0 on the CPU with it (the state is
        # then moved to the env's device), so every device starts from the same states
        rng = torch.Generator()
        rng.manual_seed(int(seed) if seed is not None else 0)
        self.rng = rng
