"""Puts the rows of extra runs beside the paper-settings rows in ``results/<env>/``.

Usage: ``python experiments/merge.py <env> <run name> [<run name> ...] [--keep-old-as <tag>] [--seeds <k> ...]``
(``--seeds``: merge only those seeds of the runs; ``--keep-old-as``: before the new rows replace
those of a (method, seed) whose episodes differ, the old rows are kept as ``<method> [<tag>]``:
e.g. the appendix-default rows beside the reruns with new defaults; a kept copy is never
overwritten, so merging again changes nothing).

For every ``outputs/<run name>/seed_<k>/`` that finished (holds a results.csv):

* its rows (plain planner rows of a former default route relabelled by ``labels.py``) replace the rows of the same methods (and seed, and evaluation protocol) in
  ``results/<env>/results.csv``; a (method, seed) that several of the named runs hold (the zero-action reference) is taken once,
  after checking the copies agree;
* its stage timings replace those of the same (run name, seed) in ``results/<env>/timings.csv``
  (rows of a new run are appended);
* its own results.csv, report.md, config.yaml and timings.json go into
  ``results/archive/<env>.tar.xz`` as ``<env>/seed_<k>/<run name>/``. A stage the run resumed
  after a kill, whose earlier attempts left no cost record (a version before attempts were
  recorded; its artefact store's stage log shows the attempts), is marked ``uncounted_attempts``,
  a lower bound, or takes the cost of an archived uninterrupted computation of the same artefact
  (``cost_from``; the partial figures are kept under ``resumed``) (:func:`costed_timings`).

Then report.md, the plots and summary.md of ``results/<env>/`` are rebuilt from the merged tables
(``experiments/aggregate.py``). Merging the same finished runs again changes nothing, so a run
whose remaining seeds finish later is merged by rerunning the same command.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import archive  # noqa: E402
from aggregate import finished_runs, read_csv, replace_rows, row_key, run_files, summarise, timing_rows  # noqa: E402
from labels import relabel, run_config  # noqa: E402

from torchrl_dr.pipeline.artefacts import attempts_of_last_computation  # noqa: E402
from torchrl_dr.pipeline.costs import cost_is_known  # noqa: E402

#: the cost fields of a stage entry in ``timings.json``
COST_FIELDS = ("wall_s", "cpu_s", "peak_rss_mb")


def artefact_root(run: Path) -> Path:
    """The artefact store a run directory's stages ran in (its ``config.yaml``'s ``artefact_dir``,
    relative to the directory the run was launched from, as here; default ``<run>/artefacts``)."""
    configured = run_config(run).get("artefact_dir")
    return Path(configured) if configured else run / "artefacts"


def complete_computations(members: dict[str, bytes]) -> dict[str, dict[str, Any]]:
    """artefact -> the entry of an archived run that computed it with its whole cost recorded (or
    carried over from such a computation: merging the same runs again changes nothing)."""
    out: dict[str, dict[str, Any]] = {}
    for name, data in sorted(members.items()):
        if name.endswith("timings.json"):
            for e in json.loads(data).get("stages", []):
                if e.get("artefact") and not e.get("skipped") and cost_is_known(e):
                    out.setdefault(e["artefact"], e)
    return out


def costed_timings(run: Path, complete: dict[str, dict[str, Any]]) -> bytes:
    """A run's ``timings.json`` with the cost of every stage resumed without cost records accounted for.

    An entry without ``attempts`` (written before attempts were recorded) whose artefact's last
    computation took several attempts in the run's artefact store (its stage log) gets
    ``uncounted_attempts``: its cost is that of the last attempt only, a lower bound. Where
    ``complete`` holds an uninterrupted computation of the same artefact (same key, so the same
    work), its cost replaces the partial one (``cost_from``), which is kept under ``resumed``.
    """
    t = json.loads((run / "timings.json").read_text())
    root = artefact_root(run)
    for e in t.get("stages", []):
        if not e.get("artefact") or "attempts" in e:
            continue
        n = attempts_of_last_computation(root, e["artefact"])
        if n is None or n <= 1:
            continue
        prev = complete.get(e["artefact"])
        if prev is None:
            e["uncounted_attempts"] = n - 1
        else:
            e["resumed"] = {k: e[k] for k in COST_FIELDS if k in e} | {"attempts": n}
            e.update({k: prev[k] for k in COST_FIELDS if k in prev})
            e["cost_from"] = "an archived uninterrupted computation of the same artefact"
    return json.dumps(t, indent=2, sort_keys=True).encode()


def _episodes(rows: list[dict]) -> list[tuple]:
    return sorted((r["perturbation"], r["value"], r["episode"], r["return"]) for r in rows)


def _unseen(got: list[dict], seen: dict, run: Path) -> list[dict]:
    """The rows of ``got`` whose (method, seed, protocol) no earlier run of this merge brought.

    Runs that share a seed also share its reference rows (zero-action): they are taken once. The
    copies must agree episode by episode; a disagreement stops the merge.
    """
    by_key: dict[tuple[str, str, str], list[dict]] = {}
    for r in got:
        by_key.setdefault(row_key(r), []).append(r)
    keep = []
    for key, group in by_key.items():
        if key in seen:
            if _episodes(group) != _episodes(seen[key][1]):
                raise SystemExit(f"{run} and {seen[key][0]} both hold {key[0]!r} for seed {key[1]} with different "
                                 "episodes; merge them separately")
            continue
        seen[key] = (run, group)
        keep += group
    return keep


def _kept_copies(rows: list[dict], new: list[dict], tag: str) -> list[dict]:
    """Copies, labelled ``<method> [tag]``, of the old rows of each (method, seed, protocol) the new rows change.

    Only untagged methods whose episodes differ are copied, and only where no ``[tag]`` copy of
    that (method, seed) exists yet (the first merge keeps the originals).
    """
    def group(rs: list[dict]) -> dict[tuple[str, str, str], list[dict]]:
        out: dict[tuple[str, str, str], list[dict]] = {}
        for r in rs:
            out.setdefault(row_key(r), []).append(r)
        return out

    old, fresh = group(rows), group(new)
    copies = []
    for (method, seed, protocol), got in fresh.items():  # per evaluation protocol: each is replaced on its own
        if " [" in method or (method, seed, protocol) not in old or (f"{method} [{tag}]", seed, protocol) in old:
            continue
        if _episodes(old[(method, seed, protocol)]) != _episodes(got):
            copies += [{**r, "method": f"{method} [{tag}]"} for r in old[(method, seed, protocol)]]
    return copies


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) < 2:
        raise SystemExit(__doc__)
    only: set[str] | None = None
    if "--seeds" in argv:  # merge only these seeds (e.g. the ones the env's table holds)
        at = argv.index("--seeds")
        only = set(argv[at + 1:])
        argv = argv[:at]
        if not only or not all(x.isdigit() for x in only):
            raise SystemExit(f"--seeds needs seed numbers, got {sorted(only)}")
    keep_tag: str | None = None
    if "--keep-old-as" in argv:
        at = argv.index("--keep-old-as")
        if at + 1 >= len(argv) or argv[at + 1].startswith("-") or not argv[at + 1].strip() or "[" in argv[at + 1]:
            raise SystemExit("--keep-old-as needs a tag (a word without brackets), e.g. --keep-old-as appendix")
        keep_tag = argv[at + 1]
        argv = argv[:at] + argv[at + 2:]
    env, names = argv[0], argv[1:]
    dst = Path("results") / env
    for f in ("results.csv", "timings.csv"):
        if not (dst / f).exists():
            raise SystemExit(f"{dst / f} does not exist: collect the paper-settings runs first "
                             f"(python experiments/collect.py <run name> {env})")
    rows, timing = read_csv(dst / "results.csv"), read_csv(dst / "timings.csv")
    complete = complete_computations(archive.read(archive.archive_path(env)))
    new, new_timing, files = [], [], {}
    seen: dict[tuple[str, str], tuple[Path, list]] = {}
    for name in names:
        runs = [r for r in finished_runs(name) if only is None or r.name[len("seed_"):] in only]
        if not runs:
            raise SystemExit(f"no finished run under outputs/{name}")
        for run in runs:
            # rows of the former default planner routes carry today's tagged labels (labels.py)
            got = relabel(read_csv(run / "results.csv"), run_config(run))
            # results/pendulum_action holds env "pendulum" rows (the system; the directory names the protocol)
            expected = {r["env"] for r in rows} or {env}
            if not {r["env"] for r in got} <= expected:
                raise SystemExit(f"{run}: rows of env {sorted({r['env'] for r in got})}, expected "
                                 + " or ".join(repr(e) for e in sorted(expected)))
            new += _unseen(got, seen, run)
            new_timing += timing_rows(run, name, run.name[len("seed_"):])
            own = run_files(run)
            if "timings.json" in own:
                own["timings.json"] = costed_timings(run, complete)
            files.update({f"{env}/{run.name}/{name}/{f}": data for f, data in own.items()})
    if keep_tag is not None:
        rows = rows + _kept_copies(rows, new, keep_tag)
    merged = replace_rows(rows, new, key=row_key)
    # timings of a rerun replace the old ones in place (the summary's stage order stays)
    fresh = {(t["run"], t["seed"]) for t in new_timing}
    kept = [t for t in timing if (t["run"], t["seed"]) not in fresh]
    first = next((i for i, t in enumerate(timing) if (t["run"], t["seed"]) in fresh), len(kept))
    at = sum(1 for t in timing[:first] if (t["run"], t["seed"]) not in fresh)
    merged_timing = kept[:at] + new_timing + kept[at:]
    summarise(env, dst, merged, merged_timing)
    archive.add(env, files)
    methods = sorted({r["method"] for r in new})
    print(f"merged {len(new)} rows ({methods}) of {len({r['seed'] for r in new})} seed(s) into {dst / 'results.csv'}")


if __name__ == "__main__":
    main()
