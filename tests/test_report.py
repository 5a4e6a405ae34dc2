"""results/REPORT.md: every generated table equals its regeneration from the committed CSVs."""

from __future__ import annotations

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
