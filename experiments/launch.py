"""One launcher for the named experiment presets (each a hydra run of ``python -m torchrl_dr.run``).

Usage:
    python experiments/launch.py --list
    python experiments/launch.py <preset> [--seeds 0 1 2] [--threads 1] [--dry-run] [-- extra overrides]

In the extra overrides ``{seed}`` stands for the seed of each run, e.g.
``-- artefact_dir=outputs/planners_pendulum/seed_{seed}/artefacts`` reuses another preset's
MVR model and planner fits (same settings, same hash) instead of recomputing them.

A preset names the experiment, the run name (``outputs/<name>/seed_<k>/``) and its overrides. The
seeds run one after another in this process's shell (resumable: a rerun skips finished stages);
launch several presets side by side with ``nohup ... &`` and one thread each. The rows of a
preset are put beside the paper-settings rows with ``python experiments/merge.py <env> <name>``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

PLANNERS = "eval.methods=[MVR+RFVI,MVR+FVI]"

#: preset -> (experiment, run name, overrides)
PRESETS: dict[str, tuple[str, str, list[str]]] = {
    # issue 12: robust planning on the learned model, at the paper's MVR budgets (60 / 150 / 2000)
    "planners_pendulum": ("pendulum", "planners_pendulum", [PLANNERS]),
    "planners_pendulum_action": ("pendulum_action", "planners_pendulum_action", [PLANNERS]),
    "planners_cartpole": ("cartpole", "planners_cartpole", [PLANNERS]),
    "planners_reacher": ("reacher", "planners_reacher", [PLANNERS]),
    # the three radius rules side by side (no true-environment query chooses rho)
    "rfvi_calibrated_pendulum": ("pendulum", "rfvi_calibrated_pendulum", [
        "eval.methods=[MVR+RFVI]", "algo.mvr_rfvi.radius_rule=calibrated", "algo.mvr_rfvi.tag=calibrated"]),
    "rfvi_price_pendulum": ("pendulum", "rfvi_price_pendulum", [
        "eval.methods=[MVR+RFVI]", "algo.mvr_rfvi.radius_rule=price", "algo.mvr_rfvi.tag=price"]),
    # "robust, or just a shorter horizon?": TV over S at rho = 0.3 against the nominal planner at
    # gamma (1 - rho) = 0.98 * 0.7, and the epistemic KL set (beta = 3) against both
    "horizon_control_pendulum": ("pendulum", "horizon_control_pendulum", [
        PLANNERS, "algo.mvr_rfvi.target=tv_s", "algo.mvr_rfvi.rho=0.3", "algo.mvr_rfvi.tag=tv_s-0.3",
        "algo.mvr_fvi.gamma=0.686", "algo.mvr_fvi.tag=gamma-0.686"]),
    "epistemic_kl_pendulum": ("pendulum", "epistemic_kl_pendulum", [
        "eval.methods=[MVR+RFVI]", "algo.mvr_rfvi.epistemic_beta=3.0", "algo.mvr_rfvi.rho=0.3",
        "algo.mvr_rfvi.tag=epistemic-kl-0.3"]),
}


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    extra: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("preset", nargs="?", choices=sorted(PRESETS))
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--dry-run", action="store_true", help="print the commands only")
    p.add_argument("--list", action="store_true", help="list the presets")
    args = p.parse_args(argv)
    if args.list or args.preset is None:
        for name, (exp, run, ov) in sorted(PRESETS.items()):
            print(f"{name}: experiment={exp} name={run} {' '.join(ov)}")
        return
    if args.threads < 1:
        raise SystemExit(f"--threads must be >= 1, got {args.threads}")
    exp, run, overrides = PRESETS[args.preset]
    env = {**os.environ, "OMP_NUM_THREADS": str(args.threads)}
    for seed in args.seeds:
        cmd = [sys.executable, "-m", "torchrl_dr.run", f"experiment={exp}", f"name={run}", f"seed={seed}",
               f"num_threads={args.threads}", "progress=false", *overrides,
               *(o.replace("{seed}", str(seed)) for o in extra)]
        print(" ".join(cmd), flush=True)
        if not args.dry_run:
            subprocess.run(cmd, env=env, check=True)


if __name__ == "__main__":
    main()
