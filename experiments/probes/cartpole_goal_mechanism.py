"""Probe: where Cartpole's recommended robust planner loses to the non-robust one.

Usage: python experiments/probes/cartpole_goal_mechanism.py [--seeds 0 1 2] [--out FILE]
(needs the finished runs of ``python experiments/launch.py planners_cartpole``,
``history_cartpole_ac40k`` and ``rfvi_gain_dr_cartpole_ac40k``, each also with ``--protocol released``)

Reloads, per seed, the recommended robust planner (``MVR+RFVI``: the adaptive actor-critic trained
on episodes of actuator gains c ~ U[0, 2], s' = mu(s, 0) + c (mu(s, a) - mu(s, 0))), the nominal
actor-critic (``MVR+FVI``) and the zero-action reference, and reruns their nominal point and the
large values of each sweep, per sweep, under both protocols through the evaluation harness
(``mechanism.py``). Per point it records:

* the tip near upright (reward above -0.5): the fraction of steps, the first such step (the
  horizon if never), the first fall (the first step after it with the tip down again; the horizon
  if never) and the fraction over the episode's second half;
* the mean |a| and the fraction of steps at the saturated action (|a| > 0.95);
* how much of the perturbation the gain set can express: on the visited transitions, the change
  from the training nominal P° (l = 0.6, g = 9.82), D = f_p(s, a) - f_0(s, a), against the best
  gain model, min over c in [0, 2] of |f_0(s, 0) + c (f_0(s, a) - f_0(s, 0)) - f_p(s, a)| (state
  coordinates scaled by the state box, angle differences wrapped): ``gain_explained`` is
  1 - sum residual^2 / sum |D|^2 and ``best_gain`` the mean best c, over the transitions inside the
  state box (``gain_fitted_fraction`` of them; absent where nothing changed, as at the training
  nominal);
* the reward over the episode's first and second halves, and the median over episodes of the cart's mean |x|
  and of the pole's mean |theta| (from upright) there.

Prints and writes one JSON object (default: this file's name with ``.json``).
"""
from __future__ import annotations

import torch

from mechanism import Recorder, large_values, run_cli

from torchrl_dr.angles import wrap_angle

#: today's label -> (preset, planner key or None, the label in that run's own results.csv)
METHODS = {
    "MVR+RFVI": ("rfvi_gain_dr_cartpole_ac40k", "mvr_rfvi", "MVR+RFVI [actor-critic-40k-gain-dr-history]"),
    "MVR+FVI": ("history_cartpole_ac40k", "mvr_fvi", "MVR+FVI [actor-critic-40k-history]"),
    "zero-action": ("rfvi_gain_dr_cartpole_ac40k", None, "zero-action"),
}
UPRIGHT = -0.5
SATURATED = 0.95
GAINS = (0.0, 2.0)


def _diff(sim, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    d = a - b
    for i in sim.angle_dims:
        d[..., i] = wrap_angle(d[..., i])
    low, high = (x.double() for x in sim.state_bounds)
    return d / ((high - low) / 2)


def gain_fit(training, t: dict[str, torch.Tensor]) -> tuple[float | None, float | None, float]:
    """(explained fraction, mean best gain, fraction of transitions fitted) of the visited
    transitions' change from ``training``; only the transitions whose state and next state lie in
    the state box are fitted (an explicit-Euler episode under a large gravity leaves it by orders
    of magnitude). ``None`` where nothing is fitted or nothing changed."""
    s, a = t["states"].reshape(-1, t["states"].shape[-1]), t["actions"].reshape(-1, t["actions"].shape[-1])
    nxt = t["next_states"].reshape(s.shape)
    low, high = (x.double() for x in training.state_bounds)
    inside = ((s >= low) & (s <= high) & (nxt >= low) & (nxt <= high)).all(-1)
    fitted = float(inside.double().mean())
    s, a, nxt = s[inside], a[inside], nxt[inside]
    if not len(s):
        return None, None, fitted
    f_a = training.query(s.to(training.dtype), a.to(training.dtype)).double()
    f_0 = training.query(s.to(training.dtype), torch.zeros_like(a).to(training.dtype)).double()
    delta = _diff(training, nxt, f_a)  # f_p - f_0(s, a)
    effect = _diff(training, f_a, f_0)  # f_0(s, a) - f_0(s, 0)
    ee = (effect ** 2).sum(-1)
    c = torch.where(ee > 0, 1 + (delta * effect).sum(-1) / ee.clamp_min(1e-300), torch.ones_like(ee))
    c = c.clamp(*GAINS)
    residual = (c - 1)[:, None] * effect - delta
    total = float((delta ** 2).sum())
    explained = 1.0 - float((residual ** 2).sum()) / total if total > 1e-12 * len(s) else None
    return explained, (float(c.mean()) if explained is not None else None), fitted


def metrics(rec: Recorder, ret: torch.Tensor, training, pert: str, value: float) -> dict[str, float]:
    t = rec.stacked()
    up = (t["rewards"] > UPRIGHT).double()  # [B, T]
    horizon = up.shape[1]
    first = torch.where(up.any(1), up.argmax(1).double(), torch.full((up.shape[0],), float(horizon)))
    # the first fall: the first step after the first upright one with the tip down again
    steps = torch.arange(horizon).expand_as(up)
    down = (up == 0) & (steps > first[:, None])
    fall = torch.where(down.any(1), down.double().argmax(1).double(), torch.full((up.shape[0],), float(horizon)))
    explained, best_gain, fitted = gain_fit(training, t)
    second = slice(horizon // 2, None)
    out = {"return": float(ret.mean()), "upright_fraction": float(up.mean()),
           "first_upright_step": float(first.mean()), "upright_second_half": float(up[:, second].mean()),
           "first_fall_step": float(fall.mean()),
           "reward_first_half": float(t["rewards"][:, :horizon // 2].sum(1).mean()),
           "reward_second_half": float(t["rewards"][:, second].sum(1).mean()),
           "abs_cart_second_half": float(t["next_states"][:, second, 0].abs().mean(1).median()),
           "abs_angle_second_half": float(wrap_angle(t["next_states"][:, second, 2]).abs().mean(1).median()),
           "mean_abs_action": float(t["actions"].abs().mean()),
           "saturated_fraction": float((t["actions"].abs() > SATURATED).any(-1).double().mean()),
           "gain_fitted_fraction": fitted}
    if explained is not None:
        out.update(gain_explained=explained, best_gain=best_gain)
    return out


def regime(proto: str, pert: str, value: float, values: list[float]) -> str | None:
    if value == 0.0:
        return "nominal"
    return f"large {pert}" if value in large_values(proto, pert, values) else None


def main() -> None:
    run_cli(__doc__, __file__, {"upright_reward": UPRIGHT, "saturated_threshold": SATURATED, "gain_set": list(GAINS)},
            METHODS, "rfvi_gain_dr_cartpole_ac40k", metrics, regime)


if __name__ == "__main__":
    main()
