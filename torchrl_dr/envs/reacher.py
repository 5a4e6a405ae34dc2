"""Reacher on MuJoCo (gymnasium's ``reacher.xml``) as a batched generative model.

State s (8-D, as in BARL / the paper):
``[theta0, theta1, target_x, target_y, omega0, omega1, (fingertip - target)_x, (fingertip - target)_y]``
and action a in [-1, 1]^2 (motor controls, torque = gear * a). One query sets
qpos = [theta0, theta1, target_x, target_y], qvel = [omega0, omega1, 0, 0] (the target does not
move) and advances MuJoCo ``frame_skip = 2`` steps of ``dt / 2`` (nominal dt = 0.02 s, timestep
0.01 as in gymnasium's Reacher). The last two state coordinates are a function of qpos (forward
kinematics) and are *ignored on input*; on output they are recomputed from the new qpos.

Batches are stepped by one call of ``mujoco.rollout.rollout`` from full-physics states built
in NumPy, on MjData objects allocated once per simulator (no per-call model rebuild, no Python
loop over the batch). The constraint solver starts cold (zero warm start) at every query, so
a query never depends on earlier ones. The returned (fingertip - target) is the forward
kinematics of the new qpos; gymnasium's observation reads body positions left by the last RK4
stage, which differ from it by up to ~1e-3 at high speed (qpos/qvel agree to machine precision).

State box (normalisation, MVR candidates): BARL's Reacher box
theta in [-pi, pi]^2, target in [-0.3, 0.3]^2, omega0 in [-50, 50], omega1 in [-40, 40],
tip - target in [-0.5, 0.5]^2.

Reward r(s, a, s') = -||(fingertip - target)'|| - ||a||^2. Horizon H = 50. Start: arm angles
U(-0.1, 0.1), target uniform in the disc of radius 0.2, arm velocities U(-0.005, 0.005).

Knobs (every physical constant of the arm, per joint/body), nominal values from the XML:
``stiffness{0,1}`` (``model.jnt_stiffness``, 0 nominally; the paper's perturbation uses 0 to
100), ``springref{0,1}`` (``model.qpos_spring``, the spring reference, the paper's
"springref"), ``damping{0,1}`` (``dof_damping``), ``armature{0,1}`` (``dof_armature``),
``gear{0,1}`` (``actuator_gear``), ``mass_body0``, ``mass_body1``, ``mass_fingertip``
(``body_mass``; the body's rotational inertia is scaled by the same factor, i.e. the density
changes) and ``dt``.
"""

from __future__ import annotations

import importlib.resources
import math
from collections.abc import Mapping
from functools import cache
from typing import Any, ClassVar

import mujoco
import mujoco.rollout
import numpy as np
import torch

from torchrl_dr.envs.simulator import Simulator
from torchrl_dr.envs.start import StartDistribution

__all__ = ["ReacherSimulator", "reacher_xml_path"]

_FRAME_SKIP = 2
_STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS
_BODIES = {"mass_body0": "body0", "mass_body1": "body1", "mass_fingertip": "fingertip"}


def reacher_xml_path() -> str:
    """Path of gymnasium's ``reacher.xml`` inside the installed gymnasium package."""
    return str(importlib.resources.files("gymnasium") / "envs" / "mujoco" / "assets" / "reacher.xml")


@cache
def _nominal_model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(reacher_xml_path())


def _nominal_params() -> dict[str, float]:
    m = _nominal_model()
    params: dict[str, float] = {}
    for j in range(2):
        params[f"stiffness{j}"] = float(m.jnt_stiffness[j])
        params[f"springref{j}"] = float(m.qpos_spring[j])
        params[f"damping{j}"] = float(m.dof_damping[j])
        params[f"armature{j}"] = float(m.dof_armature[j])
        params[f"gear{j}"] = float(m.actuator_gear[j, 0])
    for key, body in _BODIES.items():
        params[key] = float(m.body(body).mass[0])
    params["dt"] = float(m.opt.timestep) * _FRAME_SKIP
    return params


class ReacherSimulator(Simulator):
    """Two-link MuJoCo Reacher queried at arbitrary (s, a).

    Args:
        noise_std: transition noise std (omega), default 0.
        dtype: dtype of created tensors (default float32). MuJoCo computes in float64;
            queries return the dtype of the given state.
        num_threads: number of MjData / threads ``mujoco.rollout`` may use (default 1).
        **params: knob overrides (see the module docstring and :attr:`params`).

    Raises:
        ValueError: on invalid knobs or ``num_threads < 1``.
    """

    name: ClassVar[str] = "reacher"
    state_dim: ClassVar[int] = 8
    action_dim: ClassVar[int] = 2
    horizon: ClassVar[int] = 50
    angle_dims: ClassVar[tuple[int, ...]] = (0, 1)
    state_names: ClassVar[tuple[str, ...]] = (
        "theta0", "theta1", "target_x", "target_y", "omega0", "omega1", "tip_minus_target_x", "tip_minus_target_y",
    )
    nominal_params: ClassVar[dict[str, float]] = _nominal_params()
    positive_params: ClassVar[frozenset[str]] = frozenset({"mass_body0", "mass_body1", "mass_fingertip", "dt"})
    nonnegative_params: ClassVar[frozenset[str]] = frozenset(
        {"stiffness0", "stiffness1", "damping0", "damping1", "armature0", "armature1"}
    )
    #: fingertip - target: computed from the angles and the target (:meth:`complete_state`).
    derived_dims: ClassVar[tuple[int, ...]] = (6, 7)
    #: radius of the disc the start distribution draws targets from.
    target_radius: ClassVar[float] = 0.2
    #: normalisation box of BARL's Reacher (Mehta et al. 2022): theta, target, omega, tip - target.
    box_high: ClassVar[tuple[float, ...]] = (math.pi, math.pi, 0.3, 0.3, 50.0, 40.0, 0.5, 0.5)

    def __init__(
        self,
        *,
        noise_std: float = 0.0,
        dtype: torch.dtype = torch.float32,
        num_threads: int = 1,
        start: StartDistribution | Mapping[str, Any] | None = None,
        **params: float,
    ) -> None:
        super().__init__(noise_std=noise_std, dtype=dtype, start=start, **params)
        if not isinstance(num_threads, int) or num_threads < 1:
            raise ValueError(f"num_threads must be an int >= 1, got {num_threads!r}")
        self.num_threads = num_threads
        self.model = self._build_model()
        self._datas = [mujoco.MjData(self.model) for _ in range(num_threads)]
        m = self.model
        self._nq, self._nv = m.nq, m.nv
        self._nstate = mujoco.mj_stateSize(m, _STATE_SPEC)
        # full-physics state template [time, qpos, qvel, (act, ...)] of a fresh MjData
        template = np.zeros(self._nstate)
        mujoco.mj_getState(m, self._datas[0], template, _STATE_SPEC)
        self._template = template
        # constraint-solver warm start of every query: zeros, so a query never depends on the
        # previous one (a fresh gymnasium env starts the same way)
        self._warmstart = np.zeros((1, self._nv))
        # forward-kinematics constants read from the compiled model
        self._link0 = m.body("body1").pos[:2].copy()
        self._link1 = m.body("fingertip").pos[:2].copy()
        self._base = m.body("body0").pos[:2].copy()
        self._target_offset = m.body("target").pos[:2] - m.qpos0[2:4]

    def _extra_init_kwargs(self) -> dict[str, object]:
        return {"num_threads": self.num_threads}

    def complete_state(self, state: torch.Tensor) -> torch.Tensor:
        """Recomputes fingertip - target (coordinates 6, 7) from the angles and the target."""
        qpos = state[..., :4].detach().reshape(-1, 4).to("cpu", torch.float64).numpy()
        diff = torch.from_numpy(self._tip_minus_target(qpos)).reshape(*state.shape[:-1], 2)
        return torch.cat((state[..., :6], diff.to(device=state.device, dtype=state.dtype)), dim=-1)

    def _build_model(self) -> mujoco.MjModel:
        nominal = _nominal_model()
        m = mujoco.MjModel.from_xml_path(reacher_xml_path())
        p = self._params
        for key, body in _BODIES.items():
            bid = m.body(body).id
            ratio = p[key] / float(nominal.body_mass[bid])
            m.body_mass[bid] = p[key]
            m.body_inertia[bid] = nominal.body_inertia[bid] * ratio
        for j in range(2):
            m.dof_damping[j] = p[f"damping{j}"]
            m.dof_armature[j] = p[f"armature{j}"]
            m.actuator_gear[j, 0] = p[f"gear{j}"]
        m.opt.timestep = p["dt"] / _FRAME_SKIP
        mujoco.mj_setConst(m, mujoco.MjData(m))
        for j in range(2):
            m.jnt_stiffness[j] = p[f"stiffness{j}"]
            m.qpos_spring[j] = p[f"springref{j}"]
        return m

    # ------------------------------------------------------------------ kinematics
    def _tip_minus_target(self, qpos: np.ndarray) -> np.ndarray:
        th0, th1 = qpos[:, 0], qpos[:, 1]
        a0, a1 = th0, th0 + th1
        lx0, ly0 = self._link0
        lx1, ly1 = self._link1
        tip_x = self._base[0] + np.cos(a0) * lx0 - np.sin(a0) * ly0 + np.cos(a1) * lx1 - np.sin(a1) * ly1
        tip_y = self._base[1] + np.sin(a0) * lx0 + np.cos(a0) * ly0 + np.sin(a1) * lx1 + np.cos(a1) * ly1
        target = qpos[:, 2:4] + self._target_offset
        return np.stack((tip_x - target[:, 0], tip_y - target[:, 1]), axis=-1)

    # ------------------------------------------------------------------ hooks
    def _step(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        lead = state.shape[:-1]
        s = state.detach().reshape(-1, self.state_dim).to("cpu", torch.float64).numpy()
        a = action.detach().reshape(-1, self.action_dim).to("cpu", torch.float64).numpy()
        n = s.shape[0]
        if n == 0:
            return state.new_zeros(state.shape)
        nq, nv = self._nq, self._nv
        init = np.tile(self._template, (n, 1))
        init[:, 1 : 1 + 4] = s[:, :4]
        init[:, 1 + nq : 1 + nq + 2] = s[:, 4:6]
        init[:, 1 + nq + 2 : 1 + nq + nv] = 0.0
        control = np.ascontiguousarray(a[:, None, :])
        out, _ = mujoco.rollout.rollout(
            self.model,
            self._datas if self.num_threads > 1 else self._datas[0],
            init,
            control,
            nstep=_FRAME_SKIP,
            initial_warmstart=self._warmstart,
        )
        final = out[:, -1]
        qpos = final[:, 1 : 1 + nq]
        qvel = final[:, 1 + nq : 1 + nq + nv]
        nxt = np.concatenate((qpos[:, :4], qvel[:, :2], self._tip_minus_target(qpos)), axis=-1)
        return torch.from_numpy(nxt).to(device=state.device, dtype=state.dtype).reshape(*lead, self.state_dim)

    def _reward(self, state: torch.Tensor, action: torch.Tensor, next_state: torch.Tensor) -> torch.Tensor:
        dist = torch.linalg.vector_norm(next_state[..., 6:8], dim=-1)
        return -dist - (action**2).sum(-1)

    def _initial_state(
        self, shape: torch.Size, generator: torch.Generator | None, dtype: torch.dtype
    ) -> torch.Tensor:
        u = torch.rand(*shape, 6, generator=generator, dtype=torch.float64)
        theta = 0.2 * u[..., 0:2] - 0.1
        radius = self.target_radius * torch.sqrt(u[..., 2])
        phi = 2 * math.pi * u[..., 3]
        target = torch.stack((radius * torch.cos(phi), radius * torch.sin(phi)), dim=-1)
        omega = 0.01 * u[..., 4:6] - 0.005
        qpos = torch.cat((theta, target), dim=-1).reshape(-1, 4).numpy()
        diff = torch.from_numpy(self._tip_minus_target(qpos)).reshape(*shape, 2)
        return torch.cat((theta, target, omega, diff), dim=-1).to(dtype)

    def _state_space_sample(self, n: int, generator: torch.Generator | None) -> torch.Tensor:
        # angles, target and velocities uniform in the box; fingertip - target from kinematics
        low, high = (b.double() for b in self.state_bounds)
        u = torch.rand(n, 6, generator=generator, dtype=torch.float64)
        free = low[:6] + (high[:6] - low[:6]) * u
        diff = torch.from_numpy(self._tip_minus_target(free[:, :4].numpy()))
        return torch.cat((free, diff), dim=-1)

    def _state_bounds(self) -> tuple[list[float], list[float]]:
        high = list(self.box_high)
        return [-h for h in high], high

    def _action_bounds(self) -> tuple[list[float], list[float]]:
        return [-1.0, -1.0], [1.0, 1.0]

    def _reward_bounds(self) -> tuple[float, float]:
        # |fingertip| <= arm reach; the target lies in the state box; |a|^2 <= 2.
        reach = float(np.linalg.norm(self._link0) + np.linalg.norm(self._link1))
        max_dist = reach + math.hypot(self.box_high[2], self.box_high[3])
        return (-(max_dist + 2.0), 0.0)
