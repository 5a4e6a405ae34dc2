"""Probe: why nothing trained beats doing nothing on Reacher under a stiff joint.

Usage: python experiments/probes/reacher_stiffness_mechanism.py [--seeds 0 1 2] [--out FILE]
(needs the finished runs of ``python experiments/launch.py planners_reacher``,
``history_reacher_ac40k`` and ``rfvi_gain_dr_reacher_ac40k``, each also with ``--protocol released``)

Reloads, per seed, the recommended robust planner (``MVR+RFVI``: the adaptive actor-critic over the
actuator-gain set), the nominal actor-critic (``MVR+FVI``), the greedy lookahead (``MVR+FVI
[greedy]``, the non-robust row best on the large stiffness) and the zero-action reference, and
reruns their nominal and large points of both protocols through the evaluation harness
(``mechanism.py``). Reacher's reward is ``-|tip - target| - |a|^2``: the probe splits each return
into its distance part and its control part, and records the mean squared action per step, the
fraction of steps with a saturated torque (some ``|a_i| > 0.95``) and the distance to the target at
the start and at the end of the episode.

Prints and writes one JSON object (default: this file's name with ``.json``).
"""
from __future__ import annotations

import torch

from mechanism import Recorder, run_cli

#: today's label -> (preset, planner key or None, the label in that run's own results.csv)
METHODS = {
    "MVR+RFVI": ("rfvi_gain_dr_reacher_ac40k", "mvr_rfvi", "MVR+RFVI [actor-critic-40k-gain-dr-history]"),
    "MVR+FVI": ("history_reacher_ac40k", "mvr_fvi", "MVR+FVI [actor-critic-40k-history]"),
    "MVR+FVI [greedy]": ("planners_reacher", "mvr_fvi", "MVR+FVI"),
    "zero-action": ("planners_reacher", None, "zero-action"),
}
SATURATED = 0.95


def metrics(rec: Recorder, ret: torch.Tensor, training, pert: str, value: float) -> dict[str, float]:
    t = rec.stacked()
    dist = torch.linalg.vector_norm(t["next_states"][..., 6:8], dim=-1)  # [B, T]
    ctrl = (t["actions"] ** 2).sum(-1)
    return {"return": float(ret.mean()), "distance_part": -float(dist.sum(1).mean()),
            "control_part": -float(ctrl.sum(1).mean()), "mean_sq_action": float(ctrl.mean()),
            "saturated_fraction": float((t["actions"].abs() > SATURATED).any(-1).double().mean()),
            "first_distance": float(torch.linalg.vector_norm(rec.first[..., 6:8].double(), dim=-1).mean()),
            "final_distance": float(dist[:, -1].mean())}


def main() -> None:
    run_cli(__doc__, __file__, {"saturated_threshold": SATURATED}, METHODS, "planners_reacher", metrics)


if __name__ == "__main__":
    main()
