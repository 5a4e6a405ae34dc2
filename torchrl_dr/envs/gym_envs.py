"""gymnasium view of the simulators, for users outside TorchRL.

Ids, registered by an explicit :func:`register_gym_envs` (importing the package registers
nothing), or by gymnasium's ``"module:id"`` form, whose module
:mod:`torchrl_dr.envs.gym_registration` registers them when imported, e.g.
``gym.make("torchrl_dr.envs.gym_registration:torchrl_dr/Pendulum-v0")``. (gymnasium 1.x loads no
``gymnasium.envs`` entry points, so a plugin entry point would never be read.)

===========================  =============  ========
id                           simulator      horizon
===========================  =============  ========
``torchrl_dr/Pendulum-v0``   ``pendulum``   200
``torchrl_dr/Cartpole-v0``   ``cartpole``   25
``torchrl_dr/Reacher-v0``    ``reacher``    50
===========================  =============  ========

Keyword arguments of ``gym.make`` are the simulator's knobs (e.g. ``l=1.5``), ``noise_std`` and
``dtype``. Episodes are truncated at the horizon H by gymnasium's ``TimeLimit``
(``max_episode_steps``); they never terminate. ``reset(options={"state": s})`` starts from a
given state s.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch

from torchrl_dr.envs.factory import make_simulator
from torchrl_dr.envs.simulator import Simulator
from torchrl_dr.registry import GYM_IDS, SYSTEMS

__all__ = ["SimulatorGymEnv", "register_gym_envs", "GYM_IDS"]

# GYM_IDS (gymnasium id -> simulator name) is a view of torchrl_dr.registry.SYSTEMS.


class SimulatorGymEnv(gym.Env):
    """A :class:`gymnasium.Env` stepping one state of a :class:`Simulator`.

    Observations are the simulator state s (``observation_space`` is unbounded: the
    normalisation box ``simulator.state_bounds`` is not a hard limit); actions live in the
    simulator's action box and out-of-box actions are clipped by the simulator. Rewards are
    ``simulator.reward(s, a, s')``. Every step is one counted query.

    Args:
        name: simulator name (``"pendulum"``, ``"cartpole"``, ``"reacher"``), or None when
            ``simulator`` is given.
        simulator: an existing simulator to wrap (exclusive with knob overrides).
        render_mode: must be None (rendering is not supported).
        frameskip: number of simulator steps per env step with the same action (rewards are
            summed; default 1). Each counts as a query.
        **params: knobs, ``noise_std`` and ``dtype`` forwarded to ``make_simulator``.

    Raises:
        ValueError: on a bad name/knob, both ``name`` and ``simulator``, or a render mode.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        name: str | None = None,
        simulator: Simulator | None = None,
        render_mode: str | None = None,
        frameskip: int = 1,
        **params: Any,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r} is not supported; expected None")
        if not isinstance(frameskip, int) or isinstance(frameskip, bool) or frameskip < 1:
            raise ValueError(f"frameskip must be an int >= 1, got {frameskip!r}")
        self.frameskip = frameskip
        if (name is None) == (simulator is None):
            raise ValueError("pass exactly one of name or simulator")
        if simulator is None:
            simulator = make_simulator(name, **params)
        elif params:
            raise ValueError(f"knob overrides {sorted(params)} cannot be combined with a given simulator")
        self.simulator = simulator
        self.render_mode = None
        np_dtype = np.float64 if simulator.dtype == torch.float64 else np.float32
        self._np_dtype = np_dtype
        low, high = simulator.action_bounds
        self.action_space = gym.spaces.Box(low.numpy().astype(np_dtype), high.numpy().astype(np_dtype), dtype=np_dtype)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(simulator.state_dim,), dtype=np_dtype)
        self._state: torch.Tensor | None = None
        self._generator: torch.Generator | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Starts an episode: s_0 from the start distribution or ``options["state"]``."""
        super().reset(seed=seed)
        if seed is not None or self._generator is None:
            torch_seed = int(self.np_random.integers(0, 2**62)) if seed is None else int(seed)
            self._generator = torch.Generator().manual_seed(torch_seed)
        if options and "state" in options:
            state = self.simulator.validate_tensor(options["state"], "state", self.simulator.state_dim)
            if state.ndim != 1:
                raise ValueError(f"state must have shape [{self.simulator.state_dim}], got {tuple(state.shape)}")
            self._state = state.to(self.simulator.dtype)
        else:
            self._state = self.simulator.sample_initial_state((), generator=self._generator)
        return self._state.numpy().astype(self._np_dtype), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """``frameskip`` queries s' = f(s, a) + omega; returns (s', r, False, False, {})."""
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        a = torch.as_tensor(np.asarray(action), dtype=self.simulator.dtype)
        if a.numel() != self.simulator.action_dim:
            raise ValueError(f"action must have {self.simulator.action_dim} entries, got shape {tuple(a.shape)}")
        a = a.reshape(self.simulator.action_dim)
        reward = 0.0
        for _ in range(self.frameskip):
            nxt = self.simulator.query(self._state, a, generator=self._generator)
            reward += float(self.simulator.reward(self._state, a, nxt))
            self._state = nxt
        return self._state.numpy().astype(self._np_dtype), reward, False, False, {}


def register_gym_envs() -> None:
    """Registers the ids of :data:`GYM_IDS` with gymnasium (idempotent)."""
    for env_id, name in GYM_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point="torchrl_dr.envs.gym_envs:SimulatorGymEnv",
            kwargs={"name": name},
            max_episode_steps=SYSTEMS[name].horizon,
        )
