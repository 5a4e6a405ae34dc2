"""Fault injection on the smoke pipeline: SIGKILL at random moments, resume, corrupt artefacts (JSON).

1. **Reference**: ``python -m torchrl_dr.run experiment=smoke`` runs uninterrupted once.
2. **Kills**: ``--kills N`` fresh runs, each killed with SIGKILL at a random moment, alternately
   *inside* a stage (a random fraction of its reference wall time after its ``[run ]`` line) and
   *between* stages (right after a ``[done]`` line), then resumed with the same command. The
   stages are targeted in turn, in a random order (``--kills 10`` covers the 10 stages of smoke). The
   resumed ``results.csv`` must be byte-identical to the reference.
3. **Artefact corruptions**: in a copy of the reference's artefacts, one artefact of each stage is
   damaged a different way (truncated / altered memmap dataset files, model / actor / loss files,
   meta.json, a deleted file, a planted extra file, a planted pickle payload); a rerun must report
   each one (``[corrupt]``), recompute it and reproduce the reference ``results.csv``.
4. **Checkpoint corruptions**: a run is killed once the SAC stage has written a resumable
   checkpoint; the checkpoint is altered, then truncated: each resume must refuse it with an
   error naming the file; after the checkpoint is removed the run resumes to the reference result.

Prints exactly one JSON object:

    {"kills", "kills_requested", "resumed_identical", "corruptions", "corruptions_detected",
     "corruptions_recomputed_identical", "payload_ran", "wall_s", "kill_trials": [...],
     "corruption_trials": [...]}

Usage: ``python benchmarks/fault_injection.py --kills 4 [--seed 0] [--tiny] [--workdir DIR]``
(``--tiny`` shrinks the smoke budgets further; the test suite uses it).

At real sizes: ``--experiment reacher --targets mvr,planner_mvr_fvi --no-artefact-trial
--no-checkpoint-trial -- algo.mvr_fvi.route=actor_critic eval.methods=[MVR+FVI] ...`` kills inside
the named stages only (in turn, as soon as each has written its first checkpoint) on that experiment
with those overrides; ``--stack-seeds 0,1``
runs each command as one stacked group of those seeds (``-m seed=0,1 stack=[seed]``, the
stackable stages trained stacked) and compares every seed's ``results.csv``.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parent.parent

#: resumable checkpoints in every training stage (not part of any key but the offline stages')
CHECKPOINTS = ["behavior.sac.checkpoint_every=25", "algo.checkpoint_every=5"]
#: --tiny: smaller than the smoke budgets (every stage still runs)
TINY = [
    "collector.budget=10", "behavior.sac.model_steps=60", "behavior.sac.true_steps=60",
    "behavior.sac.init_random_steps=30", "behavior.dataset.num_transitions=400", "behavior.dataset.num_envs=40",
    "eval.episodes=1", "eval.perturbations.length.values=[0.5]", "eval.plot=false",
]


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


#: the experiment and the stacked seeds of every command (set by ``main`` from the arguments)
SETUP: dict[str, Any] = {"experiment": "smoke", "stack_seeds": None}


def command(run_dir: Path, artefact_dir: Path | None, extra: list[str]) -> list[str]:
    seeds = SETUP["stack_seeds"]
    if seeds:  # one stacked group: hydra's sweep directory holds seed_<k>/ per run, one shared store
        cmd = [sys.executable, "-m", "torchrl_dr.run", "-m", f"experiment={SETUP['experiment']}",
               "seed=" + ",".join(str(k) for k in seeds), "stack=[seed]", f"hydra.sweep.dir={run_dir}",
               "hydra.sweep.subdir=seed_${seed}", f"artefact_dir={artefact_dir or run_dir / 'artefacts'}", *extra]
        return cmd
    cmd = [sys.executable, "-m", "torchrl_dr.run", f"experiment={SETUP['experiment']}", f"hydra.run.dir={run_dir}",
           *extra]
    if artefact_dir is not None:
        cmd.append(f"artefact_dir={artefact_dir}")
    return cmd


def results_of(run_dir: Path) -> bytes | None:
    """The run's ``results.csv`` bytes (a stacked group's: every seed's, in seed order); None if missing."""
    seeds = SETUP["stack_seeds"]
    files = [run_dir / f"seed_{k}" / "results.csv" for k in seeds] if seeds else [run_dir / "results.csv"]
    if not all(f.exists() for f in files):
        return None
    return b"".join(f.read_bytes() for f in files)


def timing_log(run_dir: Path) -> Path:
    seeds = SETUP["stack_seeds"]
    return run_dir / f"seed_{seeds[0]}" / "timings.json" if seeds else run_dir / "timings.json"


def run_to_end(cmd: list[str], timeout: float = 900) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "1"}
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)


def run_and_kill(cmd: list[str], target: str, mode: str, fraction: float, ref_wall: dict[str, float],
                 wait_for: str | None = None) -> dict[str, Any]:
    """Runs ``cmd`` and SIGKILLs it inside stage ``target`` or right after it finished.

    Args:
        cmd: the pipeline command.
        target: stage name (as in ``[run ] <stage>``; artefact prefix).
        mode: ``inside`` (``fraction`` of the stage's reference wall time after it starts) or
            ``between`` (as soon as ``[done] <stage>`` is printed).
        fraction: see ``mode``.
        ref_wall: reference wall time per stage.
        wait_for: glob of a file to wait for (then kill at once), instead of the timer.

    Returns:
        Where the kill landed: ``{"target", "mode", "killed", "in_stage", "after_stage", "t_s"}``.
    """
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "1"}
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, bufsize=1)
    state: dict[str, Any] = {"current": None, "last_done": None, "killed": False}
    lock = threading.Lock()
    t0 = time.perf_counter()

    def kill() -> None:
        with lock:
            if proc.poll() is None and not state["killed"]:
                os.killpg(proc.pid, signal.SIGKILL)
                state.update(killed=True, t_s=time.perf_counter() - t0, in_stage=state["current"],
                             after_stage=state["last_done"])

    def watch_file() -> None:
        while proc.poll() is None and not state["killed"]:
            if glob.glob(wait_for):
                kill()
                return
            time.sleep(0.02)

    if wait_for is not None:
        threading.Thread(target=watch_file, daemon=True).start()
    timer = None
    for line in proc.stdout:
        m = re.match(r"\[(run |done)\] (\S+?)[ :]", line)
        if not m:
            continue
        what, stage = m.group(1), m.group(2).split("-")[0]
        with lock:
            if what == "run ":
                state["current"] = stage
            else:
                state["current"], state["last_done"] = None, stage
        if wait_for is None and stage == target:
            if what == "run " and mode == "inside":
                timer = threading.Timer(fraction * ref_wall.get(target, 1.0), kill)
                timer.start()
            elif what == "done" and mode == "between":
                kill()
    proc.wait()
    if timer is not None:
        timer.cancel()
    return {"target": target, "mode": mode, "killed": state["killed"], "in_stage": state.get("in_stage"),
            "after_stage": state.get("after_stage"), "t_s": round(state.get("t_s", 0.0), 2), "rc": proc.returncode}


# ------------------------------------------------------------------------------------ corruptions
class Payload:
    """Unpickling runs code (writes ``marker``): the payload an attacker would plant."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('payload ran')",))


def _flip(path: Path) -> None:
    data = bytearray(path.read_bytes())
    pos = len(data) // 2
    data[pos] ^= 0x01
    path.write_bytes(bytes(data))


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _one(art: Path, pattern: str) -> Path:
    files = sorted(art.glob(pattern))
    if not files:
        raise FileNotFoundError(f"{art} has no file matching {pattern}")
    return files[0]


def artefact_corruptions(marker: Path) -> list[tuple[str, str, Any]]:
    """(stage prefix, description, damage(artefact_dir)) for one artefact of each stage."""

    def alter_meta(art: Path) -> None:
        text = (art / "meta.json").read_text()
        (art / "meta.json").write_text(re.sub(r'"queries": (\d+)', lambda m: f'"queries": {int(m.group(1)) + 1}', text, 1))

    def plant_payload(art: Path) -> None:
        torch.save({"state": Payload(str(marker))}, art / "loss.pt")

    return [
        ("mvr", "flip a byte of model.pt", lambda a: _flip(a / "model.pt")),
        ("dataset_model", "truncate a memmap file of the dataset", lambda a: _truncate(_one(a, "storage/**/*.memmap"))),
        ("dataset_simulator", "flip a byte of a memmap file of the dataset",
         lambda a: _flip(max(a.glob("storage/**/*.memmap"), key=lambda p: p.stat().st_size))),
        ("behavior_model", "truncate actor.pt", lambda a: _truncate(a / "actor.pt")),
        ("baseline_true", "alter a value in meta.json", alter_meta),
        ("offline_mvr_rfqi", "replace loss.pt by a pickle payload", plant_payload),
        ("offline_mvr_fqi", "plant an extra file", lambda a: (a / "storage.memmap").write_bytes(b"\0" * 64)),
        ("offline_rfqi", "truncate meta.json", lambda a: _truncate(a / "meta.json")),
        ("offline_fqi", "delete method.json", lambda a: (a / "method.json").unlink()),
        ("evaluation", "flip a byte of results.csv", lambda a: _flip(a / "results.csv")),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--kills", type=int, default=4, help="kill/resume trials")
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill moments")
    parser.add_argument("--tiny", action="store_true", help="budgets below the smoke experiment's")
    parser.add_argument("--no-checkpoint-trial", action="store_true", help="skip the checkpoint corruptions")
    parser.add_argument("--no-artefact-trial", action="store_true", help="skip the artefact corruptions")
    parser.add_argument("--workdir", type=Path, default=None, help="keep the runs here (default: a temp dir)")
    parser.add_argument("--experiment", default="smoke", help="the hydra experiment (default: smoke)")
    parser.add_argument("--targets", default="", help="comma-separated stages to kill inside (default: every stage)")
    parser.add_argument("--stack-seeds", default="", help="comma-separated seeds of one stacked group")
    parser.add_argument("overrides", nargs="*", help="hydra overrides after --")
    args = parser.parse_args()
    if args.kills < 0:
        parser.error(f"--kills must be >= 0, got {args.kills}")
    if args.tiny and args.experiment != "smoke":
        parser.error(f"--tiny shrinks the smoke experiment; got --experiment {args.experiment}")
    seeds = [int(k) for k in args.stack_seeds.split(",") if k.strip()]
    if args.stack_seeds and len(seeds) < 2:
        parser.error(f"--stack-seeds needs at least two seeds, got {args.stack_seeds!r}")
    SETUP.update(experiment=args.experiment, stack_seeds=seeds or None)
    rng = random.Random(args.seed)
    given = {o.split("=", 1)[0].lstrip("+~") for o in args.overrides}
    extra = [c for c in CHECKPOINTS if c.split("=", 1)[0] not in given] + (TINY if args.tiny else []) + list(args.overrides)
    work = args.workdir or Path(tempfile.mkdtemp(prefix="fault_injection_"))
    work.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()

    # 1. reference
    log(f"[fault] reference run in {work / 'ref'}")
    ref = run_to_end(command(work / "ref", None, extra))
    if ref.returncode != 0:
        raise SystemExit(f"reference run failed:\n{ref.stdout[-3000:]}\n{ref.stderr[-3000:]}")
    reference = results_of(work / "ref")
    timings = json.loads(timing_log(work / "ref").read_text())["stages"]
    ref_wall = {e["artefact"].rsplit("-", 1)[0]: float(e["wall_s"]) for e in timings}
    stages_in_order = [e["artefact"].rsplit("-", 1)[0] for e in timings]
    chosen = [t.strip() for t in args.targets.split(",") if t.strip()]
    unknown = [t for t in chosen if t not in stages_in_order]
    if unknown:
        raise SystemExit(f"--targets names {unknown}, not stages of the reference run; its stages are {stages_in_order}")

    # 2. kills
    # every stage is a target in turn (in a random order), alternately inside and right after it;
    # with --targets, inside each named stage in turn
    targets = chosen or stages_in_order[:]
    if not chosen:
        rng.shuffle(targets)
    kill_trials = []
    for i in range(args.kills):
        mode = "inside" if chosen or i % 2 == 0 else "between"
        target = targets[i % len(targets)]
        if mode == "between" and target == stages_in_order[-1]:
            mode = "inside"  # nothing runs after the last stage but the report
        fraction = rng.uniform(0.05, 0.95)
        run_dir = work / f"kill_{i}"
        # --targets: SIGKILL as soon as the stage has written its first checkpoint (a kill timed from
        # the reference's wall time may land after the stage on a machine whose load changed)
        wait = str(run_dir / "artefacts" / f"{target}-*.work" / "*.pt") if chosen else None
        trial = run_and_kill(command(run_dir, None, extra), target, mode, fraction, ref_wall, wait_for=wait)
        resumed = run_to_end(command(run_dir, None, extra))
        trial.update(
            fraction=round(fraction, 3), resume_rc=resumed.returncode,
            skipped_on_resume=resumed.stdout.count("[skip]"),
            identical=resumed.returncode == 0 and results_of(run_dir) == reference,
        )
        if resumed.returncode != 0:
            trial["resume_error"] = (resumed.stderr or resumed.stdout)[-800:]
        log(f"[fault] kill {i}: {trial}")
        kill_trials.append(trial)

    corruption_trials: list[dict[str, Any]] = []
    marker = work / "payload_ran"
    # 3. artefact corruptions, all in one rerun on a copy of the reference artefacts
    recomputed_identical = None
    if not args.no_artefact_trial:
        arts = work / "corrupt" / "artefacts"
        shutil.copytree(work / "ref" / "artefacts", arts)
        planned = []
        for prefix, what, damage in artefact_corruptions(marker):
            dirs = sorted(p for p in arts.glob(f"{prefix}-*") if p.is_dir() and re.fullmatch(rf"{prefix}-[0-9a-f]{{12}}", p.name))
            if not dirs:
                continue
            damage(dirs[0])
            planned.append((dirs[0].name, what))
        rerun = run_to_end(command(work / "corrupt" / "run", arts, extra))
        reported = set(re.findall(r"^\[corrupt\] \S+ \((\S+)\)", rerun.stdout, flags=re.M))
        for name, what in planned:
            corruption_trials.append({"target": name, "damage": what, "detected": name in reported,
                                      "how": "recomputed" if name in reported else None})
        recomputed_identical = rerun.returncode == 0 and results_of(work / "corrupt" / "run") == reference
        log(f"[fault] artefact corruptions: {len(reported)}/{len(planned)} reported, identical={recomputed_identical}")

    # 4. checkpoint corruptions: kill once the SAC stage wrote a checkpoint, damage it, resume
    if not args.no_checkpoint_trial:
        run_dir = work / "ckpt"
        pattern = str(run_dir / "artefacts" / "behavior_model-*.work" / "sac_checkpoint.pt")
        trial = run_and_kill(command(run_dir, None, extra), "behavior_model", "inside", 0.0, ref_wall, wait_for=pattern)
        cks = glob.glob(pattern)
        if trial["killed"] and cks:
            ck = Path(cks[0])
            for what, damage in (("flip a byte of the SAC checkpoint", _flip), ("truncate the SAC checkpoint", _truncate)):
                backup = ck.read_bytes()
                damage(ck)
                resumed = run_to_end(command(run_dir, None, extra))
                out = resumed.stdout + resumed.stderr
                detected = resumed.returncode != 0 and f"{ck} is corrupt" in out
                corruption_trials.append({"target": str(ck.relative_to(run_dir)), "damage": what, "detected": detected,
                                          "how": "refused with an error naming the file" if detected else None})
                ck.write_bytes(backup)  # the next damage starts from the intact file
            ck.unlink()
            ck.with_name(ck.name + ".sha256").unlink()
            final = run_to_end(command(run_dir, None, extra))
            trial["restart_identical"] = final.returncode == 0 and results_of(run_dir) == reference
        log(f"[fault] checkpoint trial: {trial}")
        corruption_trials.append({"target": "behavior_model checkpoint run", "damage": None,
                                  "detected": None, "restart_identical": trial.get("restart_identical")})

    damaged = [c for c in corruption_trials if c["damage"] is not None]
    result = {
        "kills": sum(t["killed"] for t in kill_trials),
        "kills_requested": args.kills,
        "resumed_identical": sum(t["killed"] and t["identical"] for t in kill_trials),
        "kills_inside_stage": sum(t["killed"] and t["in_stage"] is not None for t in kill_trials),
        "kills_between_stages": sum(t["killed"] and t["in_stage"] is None for t in kill_trials),
        "corruptions": len(damaged),
        "corruptions_detected": sum(bool(c["detected"]) for c in damaged),
        "corruptions_recomputed_identical": recomputed_identical,
        "payload_ran": marker.exists(),
        "tiny": args.tiny,
        "experiment": args.experiment,
        "stack_seeds": seeds,
        "overrides": list(args.overrides),
        "reference_wall_s": round(sum(ref_wall.values()), 1),
        "wall_s": round(time.perf_counter() - t_start, 1),
        "kill_trials": kill_trials,
        "corruption_trials": corruption_trials,
    }
    print(json.dumps(result))
    if args.workdir is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
