"""Chaos sweep: a joblib multirun on one shared artefact_dir, its jobs and its launcher SIGKILLed at random, relaunched.

The sweep is ``seed`` x ``algo.mvr_rfqi.rho`` on the tiny smoke pipeline (MVR+RFQI only), run by
the joblib launcher (``hydra/launcher=local``) with ``--workers`` workers, plus one stacked
group (``stack=[seed]`` over ``--stacked-seeds`` at the first radius: its runs' SAC stages
are trained stacked), both pointed at one ``artefact_dir``. A launch runs the two multiruns one
after the other. While a launch runs, at a random moment (0 to ``--max-delay-s`` seconds after the 1st to 3rd
stage it starts, from the store's stage log), the process computing a running stage (a worker of
the launcher) or, at least once, the launcher itself (its whole process group) is SIGKILLed; the
sweep is then relaunched, unchanged, until a launch completes. The same jobs are also run
cleanly, one after the other (hydra's basic launcher), in a directory of their own.

Prints one JSON object::

    {"jobs", "kills", "kills_of_launcher", "kills_of_jobs", "kills_inside_a_stage", "relaunches", "complete",
     "identical_to_clean", "stages_computed_twice", "stale_locks_left", "partial_left", "wall_s", ...}

``complete``: every job's ``results.csv`` is there; ``identical_to_clean``: each is byte-equal to
the clean run's; ``stages_computed_twice``: from the store's stage log
(:data:`torchrl_dr.pipeline.artefacts.STAGE_LOG`), the number of stage starts of an artefact that
was already finished (must be 0); ``stale_locks_left``: lock files left in the artefact directory
after the sweep; ``partial_left``: ``.tmp`` directories left (a killed stage's partial output,
which a rerun of that stage deletes).

Small: ``python benchmarks/chaos_sweep.py --seeds 0 --radii 0.3,0.6 --stacked-seeds 1,2 --kills 2``
(4 jobs); the full run: ``--seeds 0,1,2 --radii 0.2,0.4,0.6,0.8,1.0 --stacked-seeds 3,4 --kills 8``
(17 jobs).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent

#: the tiny smoke pipeline, MVR+RFQI only (every stage it needs still runs)
TINY = [
    "experiment=smoke", "collector.budget=10", "behavior.sac.model_steps=60", "behavior.sac.init_random_steps=30",
    "behavior.dataset.num_transitions=400", "behavior.dataset.num_envs=40", "eval.episodes=1",
    "eval.perturbations.length.values=[0.5]", "eval.plot=false", "eval.methods=[MVR+RFQI]", "num_threads=1",
    "progress=false", "behavior.sac.checkpoint_every=25", "algo.checkpoint_every=5",
]


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def sweeps(args: argparse.Namespace, artefacts: Path, out: Path, launcher: list[str]) -> list[list[str]]:
    """The multirun commands of one launch: the plain sweep, then the stacked group."""
    base = [sys.executable, "-m", "torchrl_dr.run", "-m", *TINY, f"artefact_dir={artefacts}", *launcher]
    radii = args.radii.split(",")
    cmds = [[*base, f"seed={args.seeds}", f"algo.mvr_rfqi.rho={args.radii}", f"hydra.sweep.dir={out / 'plain'}",
             "hydra.sweep.subdir=${hydra.job.num}"]]
    if args.stacked_seeds:
        cmds.append([*base, f"seed={args.stacked_seeds}", f"algo.mvr_rfqi.rho={radii[0]}", "stack=[seed]",
                     f"hydra.sweep.dir={out / 'stacked'}", "hydra.sweep.subdir=${hydra.job.num}"])
    return cmds


def job_count(args: argparse.Namespace) -> int:
    n = len(args.seeds.split(",")) * len(args.radii.split(","))
    return n + (len(args.stacked_seeds.split(",")) if args.stacked_seeds else 0)


def _env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "1", "PYTHONPATH": str(ROOT)}


def _children(pid: int) -> list[int]:
    """Every descendant of ``pid`` (from /proc)."""
    kids: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        kids.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    out, todo = [], [pid]
    while todo:
        for child in kids.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return out


def _kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL the launcher and everything it started (its process group and any stray descendant)."""
    victims = [proc.pid, *_children(proc.pid)]
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    for pid in victims:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def launch(cmds: list[list[str]], kill: dict[str, Any] | None, logfile: Path, timeout: float,
           stage_log: Path | None = None) -> dict[str, Any]:
    """Runs the launch's multiruns in turn; with ``kill`` SIGKILLs the launcher or a job inside the sweep's work.

    ``kill`` is ``{"target": "launcher" | "job", "after_runs": k, "delay_s": d}``: once the store's
    stage log (``stage_log``) shows the k-th stage started in this launch, the kill comes ``d``
    seconds later: the launcher's whole process group, or the job process computing a running
    stage (a random worker when none is running).

    Returns:
        ``{"completed": bool, "killed": what was killed or None, "inside": the artefacts whose
        stage was running at the kill, "rc": [...]}``.
    """
    t0 = time.perf_counter()
    rcs, killed, inside = [], None, []
    offset = stage_log.stat().st_size if stage_log is not None and stage_log.exists() else 0
    running: dict[str, int] = {}  # artefact -> pid of the stages started and not finished in this launch
    started, deadline = 0, None
    with open(logfile, "a") as fh:
        for cmd in cmds:
            proc = subprocess.Popen(cmd, cwd=ROOT, env=_env(), stdout=fh, stderr=subprocess.STDOUT,
                                    start_new_session=True)
            while proc.poll() is None:
                now = time.perf_counter() - t0
                if kill is not None and killed is None and stage_log is not None and stage_log.exists():
                    with open(stage_log, "rb") as log_fh:
                        log_fh.seek(offset)
                        chunk = log_fh.read()
                    complete = chunk[: chunk.rfind(b"\n") + 1]
                    offset += len(complete)
                    for line in complete.decode().splitlines():
                        entry = json.loads(line)
                        if entry["event"] == "run":
                            running[entry["artefact"]] = int(entry["pid"])
                            started += 1
                        else:
                            running.pop(entry["artefact"], None)
                    if deadline is None and started >= kill["after_runs"]:
                        deadline = now + kill["delay_s"]
                if deadline is not None and killed is None and now >= deadline:
                    inside = sorted(running)
                    if kill["target"] == "launcher":
                        _kill_group(proc)
                        killed = "launcher"
                    else:
                        family = set(_children(proc.pid))
                        busy = sorted(pid for pid in running.values() if pid in family)
                        workers = busy or sorted(p for p in family if _is_worker(p))
                        if workers:  # a job's kill waits until the launcher has started its workers
                            os.kill(random.Random(deadline).choice(workers), signal.SIGKILL)
                            killed = "job"
                if now > timeout:
                    _kill_group(proc)
                    raise TimeoutError(f"a launch ran past {timeout} s: {cmd}")
                time.sleep(0.05)
            rcs.append(proc.returncode)
            if killed == "launcher" or proc.returncode != 0:
                # a killed job fails its multirun; whatever survived the launcher is ended too
                _kill_group(proc)
                break
    return {"completed": len(rcs) == len(cmds) and all(rc == 0 for rc in rcs), "killed": killed,
            "inside": inside, "rc": rcs}


def _is_worker(pid: int) -> bool:
    """A joblib (loky) worker process, which runs the jobs."""
    try:
        return b"LokyProcess" in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False


def results(out: Path) -> dict[str, bytes]:
    """``results.csv`` of every job of the launch's sweep directories, by its path relative to ``out``."""
    return {str(p.parent.relative_to(out)): p.read_bytes()
            for sweep in ("plain", "stacked") for p in sorted((out / sweep).glob("*/results.csv"))}


def computed_twice(artefacts: Path) -> tuple[int, int]:
    """(stage starts of an artefact already finished, stage starts in all) from the stage log."""
    from torchrl_dr.pipeline.artefacts import STAGE_LOG

    finished: set[str] = set()
    twice = starts = 0
    path = artefacts / STAGE_LOG
    for line in path.read_text().splitlines() if path.exists() else []:
        entry = json.loads(line)
        if entry["event"] == "run":
            starts += 1
            twice += entry["artefact"] in finished
        elif entry["event"] == "done":
            finished.add(entry["artefact"])
    return twice, starts


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", default="0,1", help="seeds of the plain sweep (comma-separated)")
    parser.add_argument("--radii", default="0.2,0.4,0.6,0.8", help="algo.mvr_rfqi.rho values (comma-separated)")
    parser.add_argument("--stacked-seeds", default="2,3",
                        help="seeds of the stacked group at the first radius ('' for none)")
    parser.add_argument("--workers", type=int, default=4, help="joblib workers")
    parser.add_argument("--kills", type=int, default=8, help="SIGKILLs in all (at least one of the launcher)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill moments and targets")
    parser.add_argument("--max-delay-s", type=float, default=3.0,
                        help="a kill comes uniformly 0 to this many seconds after the 1st to 3rd stage started "
                             "in its launch")
    parser.add_argument("--timeout", type=float, default=1800, help="seconds a launch may take")
    parser.add_argument("--workdir", type=Path, default=None, help="keep everything here (default: a temp dir)")
    args = parser.parse_args(argv)
    if args.kills < 1:
        parser.error(f"--kills={args.kills} must be >= 1 (one of them kills the launcher)")
    work = args.workdir or Path(tempfile.mkdtemp(prefix="chaos_sweep_"))
    work.mkdir(parents=True, exist_ok=True)
    rng = random.Random(args.seed)
    t_start = time.perf_counter()

    log(f"[chaos] clean sequential run in {work / 'clean'}")
    t0 = time.perf_counter()
    clean_cmds = sweeps(args, work / "clean" / "artefacts", work / "clean", ["hydra/launcher=basic"])
    clean = launch(clean_cmds, None, work / "clean.log", args.timeout)
    if not clean["completed"]:
        raise SystemExit(f"the clean run failed ({clean['rc']}); see {work / 'clean.log'}")
    clean_wall = time.perf_counter() - t0
    reference = results(work / "clean")

    sys.path.insert(0, str(ROOT))  # this checkout's torchrl_dr, as the launched jobs use (PYTHONPATH)
    from torchrl_dr.pipeline.artefacts import STAGE_LOG

    stage_log = work / "chaos" / "artefacts" / STAGE_LOG
    chaos_cmds = sweeps(args, work / "chaos" / "artefacts", work / "chaos",
                        ["hydra/launcher=local", f"hydra.launcher.n_jobs={args.workers}"])
    # the launcher at least once, a job at least once (when there are two kills or more), the rest at random
    targets = ["launcher", "job"][: args.kills]
    targets += ["job" if rng.random() < 0.75 else "launcher" for _ in range(args.kills - len(targets))]
    rng.shuffle(targets)
    launches, kills = [], Counter()
    while True:
        kill = None
        if len(launches) < len(targets):
            kill = {"target": targets[len(launches)], "after_runs": rng.randint(1, 3),
                    "delay_s": round(rng.uniform(0.0, args.max_delay_s), 2)}
        log(f"[chaos] launch {len(launches) + 1}" + (
            f": SIGKILL the {kill['target']} {kill['delay_s']:.1f} s after stage start {kill['after_runs']}" if kill
            else ": no kill"))
        got = launch(chaos_cmds, kill, work / "chaos.log", args.timeout, stage_log)
        launches.append({**(kill or {}), **got})
        if got["killed"]:
            kills[got["killed"]] += 1
        if got["completed"] and not got["killed"]:
            break
        if got["completed"]:
            continue  # the killed worker had no job left: launch again (the next kill, if any)
        if not got["killed"]:
            raise SystemExit(f"a launch failed without a kill ({got['rc']}); see {work / 'chaos.log'}")
    chaos = results(work / "chaos")
    twice, starts = computed_twice(work / "chaos" / "artefacts")
    arts = work / "chaos" / "artefacts"
    report = {
        "jobs": job_count(args),
        "workers": args.workers,
        "kills": sum(kills.values()),
        "kills_of_launcher": kills["launcher"],
        "kills_of_jobs": kills["job"],
        "kills_inside_a_stage": sum(1 for launch_ in launches if launch_["killed"] and launch_["inside"]),
        "relaunches": len(launches) - 1,
        "complete": len(chaos) == job_count(args),
        "identical_to_clean": len(chaos) == job_count(args) and chaos == reference,
        "stages_computed_twice": twice,
        "stage_starts": starts,
        "stale_locks_left": len(list(arts.glob(".*.lock"))),
        "partial_left": len(list(arts.glob("*.tmp"))),
        "clean_wall_s": round(clean_wall, 1),
        "wall_s": round(time.perf_counter() - t_start, 1),
        "launches": launches,
        "workdir": str(work),
    }
    print(json.dumps(report, sort_keys=True))
    return report


if __name__ == "__main__":
    main()
