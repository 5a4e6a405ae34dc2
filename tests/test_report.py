"""results/REPORT.md: every generated table equals its regeneration from the committed CSVs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "experiments"))
import report  # noqa: E402


def test_report_tables_are_current():
    text = report.REPORT.read_text()
    tables = report.blocks()
    names = [m.group(2) for m in report.BLOCK.finditer(text)]
    assert set(names) == set(tables), "every table has one block and every block a table"
    assert report.render(text, tables) == text, "run: python experiments/report.py"


def test_report_is_a_document_not_a_log():
    text = report.REPORT.read_text()
    assert len(text.splitlines()) <= 400
    assert text.splitlines()[0].startswith("# ") and text.split("\n## ")[1].startswith("Which method to use")
    lowered = text.lower()
    assert "session " not in lowered and "issue " not in lowered


def test_a_stale_table_is_detected(tmp_path):
    text = report.REPORT.read_text()
    stale = tmp_path / "REPORT.md"
    stale.write_text(text.replace("| zero-action |", "| zero-action (edited) |", 1))
    assert report.main(["--check", "--report", str(stale)]) == 1
    assert report.main(["--check"]) == 0


def test_recommendation_rule_and_scores_on_a_small_table():
    rows = []
    for seed in ("0", "1", "2"):
        for method, nominal, large, q in (("MVR+A", -10.0, -30.0, 60), ("MVR+B", -10.5, -20.0, 60),
                                          ("MVR+C", -20.0, -5.0, 60), ("SAC", -9.0, -25.0, 10000)):
            for value, ret in ((0.0, nominal), (0.5, (nominal + large) / 2), (0.8, large)):
                rows.append({"method": method, "perturbation": "length", "value": value, "seed": seed,
                             "return": ret, "queries": q, "queries_per_step": 0.0, "protocol": "paper_text"})
    sc = report.Scores(rows)
    # C has the best large score but its nominal is more than 10 % below the best: B is chosen
    assert report.recommended(sc) == "MVR+B"
    assert report.best_model_free(sc) == "SAC"
    assert sc.score("paper_text", "MVR+B", "nominal")[:1] == (-10.5,)
    assert sc.score("paper_text", "MVR+B", "worst")[0] == -20.0
    d = sc.paired("paper_text", "MVR+B", "MVR+A")
    assert d[0] == 10.0 and d[2:] == (3, 3)


def _table(spec):
    rows = []
    for seed in ("0", "1", "2"):
        for method, nominal, large in spec:
            for value, ret in ((0.0, nominal), (0.8, large)):
                rows.append({"method": method, "perturbation": "length", "value": value, "seed": seed,
                             "return": ret, "queries": 60, "queries_per_step": 0.0, "protocol": "paper_text"})
    return report.Scores(rows)


def test_goal_check_picks_the_robust_row_by_the_rule_and_compares_every_non_robust_row():
    # the robust row with the best large score is too costly at nominal: the rule takes the other
    sc = _table([("MVR+RFVI", -10.0, -30.0), ("MVR+RFVI [set]", -20.0, -5.0), ("MVR+FVI", -10.0, -32.0),
                 ("MVR+FQI", -12.0, -31.0)])
    g = report.goal(sc, "paper_text")
    assert g["robust"] == "MVR+RFVI" and g["rival"] == "MVR+FQI" and g["beats"] and g["cheap"]
    # a non-robust variant above it on large: not met; and a nominal cost above 10 %
    sc = _table([("MVR+RFVI", -11.5, -30.0), ("MVR+FVI", -10.0, -32.0), ("MVR+FVI [x]", -20.0, -29.0)])
    g = report.goal(sc, "paper_text")
    assert g["rival"] == "MVR+FVI [x]" and not g["beats"] and not g["cheap"] and abs(g["cost"] - 0.15) < 1e-9
    assert report.goal(_table([("MVR+FVI", -1.0, -2.0)]), "paper_text") is None


def _timings(*entries):
    return json.dumps({"stages": [dict(zip(("stage", "artefact", "wall_s", "cpu_s", "peak_rss_mb", "skipped"), e))
                                  for e in entries]}).encode()


def _csv(*methods):
    return ("method,queries\n" + "".join(f"{m},{q}\n" for m, q in methods)).encode()


def test_cost_table_counts_each_stage_where_it_was_computed_and_each_computation_once(tmp_path):
    path = tmp_path / "toy.tar.xz"
    files = {
        # seed 0 computes everything; its released-protocol rerun skips all and must not count again
        "toy/seed_0/timings.json": _timings(("mvr", "mvr-a", 2.0, 1.0, 100.0, False),
                                            ("planner_mvr_fvi", "planner_mvr_fvi-a", 20.0, 10.0, 300.0, False),
                                            ("baseline_true", "baseline_true-a", 50.0, 40.0, 200.0, False)),
        "toy/seed_0/results.csv": _csv(("MVR+FVI", 60), ("SAC", 1000), ("zero-action", 0)),
        "toy/seed_0/toy_released/timings.json": _timings(("mvr", "mvr-a", 0.1, 0.1, 50.0, True),
                                                         ("planner_mvr_fvi", "planner_mvr_fvi-a", 0.1, 0.1, 50.0, True)),
        "toy/seed_0/toy_released/results.csv": _csv(("MVR+FVI", 60)),
        # seed 1: another computation of the same methods
        "toy/seed_1/timings.json": _timings(("mvr", "mvr-b", 4.0, 3.0, 120.0, False),
                                            ("planner_mvr_fvi", "planner_mvr_fvi-b", 40.0, 30.0, 500.0, False)),
        "toy/seed_1/results.csv": _csv(("MVR+FVI", 60)),
    }
    report.archive.write(path, files)
    t = report.method_cost_table("toy", path)
    fvi = t["MVR+FVI"]
    assert fvi["computations"] == 2 and fvi["true_queries"] == 60 and not fvi["lower_bound"]
    assert fvi["cpu_s"] == (1.0 + 10.0 + 3.0 + 30.0) / 2 and fvi["wall_s"] == (22.0 + 44.0) / 2
    assert fvi["peak_rss_mb"] == 500.0
    assert list(fvi["stages"]) == ["mvr", "planner_mvr_fvi"]
    assert fvi["stages"]["planner_mvr_fvi"] == {"wall_s": 30.0, "cpu_s": 20.0, "peak_rss_mb": 500.0}
    assert t["SAC"]["cpu_s"] == 40.0 and t["SAC"]["computations"] == 1
    assert "zero-action" not in t  # no stage: nothing to cost


def test_cost_benchmark_from_the_archive_prints_one_json_object_with_every_costed_main_row():
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_pipeline.py"), "--from-archive", "reacher"],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout)  # exactly one JSON object
    sc = report.load("reacher")
    main_rows = set(report.main_methods(sc, "paper_text")) - {"zero-action"}
    assert main_rows <= set(out["methods"])
    for m in main_rows:
        c = out["methods"][m]
        assert c["cpu_s"] > 0 and c["true_queries"] == sc.queries[m][0]
        assert abs(sum(s["cpu_s"] for s in c["stages"].values()) - c["cpu_s"]) < 0.1 * len(c["stages"])
