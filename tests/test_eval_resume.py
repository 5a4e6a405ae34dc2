"""A killed evaluation resumes from its checkpoint and returns the rows of an uninterrupted one.

The policies here draw from every kind of random stream an evaluated method uses while acting:
torch's global generator (TorchRL's CEM planner inside MPC), a generator the policy module holds
(a BCQ policy's latents) and the planning env's own. The evaluation is interrupted after some
points (as a SIGKILL at the end of a lease would leave it), then resumed by fresh policies built
with the same seeds, as a new process builds them.
"""

from __future__ import annotations

import pytest
import torch
from tensordict.nn import TensorDictModule

from torchrl_dr.envs import PlanningSimulatorEnv, make_simulator
from torchrl_dr.eval.harness import EvalMethod, Perturbation, evaluate, policy_generators
from torchrl_dr.modules import MPCPolicy

PERTURBATIONS = [Perturbation("length", "l", [-0.5, 0.0, 0.5, 1.0]), Perturbation("gravity", "g", [-0.2, 0.3])]
EPISODES = 3


class _Noisy(torch.nn.Module):
    """u = clip(-k . s + noise): noise from its own generator and from torch's global one."""

    def __init__(self, seed: int, calls_before_failing: int | None = None) -> None:
        super().__init__()
        self.generator = torch.Generator().manual_seed(seed)
        self.calls, self.fail_at = 0, calls_before_failing

    def forward(self, obs):
        self.calls += 1
        if self.fail_at is not None and self.calls > self.fail_at:
            raise KeyboardInterrupt("killed")  # what the process sees of a kill: nothing after it runs
        own = torch.randn(obs.shape[:-1] + (1,), generator=self.generator, dtype=obs.dtype)
        glob = torch.randn(obs.shape[:-1] + (1,), dtype=obs.dtype)
        return (-(obs * torch.tensor([3.0, 0.5], dtype=obs.dtype)).sum(-1, keepdim=True) + 0.3 * own + 0.3 * glob
                ).clamp(-2.0, 2.0)


def _methods(fail_at: int | None = None) -> list[EvalMethod]:
    plan_sim = make_simulator("pendulum")
    mpc = MPCPolicy(PlanningSimulatorEnv(plan_sim, seed=7), num_candidates=8, planning_horizon=3, top_k=2,
                    optim_steps=2)
    noisy = TensorDictModule(_Noisy(3, fail_at), in_keys=["observation"], out_keys=["action"])
    return [EvalMethod("noisy", noisy, queries=5),
            EvalMethod("MPC", mpc, planning_counter=lambda: plan_sim.num_queries)]


def _evaluate(methods, checkpoint=None, every=0.0):
    torch.manual_seed(11)  # as the evaluation stage seeds torch's global generator
    return evaluate(make_simulator("pendulum"), methods, PERTURBATIONS, episodes=EPISODES, seed=2,
                    checkpoint=checkpoint, checkpoint_every=every)


def test_the_random_streams_of_a_policy_are_found():
    noisy, mpc = _methods()
    assert policy_generators(noisy) == [noisy.policy.module.generator]
    assert policy_generators(mpc) == [mpc.policy.env.rng]
    extra = torch.Generator()
    assert policy_generators(EvalMethod("f", lambda td: td, generators=(extra,))) == [extra]


@pytest.mark.timeout(300)
def test_an_interrupted_evaluation_resumes_to_the_rows_of_an_uninterrupted_one(tmp_path):
    reference = _evaluate(_methods())
    points = sum(len(p.values) for p in PERTURBATIONS)
    assert len(reference) == points * 2 * EPISODES

    checkpoint = tmp_path / "evaluation_checkpoint.pt"
    steps = make_simulator("pendulum").horizon
    with pytest.raises(KeyboardInterrupt):  # killed inside the third point
        _evaluate(_methods(fail_at=2 * steps + steps // 2), checkpoint)
    assert checkpoint.exists()
    resumed = _evaluate(_methods(), checkpoint)
    assert resumed == reference

    # resuming from the finished checkpoint evaluates nothing more and returns the same rows
    assert _evaluate(_methods(fail_at=0), checkpoint) == reference


def test_a_checkpoint_of_another_evaluation_is_refused(tmp_path):
    checkpoint = tmp_path / "evaluation_checkpoint.pt"
    _evaluate(_methods(), checkpoint)
    with pytest.raises(ValueError, match="was written for another evaluation"):
        evaluate(make_simulator("pendulum"), _methods(), PERTURBATIONS, episodes=EPISODES + 1, seed=2,
                 checkpoint=checkpoint)
    with pytest.raises(ValueError, match="checkpoint_every must be >= 0 seconds, got -1"):
        evaluate(make_simulator("pendulum"), _methods(), PERTURBATIONS, checkpoint_every=-1)
