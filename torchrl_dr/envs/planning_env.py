"""The true simulator as a planning env for CEM MPC: rollouts that survive numerical divergence."""

from __future__ import annotations

import torch
from tensordict import TensorDict

from torchrl_dr.envs.torchrl_env import SimulatorEnv

__all__ = ["PlanningSimulatorEnv"]


class PlanningSimulatorEnv(SimulatorEnv):
    """``SimulatorEnv`` for MPC rollouts that survive numerical divergence of the dynamics.

    CEM samples aggressive action sequences; from fast states an explicit-Euler system can
    leave floating-point range within the planning horizon. A candidate whose next state is
    non-finite is frozen at its last finite state and earns the reward lower bound
    ``sim.reward_bounds[0]`` (so CEM ranks it last) instead of aborting the whole plan.
    Every query still counts; :attr:`num_diverged` counts the frozen transitions.
    """

    num_diverged = 0

    def _step(self, tensordict):
        sim = self.simulator
        state = tensordict.get("observation")
        action = tensordict.get("action")
        nxt = sim.query(state, action, generator=self.rng)
        finite = torch.isfinite(nxt).all(-1)
        if not bool(finite.all()):
            self.num_diverged += int((~finite).sum())
            nxt = torch.where(finite.unsqueeze(-1), nxt, state.to(nxt.dtype))
        reward = sim.reward(state, action, nxt)
        reward = torch.where(finite, reward, torch.full_like(reward, float(sim.reward_bounds[0])))
        step_count = tensordict.get("step_count", None)
        if step_count is None:
            step_count = torch.zeros(*tensordict.batch_size, 1, dtype=torch.int64, device=self.device)
        step_count = step_count + 1
        return TensorDict(
            {"observation": nxt, "reward": reward.unsqueeze(-1), "step_count": step_count,
             **self._flags(step_count)},
            batch_size=tensordict.batch_size, device=self.device,
        )
