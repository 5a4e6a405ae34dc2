"""results/ layout: the aggregated tables rebuild the committed summaries, and experiments/merge.py
puts new runs beside them (tested on a copy)."""

from __future__ import annotations

import csv
import io
import json
import shutil
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "results"
sys.path.insert(0, str(ROOT / "experiments"))
import aggregate  # noqa: E402
import archive  # noqa: E402
import collect_offline_study  # noqa: E402
import merge  # noqa: E402

ENVS = ("pendulum", "pendulum_action", "cartpole", "reacher")
KEPT = {"results.csv", "timings.csv", "summary.md", "report.md"}
# the offline-chain study's tables, and the held-out seeds 3-9 of the delta set (length) and of the gain
# set (random action) beside MVR+FVI
EXTRA = {"pendulum": {"ablations.csv", collect_offline_study.SUMMARY, "heldout.csv"}, "pendulum_action": {"heldout.csv"}}


def test_results_holds_only_report_tables_plots_and_archives():
    tracked = subprocess.run(["git", "ls-files", "results"], cwd=ROOT, capture_output=True, text=True,
                             check=True).stdout.split()
    if not tracked:
        pytest.skip("not a git checkout")
    for path in tracked:
        parts = Path(path).parts[1:]
        if parts == ("REPORT.md",):
            continue
        if parts[0] == "archive":
            assert len(parts) == 2 and parts[1] in {f"{e}.tar.xz" for e in ENVS}, path
            continue
        assert len(parts) == 2 and parts[0] in ENVS, f"{path}: no per-seed or side directories in results/"
        name = parts[1]
        assert name in KEPT or name.startswith("plot_") and name.endswith(".png") or (
            name in EXTRA.get(parts[0], set())), path


@pytest.mark.parametrize("env", ENVS)
def test_summary_rebuilds_from_the_aggregated_tables(env):
    rows = aggregate.read_csv(RESULTS / env / "results.csv")
    timing = aggregate.read_csv(RESULTS / env / "timings.csv")
    assert {r["run"] for r in timing} and {r["seed"] for r in timing} >= {r["seed"] for r in rows}
    assert aggregate.summary_text(env, rows, timing) == (RESULTS / env / "summary.md").read_text()


@pytest.mark.parametrize("env", ENVS)
def test_archive_is_deterministic_and_holds_the_seed_runs(env, tmp_path):
    path = RESULTS / "archive" / f"{env}.tar.xz"
    members = archive.read(path)
    seeds = {r["seed"] for r in aggregate.read_csv(RESULTS / env / "results.csv")}
    for s in seeds:
        assert f"{env}/seed_{s}/config.yaml" in members or any(
            m.startswith(f"{env}/seed_{s}/") and m.endswith("/config.yaml") for m in members)
    assert not any(m.endswith(".png") for m in members)
    archive.write(tmp_path / "again.tar.xz", members)
    assert (tmp_path / "again.tar.xz").read_bytes() == path.read_bytes()
    with tarfile.open(path, "r:xz") as tar:
        names = tar.getnames()
        assert names == sorted(names)
        assert all(m.mtime == 0 and m.uid == 0 and m.uname == "" for m in tar.getmembers())


def _fake_run(dst: Path, src_members: dict, prefix: str, seed: str) -> None:
    """A finished outputs/<run>/seed_<seed>/ made from archived files of another seed."""
    dst.mkdir(parents=True)
    for f in ("report.md", "config.yaml", "timings.json"):
        (dst / f).write_bytes(src_members[prefix + f])
    text = src_members[prefix + "results.csv"].decode()
    rows = list(csv.DictReader(io.StringIO(text)))
    for r in rows:
        r["seed"] = seed
    aggregate.write_csv(dst / "results.csv", rows)


def _results_copy(tmp_path: Path, monkeypatch, env: str) -> dict:
    """A copy of results/<env>/ and its archive under tmp_path (the cwd from then on); the archive's members."""
    (tmp_path / "results" / "archive").mkdir(parents=True)
    shutil.copytree(RESULTS / env, tmp_path / "results" / env)
    shutil.copyfile(RESULTS / "archive" / f"{env}.tar.xz", tmp_path / "results" / "archive" / f"{env}.tar.xz")
    monkeypatch.chdir(tmp_path)
    return archive.read(Path("results/archive") / f"{env}.tar.xz")


def test_merge_adds_a_new_seed_of_a_run_on_a_copy(tmp_path, monkeypatch):
    env, run = "reacher", "planners_reacher"
    members = _results_copy(tmp_path, monkeypatch, env)
    before = aggregate.read_csv(Path("results") / env / "results.csv")
    timing_before = aggregate.read_csv(Path("results") / env / "timings.csv")
    src = f"{env}/seed_1/{run}/"
    assert src + "results.csv" in members
    have = {r["seed"] for r in before if r["method"] == "MVR+RFVI"}
    new_seed = str(max(int(s) for s in {r["seed"] for r in before}) + 1)
    assert new_seed not in have
    _fake_run(Path("outputs") / run / f"seed_{new_seed}", members, src, new_seed)
    (Path("outputs") / run / "seed_9").mkdir()  # unfinished: no results.csv, so not merged
    (Path("outputs") / run / "seed_9" / "timings.json").write_text("{}")

    merge.main([env, run])

    after = aggregate.read_csv(Path("results") / env / "results.csv")
    added = [r for r in after if r["seed"] == new_seed]
    n_new = sum(1 for r in members[src + "results.csv"].decode().splitlines()[1:] if r)
    assert len(added) == n_new and len(after) == len(before) + n_new
    # a run of the former default route: its plain planner rows carry the route's tag (experiments/labels.py)
    assert {r["method"] for r in added} == {"MVR+RFVI [greedy]", "MVR+FVI [greedy]", "zero-action"}
    timing = aggregate.read_csv(Path("results") / env / "timings.csv")
    stages = json.loads(members[src + "timings.json"])["stages"]
    assert len(timing) == len(timing_before) + len(stages) + 1
    assert [t for t in timing if (t["run"], t["seed"]) == (run, new_seed)][-1]["stage"] == aggregate.TOTAL
    summary = (Path("results") / env / "summary.md").read_text()
    assert f"seed_{new_seed}" in summary.splitlines()[0]
    assert summary == aggregate.summary_text(env, after, timing)
    assert "MVR+RFVI" in (Path("results") / env / "report.md").read_text()
    got = archive.read(Path("results/archive") / f"{env}.tar.xz")
    assert got[f"{env}/seed_{new_seed}/{run}/results.csv"] == (Path("outputs") / run / f"seed_{new_seed}" / "results.csv").read_bytes()
    assert not any("seed_9" in m for m in got)
    assert set(members) < set(got)

    # merging the same runs again changes nothing
    snapshot = {p: p.read_bytes() for p in Path("results").rglob("*") if p.is_file() and p.suffix != ".png"}
    merge.main([env, run])
    assert snapshot == {p: p.read_bytes() for p in Path("results").rglob("*") if p.is_file() and p.suffix != ".png"}


def test_merge_refuses_missing_tables_missing_runs_and_other_envs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "results" / "reacher").mkdir(parents=True)
    with pytest.raises(SystemExit, match="collect the paper-settings runs first"):
        merge.main(["reacher", "planners_reacher"])
    shutil.copyfile(RESULTS / "reacher" / "results.csv", tmp_path / "results" / "reacher" / "results.csv")
    shutil.copyfile(RESULTS / "reacher" / "timings.csv", tmp_path / "results" / "reacher" / "timings.csv")
    with pytest.raises(SystemExit, match="no finished run under outputs/nothing_here"):
        merge.main(["reacher", "nothing_here"])
    members = archive.read(RESULTS / "archive" / "pendulum.tar.xz")
    _fake_run(tmp_path / "outputs" / "planners_pendulum" / "seed_0", members, "pendulum/seed_0/planners_pendulum/", "0")
    with pytest.raises(SystemExit, match="expected 'reacher'"):
        merge.main(["reacher", "planners_pendulum"])


def test_collect_builds_a_fresh_env_from_finished_runs(tmp_path, monkeypatch):
    import collect

    monkeypatch.chdir(tmp_path)
    members = archive.read(RESULTS / "archive" / "pendulum_action.tar.xz")
    for seed in ("0", "2"):
        run = Path("outputs") / "act" / f"seed_{seed}"
        _fake_run(run, members, f"pendulum_action/seed_{seed}/", seed)
        (run / ".hydra").mkdir()
        (run / ".hydra" / "overrides.yaml").write_bytes(members[f"pendulum_action/seed_{seed}/hydra_overrides.yaml"])
    collect.main(["act", "pendulum_action"])
    dst = Path("results") / "pendulum_action"
    rows = aggregate.read_csv(dst / "results.csv")
    assert {r["seed"] for r in rows} == {"0", "2"}
    timing = aggregate.read_csv(dst / "timings.csv")
    assert {(t["run"], t["seed"]) for t in timing} == {("act", "0"), ("act", "2")}
    assert (dst / "summary.md").read_text() == aggregate.summary_text("pendulum_action", rows, timing)
    assert (dst / "summary.md").read_text().startswith("# pendulum_action: 2 seed(s) (seed_0, seed_2)")
    assert list(dst.glob("plot_*.png")) and (dst / "report.md").exists()
    got = archive.read(Path("results/archive/pendulum_action.tar.xz"))
    assert set(got) == {f"pendulum_action/seed_{s}/{f}" for s in ("0", "2")
                        for f in ("results.csv", "report.md", "config.yaml", "timings.json", "hydra_overrides.yaml")}
    with pytest.raises(SystemExit, match="no finished run under outputs/none"):
        collect.main(["none", "pendulum_action"])


def test_merge_takes_a_reference_method_shared_by_several_runs_once(tmp_path, monkeypatch):
    """Two runs on one seed both evaluate zero-action: merged once; copies that disagree stop the merge."""
    env, run = "reacher", "planners_reacher"
    members = _results_copy(tmp_path, monkeypatch, env)
    src = f"{env}/seed_1/{run}/"
    for name in ("run_a", "run_b"):
        _fake_run(Path("outputs") / name / "seed_7", members, src, "7")
    merge.main([env, "run_a", "run_b"])
    after = aggregate.read_csv(Path("results") / env / "results.csv")
    one = [r for r in aggregate.read_csv(Path("outputs") / "run_a" / "seed_7" / "results.csv") if r["method"] == "zero-action"]
    assert len([r for r in after if r["seed"] == "7" and r["method"] == "zero-action"]) == len(one) > 0

    rows = aggregate.read_csv(Path("outputs") / "run_b" / "seed_7" / "results.csv")
    for r in rows:
        if r["method"] == "zero-action":
            r["return"] = str(float(r["return"]) - 1.0)
            break
    aggregate.write_csv(Path("outputs") / "run_b" / "seed_7" / "results.csv", rows)
    with pytest.raises(SystemExit, match="both hold 'zero-action' for seed 7 with different episodes"):
        merge.main([env, "run_a", "run_b"])


def test_merge_seeds_option_keeps_the_other_seeds_out(tmp_path, monkeypatch):
    env, run = "reacher", "planners_reacher"
    members = _results_copy(tmp_path, monkeypatch, env)
    for seed in ("7", "8"):
        _fake_run(Path("outputs") / "run_s" / f"seed_{seed}", members, f"{env}/seed_1/{run}/", seed)
    merge.main([env, "run_s", "--seeds", "8"])
    seeds = {r["seed"] for r in aggregate.read_csv(Path("results") / env / "results.csv")}
    assert "8" in seeds and "7" not in seeds
    with pytest.raises(SystemExit, match="no finished run under outputs/run_s"):
        merge.main([env, "run_s", "--seeds", "5"])
    with pytest.raises(SystemExit, match="--seeds needs seed numbers"):
        merge.main([env, "run_s", "--seeds", "x"])


def test_merge_keep_old_as_keeps_the_replaced_rows_labelled_once(tmp_path, monkeypatch):
    """Rows a rerun changes are kept as '<method> [tag]'; unchanged methods are not copied; idempotent."""
    # the run of today's default MVR+FVI, evaluated under its former tag (merge relabels it plain)
    env, run = "reacher", "history_reacher_ac40k"
    members = _results_copy(tmp_path, monkeypatch, env)
    before = aggregate.read_csv(Path("results") / env / "results.csv")
    _fake_run(Path("outputs") / "rerun" / "seed_1", members, f"{env}/seed_1/{run}/", "1")
    rows = aggregate.read_csv(Path("outputs") / "rerun" / "seed_1" / "results.csv")
    assert {r["method"] for r in rows} == {"MVR+FVI [actor-critic-40k-history]", "zero-action"}
    for r in rows:
        if r["method"] == "MVR+FVI [actor-critic-40k-history]":
            r["return"] = str(float(r["return"]) + 1.0)
    aggregate.write_csv(Path("outputs") / "rerun" / "seed_1" / "results.csv", rows)
    merge.main([env, "rerun", "--keep-old-as", "old"])
    after = aggregate.read_csv(Path("results") / env / "results.csv")
    protocol = {r["protocol"] for r in rows}
    assert protocol == {"paper_text"}  # the archived run's own rows; the released ones stay as they are

    def returns(table, method):
        return sorted(float(r["return"]) for r in table
                      if (r["method"], r["seed"], r["protocol"]) == (method, "1", "paper_text"))

    old_fvi, kept, new_fvi = returns(before, "MVR+FVI"), returns(after, "MVR+FVI [old]"), returns(after, "MVR+FVI")
    assert kept == old_fvi and len(kept) > 0 and new_fvi == [x + 1.0 for x in old_fvi]
    released = [(r["method"], r["value"], r["episode"], r["return"]) for r in before
                if (r["seed"], r["protocol"]) == ("1", "released_code")]
    assert released and released == [(r["method"], r["value"], r["episode"], r["return"]) for r in after
                        if (r["seed"], r["protocol"]) == ("1", "released_code")]
    assert not any(r["method"] in ("MVR+RFVI [old]", "zero-action [old]") for r in after)  # unchanged: not copied
    snapshot = {p: p.read_bytes() for p in Path("results").rglob("*") if p.is_file() and p.suffix != ".png"}
    merge.main([env, "rerun", "--keep-old-as", "old"])
    assert snapshot == {p: p.read_bytes() for p in Path("results").rglob("*") if p.is_file() and p.suffix != ".png"}
    with pytest.raises(SystemExit, match="--keep-old-as needs a tag"):
        merge.main([env, "rerun", "--keep-old-as"])


def test_keep_old_as_copies_per_evaluation_protocol():
    """A rerun under one protocol keeps copies of that protocol's old rows only."""
    def rows(method, protocol, ret):
        return [{"method": method, "seed": "1", "protocol": protocol, "perturbation": "p", "value": "0",
                 "episode": str(i), "return": str(ret + i)} for i in range(3)]
    old = rows("MVR+FVI", "paper_text", 0.0) + rows("MVR+FVI", "released_code", 5.0) + rows("zero-action", "paper_text", 1.0) \
        + rows("zero-action", "released_code", 9.0)
    new = rows("MVR+FVI", "paper_text", 1.0) + rows("zero-action", "paper_text", 1.0)
    kept = merge._kept_copies(old, new, "old")
    assert {(r["method"], r["protocol"]) for r in kept} == {("MVR+FVI [old]", "paper_text")}
    assert [r["return"] for r in kept] == [r["return"] for r in old[:3]]
