"""The learned GP model as a TorchRL environment (the nominal model P_f̂ of the paper).

Glossary (code name -> paper symbol):
    mode "mean"     -> s' = f̂_n(s, a) = μ_n(s, a) (deterministic)
    mode "sample"   -> s' ~ P_f̂(s, a) = N(μ_n(s, a), σ²I), σ = ``noise_std`` (normalised delta units)
    num_samples K   -> K draws s'_k ~ P_f̂(s, a) per step (for the robust losses' inner expectation)
    reward          -> the simulator's known r(s, a, s') (not learned)
    horizon         -> the simulator's H (``truncated`` when ``step_count`` reaches it)

The noise of P_f̂ is added to the *normalised* delta, i.e. σ in state units is σ·(high - low)/2 per
dimension; angles are wrapped after the noise is added. With ``include_model_std=True`` the
epistemic posterior variance is added, N(μ_n, (σ² + σ_n²(s, a)) I).

With ``project_to_state_box=True`` every predicted next state (and every K sample) is projected
coordinate-wise onto the state space S = ``simulator.state_bounds`` before the known reward is
computed on it. The paper's MDP lives on S and the true systems keep their states there (Pendulum
clips θ̇ to ±max_speed), but a GP learned from a few points extrapolates out of it (μ_n reaches
|θ̇| ≈ 14 on Pendulum with 60 MVR points), which pushes rewards below ``reward_bounds``. The
projection is counted, not silent: :attr:`GPModelEnv.num_projected` of
:attr:`GPModelEnv.num_predicted` predicted states were moved (:attr:`projected_fraction`).
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data.tensor_specs import Unbounded
from torchrl.envs.model_based import ModelBasedEnvBase

from torchrl_dr.envs._stateless import StatelessSimulatorEnvMixin
from torchrl_dr.envs.model_interface import GaussianDeltaModel
from torchrl_dr.envs.simulator import Simulator

__all__ = ["GPModelEnv"]

#: next-state rules of the learned env (``behavior.dataset.model_mode``).
MODEL_MODES = ("mean", "sample")
_MODES = MODEL_MODES


class GPModelEnv(StatelessSimulatorEnvMixin, ModelBasedEnvBase):
    """Stateless, batch-unlocked :class:`~torchrl.envs.model_based.ModelBasedEnvBase` on a learned model.

    The world model is a :class:`~torchrl_dr.envs.model_interface.GaussianDeltaModel` such as the
    GP (:class:`~torchrl_dr.models.GPDynamicsModel`, with the fast paths below) or any TensorDict module that reads ``observation`` / ``action`` and writes
    ``("next", "observation")``, e.g. a :class:`torchrl.modules.WorldModel` such as
    :func:`torchrl_dr.models.gp_world_model`; ``_step`` calls ``world_model(td)`` on it. Such a
    general world model is used as a deterministic model (``mode="mean"``, no K samples); its
    ``("next", "reward")``, when it writes one, is the reward unless ``project_to_state_box``
    moves the next state, in which case the simulator's known reward is computed on the projected
    state (as without a reward head).

    Keys follow docs/CONTRACTS.md and :class:`~torchrl_dr.envs.SimulatorEnv`: ``observation`` (the
    state s), ``action`` (clipped to the simulator's action box before prediction, as the simulator
    clips it), ``reward`` [..., 1], ``done``/``terminated``/``truncated`` [..., 1] (never terminated;
    truncated at the horizon), ``step_count`` [..., 1] (a tensordict without it counts from 0). With
    ``num_samples = K > 0`` every step also writes ``("next", "observation_samples")`` [..., K, ds]
    and ``("next", "reward_samples")`` [..., K, 1] (after a reset these hold K copies of the initial
    state and zero rewards, so that the specs hold on every step).

    Args:
        model: the learned world model: a GPDynamicsModel (f̂_n = μ_n; must hold data without
            pending targets) or any TensorDict module writing ``("next", "observation")``.
        simulator: supplies the reward r(s, a, s'), the horizon H, the initial-state distribution,
            the action box and the dtype.
        mode: ``"mean"`` (s' = μ_n) or ``"sample"`` (s' ~ N(μ_n, σ²I)).
        num_samples: K next-state samples per step (0: none).
        noise_std: σ of P_f̂ in normalised delta units, scalar or [ds] (default: the GP's √λ).
        include_model_std: add the posterior variance σ_n² to the sampling variance.
        model_std_scale: β of the epistemic spread with ``include_model_std``: the sampling
            variance is σ² + β²σ_n² (default 1; 0 gives σ² alone). Must be finite and >= 0.
        project_to_state_box: project predicted next states (and samples) onto S =
            ``simulator.state_bounds`` and compute the reward on the projected state; the moved
            predictions are counted in :attr:`num_projected`.
        seed: seed of the env's own generator (initial states and samples); None draws one from
            torch's global generator.
        device: device of specs and tensors. For a GP world model it must be the GP's device
            (None, the default: the GP's): the env steps there, its observations and actions must
            be there, and its own generator stays on the CPU (draws are moved), so every device
            draws the same initial states and noise. A general world model defaults to the CPU.
        batch_size: default batch shape (default ``[]``: taken from the input tensordict).

    Example:
        >>> env = GPModelEnv(model, sim, mode="sample", num_samples=8, seed=0)
        >>> td = env.rollout(10)
        >>> td["next", "observation_samples"].shape
        torch.Size([10, 8, 2])
    """

    batch_locked = False
    _supports_set_state = True

    def __init__(
        self,
        model: GaussianDeltaModel | TensorDictModuleBase,
        simulator: Simulator,
        *,
        mode: str = "mean",
        num_samples: int = 0,
        noise_std: float | torch.Tensor | None = None,
        include_model_std: bool = False,
        model_std_scale: float = 1.0,
        project_to_state_box: bool = False,
        seed: int | None = None,
        device: torch.device | str | None = None,
        batch_size: torch.Size | tuple[int, ...] | None = None,
    ) -> None:
        if mode not in _MODES:
            raise ValueError(f"mode must be one of {_MODES}, got {mode!r}")
        if not isinstance(num_samples, int) or isinstance(num_samples, bool) or num_samples < 0:
            raise ValueError(f"num_samples must be an int >= 0, got {num_samples!r}")
        if not (math.isfinite(float(model_std_scale)) and float(model_std_scale) >= 0.0):
            raise ValueError(f"model_std_scale must be finite and >= 0, got {model_std_scale!r}")
        if float(model_std_scale) != 1.0 and not include_model_std:
            raise ValueError(f"model_std_scale={model_std_scale!r} scales sigma_n, which only enters with "
                             "include_model_std=True")
        self.model_std_scale = float(model_std_scale)
        if not isinstance(model, GaussianDeltaModel):
            self._init_general(model, simulator, mode, num_samples, noise_std, include_model_std, project_to_state_box,
                               seed, "cpu" if device is None else device, batch_size)
            return
        if device is None:
            device = model.device
        elif torch.empty(0, device=device).device != model.device:  # "cuda" -> "cuda:0"
            raise ValueError(f"GPModelEnv device={str(device)!r} is not the GP's device {str(model.device)!r}; "
                             "build the env on the GP's device (device=None) or move the GP there first")
        if (model.state_dim, model.action_dim) != (simulator.state_dim, simulator.action_dim):
            raise ValueError(
                f"model dims (ds={model.state_dim}, da={model.action_dim}) do not match the simulator's "
                f"(ds={simulator.state_dim}, da={simulator.action_dim})"
            )
        if model.num_pending:
            raise ValueError(f"model has {model.num_pending} pending targets: its mean is undefined")
        super().__init__(model, device=device, batch_size=torch.Size(batch_size or ()))
        self.simulator = simulator
        self.mode = mode
        self.num_samples = num_samples
        self.include_model_std = include_model_std
        self.project_to_state_box = bool(project_to_state_box)
        #: predicted next states (and K samples) moved onto S / predicted in total
        self.num_projected = 0
        self.num_predicted = 0
        ns = model.noise_std.detach().clone() if noise_std is None else torch.as_tensor(noise_std, dtype=torch.float64)
        ns = ns.flatten().expand(model.state_dim).clone() if ns.numel() == 1 else ns.flatten()
        if ns.shape != (model.state_dim,) or not torch.isfinite(ns).all() or bool((ns < 0).any()):
            raise ValueError(f"noise_std must be finite, >= 0, scalar or [{model.state_dim}], got {ns.tolist()}")
        self.noise_std = ns.to(model.device, torch.float64)  # a setting: it lives beside the GP
        self._make_specs()
        self._init_rng(seed)

    def _init_general(self, model, simulator, mode, num_samples, noise_std, include_model_std, project_to_state_box,
                      seed, device, batch_size) -> None:
        """Constructor branch of a general TensorDict world model (no GP fast paths)."""
        out_keys = getattr(model, "out_keys", None)
        if not isinstance(model, TensorDictModuleBase) or out_keys is None or ("next", "observation") not in [
                k if isinstance(k, str) else tuple(k) for k in out_keys]:
            raise ValueError(f"model must be a GPDynamicsModel or a TensorDict module writing ('next', 'observation'), "
                             f"got {type(model).__name__} with out_keys {out_keys}")
        if mode != "mean" or num_samples or noise_std is not None or include_model_std:
            raise ValueError(f"a general world model ({type(model).__name__}) is used as a deterministic model: "
                             f"expected mode='mean', num_samples=0, noise_std=None, include_model_std=False, got "
                             f"mode={mode!r}, num_samples={num_samples}, noise_std={noise_std}, "
                             f"include_model_std={include_model_std}")
        super().__init__(model, device=device, batch_size=torch.Size(batch_size or ()))
        self.simulator = simulator
        self.mode, self.num_samples, self.include_model_std = mode, 0, False
        self.project_to_state_box = bool(project_to_state_box)
        self.num_projected = 0
        self.num_predicted = 0
        self.noise_std = None
        self._make_specs()
        self._init_rng(seed)

    @property
    def is_gp(self) -> bool:
        """Whether the world model is the GP itself (the fast paths apply)."""
        return isinstance(self.world_model, GaussianDeltaModel)

    @classmethod
    def from_simulator(cls, simulator: Simulator, model: GaussianDeltaModel, **kwargs) -> "GPModelEnv":
        """Same as the constructor with the simulator first (for symmetry with the model's helper)."""
        return cls(model, simulator, **kwargs)

    @property
    def model(self) -> GaussianDeltaModel | TensorDictModuleBase:
        """The world model."""
        return self.world_model

    def _make_specs(self) -> None:
        shape, dtype, dev, ds, K = self.batch_size, self.simulator.dtype, self.device, self.simulator.state_dim, self.num_samples
        extra = {}
        if K:
            extra["observation_samples"] = Unbounded(shape=(*shape, K, ds), dtype=dtype, device=dev)
            extra["reward_samples"] = Unbounded(shape=(*shape, K, 1), dtype=dtype, device=dev)
        super()._make_specs(extra)

    def _samples_at_reset(self, state: torch.Tensor) -> dict[str, torch.Tensor]:
        if not self.num_samples:
            return {}
        K = self.num_samples
        return {
            "observation_samples": state.unsqueeze(-2).expand(*state.shape[:-1], K, state.shape[-1]).clone(),
            "reward_samples": torch.zeros(*state.shape[:-1], K, 1, dtype=state.dtype, device=state.device),
        }

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        state, step_count = self._reset_state(tensordict, bool(kwargs.get("set_state", False)))
        return TensorDict(
            {"observation": state, "step_count": step_count, **self._flags(step_count), **self._samples_at_reset(state)},
            batch_size=state.shape[:-1],
            device=self.device,
        )

    def _clip_action(self, action: torch.Tensor) -> torch.Tensor:
        if self.is_gp:
            low, high = self.world_model.action_low, self.world_model.action_high
        else:
            low, high = (b.to(action.device, torch.float64) for b in self.simulator.action_bounds)
        return torch.minimum(torch.maximum(action.to(torch.float64), low), high)

    def _draw(self, mean: torch.Tensor, std: torch.Tensor, extra: tuple[int, ...] = ()) -> torch.Tensor:
        shape = (*mean.shape[:-1], *extra, mean.shape[-1])
        # the env's generator is a CPU one on every device: draw there, then move (the CPU: no copy)
        eps = torch.randn(shape, generator=self.rng, dtype=torch.float64).to(mean.device)
        if extra:
            mean, std = mean.unsqueeze(-2), std.unsqueeze(-2)
        return mean + std * eps

    @property
    def projected_fraction(self) -> float | None:
        """Fraction of predicted next states moved onto S (None before any projected prediction)."""
        return self.num_projected / self.num_predicted if self.num_predicted else None

    def _project(self, next_state: torch.Tensor) -> torch.Tensor:
        """Coordinate-wise projection onto S (a no-op unless ``project_to_state_box``)."""
        if not self.project_to_state_box:
            return next_state
        low, high = self.simulator.state_bounds
        low, high = low.to(next_state), high.to(next_state)
        clipped = next_state.clamp(low, high)
        moved = (clipped != next_state).any(-1)
        self.num_projected += int(moved.sum())
        self.num_predicted += moved.numel()
        return clipped

    def _step_general(self, tensordict: TensorDictBase) -> TensorDictBase:
        """One step of a general world model: ``world_model(td)`` -> ``("next", "observation")``."""
        sim, dtype = self.simulator, self.simulator.dtype
        state = sim.validate_tensor(tensordict.get("observation"), "observation", sim.state_dim)
        action = sim.validate_tensor(tensordict.get("action"), "action", sim.action_dim)
        action = self._clip_action(action).to(dtype)
        td = TensorDict({"observation": state.to(dtype), "action": action}, batch_size=tensordict.batch_size,
                        device=self.device)
        td = self.world_model(td)
        predicted = td.get(("next", "observation"), None)
        if predicted is None:
            raise ValueError(f"{type(self.world_model).__name__} wrote no ('next', 'observation')")
        predicted = sim.validate_tensor(predicted, "('next', 'observation')", sim.state_dim).to(dtype)
        next_state = self._project(predicted)
        reward = td.get(("next", "reward"), None)
        if reward is None or not torch.equal(next_state, predicted):
            reward = sim.reward(state.to(dtype), action, next_state).unsqueeze(-1)
        step_count = self._next_step_count(tensordict)
        out = {"observation": next_state, "reward": reward.to(dtype).reshape(*next_state.shape[:-1], 1),
               "step_count": step_count, **self._flags(step_count)}
        return TensorDict(out, batch_size=tensordict.batch_size, device=self.device)

    @torch.no_grad()
    def mean_transition(self, state: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The mean-mode step of a batch as a plain function: ŝ' = f̂_n's mean and r(s, a, ŝ').

        The same maths as :meth:`step` in ``mode="mean"`` (actions clipped to the GP's action box,
        ŝ' projected onto S when the env projects, the simulator's reward of ŝ'), for any batch
        shape and without step counts or flags: what a loss needs to roll f̂'s mean forward inside
        its own targets (``FQILoss(model_horizon=H)``).

        Args:
            state: [..., d_s] states in simulator units.
            action: [..., d_a] actions in the action box.

        Returns:
            ``(next_state, reward)``: [..., d_s] and [...], in the simulator's dtype, on ``state``'s
            device (computed on the GP's).

        Raises:
            ValueError: the world model is not a GP (the general path predicts through TensorDicts),
                or the shapes do not match.
        """
        if not self.is_gp:
            raise ValueError(f"mean_transition needs a GP world model, got {type(self.world_model).__name__}")
        m, dtype = self.world_model, self.simulator.dtype
        # computed where the GP lives, returned where the inputs live (a loss on another device)
        out_device, device = torch.as_tensor(state).device, m.state_low.device
        state = self.simulator.validate_tensor(state, "state", m.state_dim).to(device)
        action = self._clip_action(self.simulator.validate_tensor(action, "action", m.action_dim).to(device))
        mean, _ = m.posterior(m.normalize_input(state, action), return_var=False)
        next_state = self._project(m.denormalize_delta(state.to(torch.float64), mean).to(dtype))
        reward = self.simulator.reward(state.to(dtype), action.to(dtype), next_state)
        return next_state.to(out_device), reward.to(out_device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not self.is_gp:
            return self._step_general(tensordict)
        m = self.world_model
        dtype = self.simulator.dtype
        state = self.simulator.validate_tensor(tensordict.get("observation"), "observation", m.state_dim)
        action = self.simulator.validate_tensor(tensordict.get("action"), "action", m.action_dim)
        if state.device != m.device or action.device != m.device:
            raise ValueError(f"GPModelEnv steps on the GP's device {m.device}, got observation on {state.device}, "
                             f"action on {action.device}; move them there (the env's device is {self.device})")
        action = self._clip_action(action)
        x = m.normalize_input(state, action)
        need_std = self.mode == "sample" or self.num_samples > 0
        mean, var = m.posterior(x, return_var=need_std and self.include_model_std)
        s64 = state.to(torch.float64)
        if need_std:
            epistemic = self.model_std_scale**2 * var if var is not None else 0.0
            std = (self.noise_std**2 + epistemic).sqrt().expand_as(mean)
        if self.mode == "mean":
            next_state = m.denormalize_delta(s64, mean)
        else:
            next_state = m.denormalize_delta(s64, self._draw(mean, std))
        next_state = self._project(next_state.to(dtype))
        reward = self.simulator.reward(state.to(dtype), action.to(dtype), next_state).unsqueeze(-1)
        step_count = self._next_step_count(tensordict)
        out = {"observation": next_state, "reward": reward, "step_count": step_count, **self._flags(step_count)}
        if self.num_samples:
            K = self.num_samples
            y = self._draw(mean, std, (K,))  # [..., K, ds]
            samples = self._project(m.denormalize_delta(s64.unsqueeze(-2), y).to(dtype))
            s_rep = state.to(dtype).unsqueeze(-2).expand_as(samples)
            a_rep = action.to(dtype).unsqueeze(-2).expand(*samples.shape[:-1], action.shape[-1])
            out["observation_samples"] = samples
            out["reward_samples"] = self.simulator.reward(s_rep, a_rep, samples).unsqueeze(-1)
        return TensorDict(out, batch_size=tensordict.batch_size, device=self.device)
