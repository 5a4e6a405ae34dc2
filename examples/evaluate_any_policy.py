"""Robustness evaluation of any TorchRL policy on any simulator knob (no hydra).

The harness rolls every (policy, perturbation value) pair as one batch of tensors on the true
simulator with the perturbed knob (``sim.with_params`` / ``sim.perturbed``), 20 episodes a point,
and the report draws mean return +- s.e. per method from ``results.csv`` alone. Here: a
hand-written energy-shaping swing-up controller vs. zero torque on Pendulum, swept over mass and
gravity and over random-action probability.

    python examples/evaluate_any_policy.py --out /tmp/eval_demo
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule

from torchrl_dr import EvalMethod, Perturbation, evaluate, make_report, make_simulator, write_results


class EnergySwingUp(torch.nn.Module):
    """u = k (E - E*) theta_dot cos-sign pumping, then a PD catch near the top (theta = 0 upright)."""

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        theta, theta_dot = obs[..., 0], obs[..., 1]
        energy = 0.5 * theta_dot**2 / 3.0 + 5.0 * (torch.cos(theta) - 1.0)  # 0 at the upright rest
        pump = -2.0 * torch.sign(theta_dot * torch.cos(theta) + 1e-6) * energy.sign()
        catch = -(8.0 * theta + 1.5 * theta_dot)
        u = torch.where(torch.cos(theta) > math.cos(0.6), catch, pump)
        return u.clamp(-2.0, 2.0).unsqueeze(-1)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=None)
    p.add_argument("--episodes", type=int, default=20)
    args = p.parse_args()
    out = Path(args.out or tempfile.mkdtemp(prefix="eval_"))
    out.mkdir(parents=True, exist_ok=True)
    sim = make_simulator("pendulum")
    policies = [
        EvalMethod("energy", TensorDictModule(EnergySwingUp(), in_keys=["observation"], out_keys=["action"])),
        EvalMethod("zero", TensorDictModule(lambda o: torch.zeros(*o.shape[:-1], 1), in_keys=["observation"],
                                            out_keys=["action"])),
    ]
    sweeps = [
        Perturbation("mass", knob="m", values=[-0.5, 0.0, 0.5, 1.0]),                   # m = 1 * (1 + p)
        Perturbation("gravity", knob="g", values=[5.0, 10.0, 15.0], mode="absolute"),   # g set directly
        Perturbation("random_action", knob="random_action", values=[0.0, 0.25, 0.5]),
    ]
    rows = evaluate(sim, policies, sweeps, episodes=args.episodes, seed=0)
    write_results(rows, out / "results.csv")
    make_report(out)
    print(f"outputs in {out}")


if __name__ == "__main__":
    main()
