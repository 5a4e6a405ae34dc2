"""CEM model-predictive control with TorchRL's ``CEMPlanner`` (the MPC behaviour policy and baseline).

Glossary (code name -> paper symbol): ``MPCPolicy(num_candidates, planning_horizon, top_k,
optim_steps)`` are iCEM's samples, horizon, elites and iterations (model queries per step =
samples * iterations * horizon). The planner plans in a TorchRL env: the learned model, or
:class:`torchrl_dr.envs.PlanningSimulatorEnv` on the true simulator (whose queries count).

Random numbers: CEM's action noise uses torch's global generator (``CEMPlanner`` takes no
generator), so the callers seed it (``torch.manual_seed``) at the start of each stage.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.envs import EnvBase
from torchrl.modules import CEMPlanner

__all__ = ["MPCPolicy", "CEMDefaults", "CEM_DEFAULTS"]


@dataclass(frozen=True)
class CEMDefaults:
    """The one home of CEM's default settings, shared by the behaviour MPC (:class:`MPCPolicy`,
    ``behavior.mpc``) and the planners' CEM route (:class:`~torchrl_dr.planners.policies.ModelCEMPolicy`,
    ``algo.<planner>.cem``), whose config keys name them differently.

    Attributes:
        horizon: the planning horizon H (``behavior.mpc.planning_horizon``, ``cem.horizon``).
        num_candidates: action sequences sampled per iteration.
        top_k: elites kept per iteration.
        iterations: CEM iterations (``behavior.mpc.optim_steps``, ``cem.iterations``).
    """

    horizon: int = 15
    num_candidates: int = 30
    top_k: int = 6
    iterations: int = 5


CEM_DEFAULTS = CEMDefaults()


class MPCPolicy(nn.Module):
    """CEM model-predictive control with TorchRL's ``CEMPlanner``, replanning every step.

    The planner rolls candidate action sequences out in ``env`` (the learned model for the
    behaviour policy, the true ``SimulatorEnv`` for the MPC baseline, whose queries are then
    counted by its simulator) and returns the first action of the elite mean.

    Args:
        env: batch-unlocked TorchRL env with ``batch_size=[]`` used for planning.
        num_candidates, planning_horizon, top_k, optim_steps: CEM's samples, horizon, elites
            and iterations.
    """

    def __init__(self, env: EnvBase, num_candidates: int = CEM_DEFAULTS.num_candidates,
                 planning_horizon: int = CEM_DEFAULTS.horizon, top_k: int = CEM_DEFAULTS.top_k,
                 optim_steps: int = CEM_DEFAULTS.iterations) -> None:
        super().__init__()
        if not 0 < top_k <= num_candidates:
            raise ValueError(f"top_k must be in [1, num_candidates={num_candidates}], got {top_k}")
        if planning_horizon <= 0 or optim_steps <= 0:
            raise ValueError(
                f"planning_horizon and optim_steps must be > 0, got {planning_horizon} and {optim_steps}"
            )
        self.env = env
        self.planner = CEMPlanner(env, planning_horizon=planning_horizon, optim_steps=optim_steps,
                                  num_candidates=num_candidates, top_k=top_k)
        self.queries_per_step = num_candidates * optim_steps * planning_horizon

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes ``action`` [B, d_a] planned from ``observation`` [B, d_s]."""
        obs = tensordict.get("observation")
        batch = tensordict.batch_size
        start = TensorDict(
            {"observation": obs, "step_count": torch.zeros(*batch, 1, dtype=torch.int64)}, batch_size=batch
        )
        action = self.planner.planning(start)
        tensordict.set("action", action.to(obs.dtype))
        return tensordict
