"""Aggregates the offline-chain study's runs (the ``chain_*`` presets of experiments/launch.py) into results/pendulum/.

Usage: python experiments/collect_offline_study.py [OUTPUTS [ARTEFACTS]]
    (defaults: ``outputs`` and ``outputs/chain/artefacts``, where ``python experiments/launch.py chain_<name>``
    writes; the published study ran as ``RUNS/outputs`` and ``RUNS/artefacts``)

For every run directory OUTPUTS/chain_<name>/seed_<s>/ its per-episode ``results.csv`` rows replace
those of run ``<RUN_PREFIX>/<name>_seed<s>`` in ``results/pendulum/ablations.csv`` (the ``run`` column),
and its row replaces that of (run, seed) in ``results/pendulum/<SUMMARY>``: the
method's return at nominal, over the grid and on the large third of the grid (as
experiments/ablation.py), the offline stage's final critic Q (``pred_value``, mean over its minibatch
at the last log row), target and TV floor, and the backup-count prediction of the reference notes
(section 8): with n_b backups (N tau for Polyak tau, N / M for a hard copy every M updates) a
critic started at 0 reaches about r_bar (1 - gamma^n_b) / (1 - gamma), r_bar the dataset's mean
reward mapped to [0, 1].
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ablation import seed_stats  # noqa: E402
from aggregate import read_csv, replace_rows, write_csv  # noqa: E402

DST = Path("results") / "pendulum"
#: the published names of the study's rows (``run`` column of ablations.csv: ``<RUN_PREFIX>/<name>_seed<s>``)
#: and of its summary table; they stay as published, so that a rerun replaces its rows
RUN_PREFIX = "chain"
SUMMARY = "chain_summary.csv"


def _reward_bounds(env: str) -> tuple[float, float]:
    from torchrl_dr.envs import make_simulator

    return tuple(float(b) for b in make_simulator(env).reward_bounds)


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    outputs = Path(argv[0]) if argv else Path("outputs")
    artefacts = Path(argv[1]) if len(argv) > 1 else outputs / "chain" / "artefacts"
    rows, episodes_all = [], []
    for run_dir in sorted(outputs.glob("chain_*/seed_*")):
        results = run_dir / "results.csv"
        timings = run_dir / "timings.json"
        if not results.exists() or not timings.exists():
            continue
        name, seed = run_dir.parent.name[len("chain_"):], int(run_dir.name[len("seed_"):])
        cfg = yaml.safe_load((run_dir / "config.yaml").read_text())
        algo = cfg["algo"]
        entries = json.loads(timings.read_text())["stages"]
        offline = [e for e in entries if e["stage"].startswith("offline_")]
        episodes = read_csv(results)
        episodes_all += [{"run": f"{RUN_PREFIX}/{name}_seed{seed}", **r} for r in episodes]
        r_min, r_max = _reward_bounds(cfg["env"]["name"])
        for e in offline:
            key = e["stage"][len("offline_"):]
            method = cfg["algo"][key]
            meta = json.loads((artefacts / e["artefact"] / "meta.json").read_text())
            final = meta.get("final", {})
            label = {"mvr_rfqi": "MVR+RFQI", "mvr_fqi": "MVR+FQI", "rfqi": "RFQI", "fqi": "FQI"}[key]
            stats = seed_stats(episodes, label)["length"]
            source = "dataset_model" if method["data"] == "model" else "dataset_simulator"
            ds = [d for d in entries if d["stage"] == source]
            mean_r = json.loads((artefacts / ds[0]["artefact"] / "meta.json").read_text())["mean_reward"]
            r_bar = (mean_r - r_min) / (r_max - r_min)
            n = int(method["steps"])
            backups = n * float(algo["tau"]) if algo["target_update"] == "soft" else n / int(algo["target_update_period"])
            gamma = float(algo["gamma"])
            rows.append({
                "run": name, "seed": seed, "method": label, "steps": n, "batch_size": method["batch_size"],
                # a radius rule's chosen rho (meta "radius"), else the configured one
                "rho": meta.get("radius", {}).get("rho", method["rho"]) if method["robust"] else "", "tv_target": method["tv_target"] if method["robust"] and method["divergence"] == "tv" and not int(method.get("k_samples", 0)) else "",
                "target_update": algo["target_update"],
                "tau_or_period": algo["tau"] if algo["target_update"] == "soft" else algo["target_update_period"],
                "angle_features": algo["angle_features"],
                "nominal": round(stats[0], 2), "grid": round(stats[1], 2), "large_third": round(stats[2], 2),
                "episodes_per_value": stats[4],
                "final_Q": round(final.get("pred_value", float("nan")), 3),
                "final_target": round(final.get("target_value", float("nan")), 3),
                "tv_floor": round(final["tv_floor_value"], 3) if "tv_floor_value" in final else "",
                "backups_n_b": round(backups, 2), "r_bar_mapped": round(r_bar, 4),
                "predicted_Q": round(r_bar * (1 - gamma**backups) / (1 - gamma), 3),
                "update_s": round(e.get("update_s", 0.0), 1),
            })
    if not rows:
        raise SystemExit(f"no finished chain_* runs under {outputs}")
    summary = DST / SUMMARY
    old = read_csv(summary) if summary.exists() else []
    write_csv(summary, replace_rows(old, [{k: str(v) for k, v in r.items()} for r in rows],
                                    key=lambda r: (r["run"], str(r["seed"]))), list(rows[0]))
    ablations = DST / "ablations.csv"
    old = read_csv(ablations) if ablations.exists() else []
    write_csv(ablations, replace_rows(old, episodes_all, key=lambda r: r["run"]))
    for r in rows:
        print(r)


if __name__ == "__main__":
    main()
