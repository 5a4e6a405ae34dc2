"""Shared machinery of the mechanism probes: rerun a finished evaluation's points with a recorder.

A probe reloads the policies of finished runs (``outputs/<preset>/seed_<k>``), rolls each out
through the evaluation harness (:func:`torchrl_dr.eval.harness.rollout_returns`, the same episode
streams as the evaluation stage, so the returns equal ``results.csv``'s episode by episode for the
policies whose acting is deterministic) on a recording simulator, and summarises what the recorder
saw at the nominal value and at the large values of every sweep (``experiments/report.py``'s
definition of "large").
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from collections import defaultdict
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "experiments"))

from report import LARGE_PAPER_TEXT  # noqa: E402

from torchrl_dr.eval.harness import Perturbation, evaluation_sims, point_seed, rollout_returns  # noqa: E402
from torchrl_dr.pipeline import stages  # noqa: E402
from torchrl_dr.pipeline.config import eval_protocol, perturbation_configs  # noqa: E402
from torchrl_dr.pipeline.stages.evaluation import zero_action_policy  # noqa: E402
from torchrl_dr.pipeline.stages.planner import load_planner_policy  # noqa: E402

#: the run directory suffix of each protocol's evaluation (``launch.py <preset> --protocol released``)
PROTOCOL_SUFFIX = {"paper_text": "", "released_code": "_released"}


class Recorder:
    """A simulator that keeps every step's state, action and next state (episodes x steps)."""

    def __init__(self, sim: Any) -> None:
        self.sim = sim
        self.states: list[torch.Tensor] = []
        self.actions: list[torch.Tensor] = []
        self.next_states: list[torch.Tensor] = []
        self.rewards: list[torch.Tensor] = []
        self.first: torch.Tensor | None = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self.sim, name)

    def sample_initial_state(self, *args: Any, **kwargs: Any) -> torch.Tensor:
        self.first = self.sim.sample_initial_state(*args, **kwargs)
        return self.first

    def reward(self, state: torch.Tensor, action: torch.Tensor, next_state: torch.Tensor) -> torch.Tensor:
        r = self.sim.reward(state, action, next_state)
        self.states.append(state.double())
        self.actions.append(action.double())
        self.next_states.append(next_state.double())
        self.rewards.append(r.double())
        return r

    def stacked(self) -> dict[str, torch.Tensor]:
        """``states``, ``actions``, ``next_states`` [B, T, d] and ``rewards`` [B, T]."""
        return {k: torch.stack(getattr(self, k), 1) for k in ("states", "actions", "next_states", "rewards")}


def large_values(proto: str, pert: str, values: list[float]) -> list[float]:
    """``report.py``'s large values of a sweep (paper text: fixed; released: the far third)."""
    if proto == "paper_text":
        return [v for v in values if v in LARGE_PAPER_TEXT.get(pert, ())]
    far = sorted(values, key=lambda v: (abs(v), v))
    return sorted(far[len(far) - max(1, len(far) // 3):])


def committed_returns(run: Path, label: str) -> dict[tuple[str, float], list[float]]:
    """``(perturbation, value) -> returns`` of ``label`` in a run's own ``results.csv``."""
    out: dict[tuple[str, float], list[float]] = defaultdict(list)
    with open(run / "results.csv") as f:
        for r in csv.DictReader(f):
            if r["method"] == label:
                out[(r["perturbation"], float(r["value"]))].append(float(r["return"]))
    return out


def planner_policy(run: Path, key: str | None, nominal: Any) -> Any:
    """The policy of planner ``algo.<key>`` of a finished run (``None``: the zero-action reference)."""
    if key is None:
        return zero_action_policy(nominal)
    cfg = OmegaConf.load(run / "config.yaml")
    env_cfg = OmegaConf.to_container(cfg.env, resolve=True)
    arts = {s["stage"]: s["artefact"] for s in json.loads((run / "timings.json").read_text())["stages"]}
    art_dir = Path(cfg.artefact_dir) if cfg.artefact_dir else run / "artefacts"
    art_dir = art_dir if art_dir.is_absolute() else ROOT / art_dir
    settings = OmegaConf.to_container(cfg.algo[key], resolve=True)
    return load_planner_policy(art_dir / arts[f"planner_{key}"], art_dir / arts["mvr"], env_cfg, settings,
                               stages.stage_seed(int(cfg.seed), "planner", key))


def _mean_of(dicts: list[dict[str, float]]) -> dict[str, float]:
    """Per metric, the mean over the dicts that have it (a metric a point cannot give is averaged
    over the others)."""
    names = dict.fromkeys(k for d in dicts for k in d)
    return {k: sum(d[k] for d in dicts if k in d) / sum(k in d for d in dicts) for k in names}


def probe(methods: Mapping[str, tuple[str, str | None, str]], reference: str, seeds: list[int], outputs: Path,
          metrics: Callable[[Recorder, torch.Tensor, Any, str, float], dict[str, float]],
          regimes: Callable[[str, str, float, list[float]], str | None] | None = None) -> dict[str, Any]:
    """Reruns the nominal and large points of every method, seed and protocol with a recorder.

    Args:
        methods: today's label -> (preset, planner key or None for zero-action, the label in that
            run's own ``results.csv``).
        reference: the preset whose ``config.yaml`` gives the env, the sweeps and the protocol.
        seeds: the seeds.
        outputs: the ``outputs`` directory of the finished runs.
        metrics: ``(recorder, returns, training nominal simulator, sweep, value) -> {name: value}``
            of one point (means over its episodes).
        regimes: ``(protocol, sweep, value, values) -> regime name or None`` (default: ``nominal``
            at 0, ``large`` at the large values).

    Returns:
        ``{"rows": [...], "return_matches_results": {...}}``: per protocol, method and regime the
        means over seeds of each seed's score, the mean over the sweeps of each sweep's mean over
        its points (as ``report.py`` scores; a metric absent from some points or seeds is averaged
        over the others), and whether the returns equal the committed ones.
    """
    def default_regime(proto: str, pert: str, value: float, values: list[float]) -> str | None:
        return "nominal" if value == 0.0 else "large" if value in large_values(proto, pert, values) else None

    regimes = regimes or default_regime
    per: dict[tuple[str, str, str], list[dict[str, float]]] = defaultdict(list)
    matches: dict[str, bool] = {}
    for seed in seeds:
        for proto, suffix in PROTOCOL_SUFFIX.items():
            cfg = OmegaConf.load(outputs / f"{reference}{suffix}" / f"seed_{seed}" / "config.yaml")
            env_cfg = OmegaConf.to_container(cfg.env, resolve=True)
            training = stages.build_simulator(env_cfg)
            nominal = eval_protocol(cfg).simulator(training)
            perts = [Perturbation(name=k, knob=q.knob, values=list(q["values"]), mode=q.mode, fixed=dict(q.fixed))
                     for k, q in perturbation_configs(cfg).items()]
            for label, (name, key, run_label) in methods.items():
                policy = planner_policy(outputs / name / f"seed_{seed}", key, nominal)
                committed = committed_returns(outputs / f"{name}{suffix}" / f"seed_{seed}", run_label)
                torch.manual_seed(stages.stage_seed(seed, "eval"))
                # regime -> sweep -> metric -> per-point values
                acc: dict[str, dict[str, dict[str, list[float]]]] = defaultdict(
                    lambda: defaultdict(lambda: defaultdict(list)))
                same = True
                for pert in perts:
                    values = [float(v) for v in pert.values]
                    for value, sim, e in evaluation_sims(nominal, pert):
                        regime = regimes(proto, pert.name, value, values)
                        if regime is None:
                            continue
                        rec = Recorder(sim)
                        gen = torch.Generator().manual_seed(point_seed(seed, pert.name, value))
                        ret = rollout_returns(rec, policy, int(cfg.eval.episodes), gen, random_action_prob=e)
                        ref = committed.get((pert.name, value))
                        same = same and ref is not None and len(ref) == len(ret) and all(
                            math.isclose(x, y, rel_tol=0, abs_tol=1e-9) for x, y in zip(ret.tolist(), ref))
                        for k, v in metrics(rec, ret, training, pert.name, value).items():
                            acc[regime][pert.name][k].append(v)
                for regime, sweeps in acc.items():  # the mean of the sweeps' means, as report.py scores
                    means = [{k: sum(v) / len(v) for k, v in d.items()} for d in sweeps.values()]
                    per[(proto, label, regime)].append(_mean_of(means))
                matches[f"{proto} {label} seed {seed}"] = same
                print(f"seed {seed} {proto} {label}: done (returns equal results.csv: {same})", file=sys.stderr)
    rows = []
    for (proto, label, regime), by_seed in per.items():
        row: dict[str, Any] = {"protocol": proto, "method": label, "regime": regime, "seeds": len(by_seed)}
        mean = _mean_of(by_seed)
        row.update({k: round(v, 4) for k, v in mean.items()})
        row["per_seed"] = {k: [round(s[k], 4) if k in s else None for s in by_seed] for k in mean}
        rows.append(row)
    return {"seeds": seeds, "rows": rows, "return_matches_results": matches}


def run_cli(doc: str, script: str, header: Mapping[str, Any], methods: Mapping[str, tuple[str, str | None, str]],
            reference: str, metrics: Callable[[Recorder, torch.Tensor, Any, str, float], dict[str, float]],
            regimes: Callable[[str, str, float, list[float]], str | None] | None = None) -> None:
    """A probe's command line: ``[--seeds ...] [--outputs DIR] [--out FILE]``; runs :func:`probe`,
    prints its JSON object (``header`` first) and writes it to ``--out`` (default: the script's
    name with ``.json``)."""
    p = argparse.ArgumentParser(description=doc.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--outputs", default=str(ROOT / "outputs"))
    p.add_argument("--out", default=str(Path(script).with_suffix(".json")))
    a = p.parse_args()
    out = {**header, **probe(methods, reference, a.seeds, Path(a.outputs), metrics, regimes)}
    text = json.dumps(out, indent=1)
    Path(a.out).write_text(text + "\n")
    print(text)
