"""The mechanism probes' measurements on known cases (no finished run needed)."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "experiments" / "probes"))

import cartpole_goal_mechanism as cartpole_probe  # noqa: E402
import reacher_stiffness_mechanism as reacher_probe  # noqa: E402
from mechanism import Recorder, large_values  # noqa: E402

from torchrl_dr.envs import make_simulator  # noqa: E402
from torchrl_dr.eval.harness import rollout_returns  # noqa: E402
from torchrl_dr.pipeline.stages.evaluation import zero_action_policy  # noqa: E402


class _Constant(torch.nn.Module):
    """Acts ``a`` everywhere (a TensorDict policy)."""

    def __init__(self, a: list[float]) -> None:
        super().__init__()
        self.register_buffer("a", torch.tensor(a))

    def forward(self, td):
        obs = td["observation"]
        td["action"] = self.a.to(obs.dtype).expand(*obs.shape[:-1], self.a.numel())
        return td


class _Damping(torch.nn.Module):
    """Pushes the cart against its velocity (keeps it in the state box)."""

    def forward(self, td):
        td["action"] = -0.7 * torch.sign(td["observation"][..., 1:2])
        return td


def _transitions(sim, policy, episodes: int = 8, seed: int = 0) -> tuple[Recorder, torch.Tensor]:
    rec = Recorder(sim)
    ret = rollout_returns(rec, policy, episodes, torch.Generator().manual_seed(seed))
    return rec, ret


@pytest.mark.parametrize("scale", [0.5, 1.8])
def test_gain_fit_recovers_a_force_gain_inside_the_set(scale):
    # the cart-pole's next state is affine in the force, so a force magnitude x scale is exactly the
    # actuator gain c = scale of the set [0, 2]
    nominal = make_simulator("cartpole")
    perturbed = nominal.with_params(force_mag=nominal.params["force_mag"] * scale)
    rec, _ = _transitions(perturbed, _Damping())
    explained, gain, fitted = cartpole_probe.gain_fit(nominal, rec.stacked())
    assert fitted > 0.5
    assert explained == pytest.approx(1.0, abs=1e-4)
    assert gain == pytest.approx(scale, abs=1e-3)


def test_gain_fit_cannot_express_gravity_and_is_undefined_without_change():
    nominal = make_simulator("cartpole")
    rec, _ = _transitions(nominal.with_params(g=nominal.params["g"] * 2.0), _Damping())
    explained, _, _ = cartpole_probe.gain_fit(nominal, rec.stacked())
    assert explained < 0.9
    rec, _ = _transitions(nominal, _Damping())
    assert cartpole_probe.gain_fit(nominal, rec.stacked())[0] is None  # nothing changed


def test_reacher_metrics_split_the_return_into_distance_and_control():
    sim = make_simulator("reacher")
    for policy, pushes in ((_Constant([0.9, -0.9]), True), (zero_action_policy(sim), False)):
        rec, ret = _transitions(sim, policy, episodes=4)
        m = reacher_probe.metrics(rec, ret, sim, "stiffness", 0.0)
        assert m["distance_part"] + m["control_part"] == pytest.approx(m["return"], rel=1e-6)  # float32 rewards
        assert (m["saturated_fraction"], m["mean_sq_action"]) == ((0.0, 0.0) if not pushes else (0.0, pytest.approx(1.62)))


def test_large_values_follow_the_report():
    assert large_values("paper_text", "stiffness_springref100", [0.0, 70.0, 80.0, 90.0, 100.0]) == [80.0, 90.0, 100.0]
    assert large_values("released_code", "pole_length_released", [-0.8, 0.0, 1.0, 2.0, 3.0, 3.9]) == [3.0, 3.9]
