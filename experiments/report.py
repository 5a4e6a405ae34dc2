"""The tables of ``results/REPORT.md``, generated from the committed CSVs and archives alone.

Usage:
    python experiments/report.py            # rewrite every generated block of results/REPORT.md
    python experiments/report.py --check    # exit 1 (naming the block) if a block is not current

REPORT.md's prose is written by hand; every table sits between ``<!-- BEGIN GENERATED: name -->``
and ``<!-- END GENERATED: name -->`` and is rebuilt here from ``results/<env>/results.csv`` (every
evaluation episode, with its ``protocol``) and ``results/archive/<env>.tar.xz`` (each run's
``results.csv`` and ``timings.json``, for the CPU cost). No number in a table is typed by hand.

Definitions (one home; the report quotes them):

* A method's score on a set of perturbation values, per seed: the mean over the values of the
  seed's mean episode return there; over seeds: mean ± s.e. (:func:`torchrl_dr.eval.stats.mean_se`).
* nominal: the value 0 of every sweep (p = 0, or stiffness 0); a system with several sweeps
  averages them.
* large, under ``paper_text``: the values fixed before any run (:data:`LARGE_PAPER_TEXT`); under
  ``released_code``: the third of each released grid farthest from nominal (the released grids
  reach p = 3.9; this rule is mechanical, not chosen on results).
* average / worst: the mean / the minimum over every value of the system's sweeps (the convention
  of the robust-RL benchmarks RRLS and Robust-Gymnasium).
* the recommended method at MVR's budget: among the rows that spent exactly MVR's true queries, on
  3 seeds or more, whose nominal is within 10 % of the best such nominal, the best large score
  under ``paper_text``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import sys
from collections import defaultdict
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import archive  # noqa: E402
from aggregate import read_csv  # noqa: E402
from labels import relabel  # noqa: E402

from torchrl_dr.eval.stats import mean_se, method_sort_key  # noqa: E402
from torchrl_dr.pipeline.costs import cost_is_known, method_costs, method_stages  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
REPORT = ROOT / "results" / "REPORT.md"
SYSTEMS = ("pendulum", "cartpole", "reacher")
PROTOCOLS = ("paper_text", "released_code")
#: the large perturbation values of the paper-text grids, fixed before any run.
LARGE_PAPER_TEXT: dict[str, tuple[float, ...]] = {
    "length": (0.6, 0.7, 0.8, 0.9, 1.0), "force_mag": (2.0, 2.5, 3.0), "gravity": (-1.0, 0.75, 1.0),
    "random_action": (0.6, 0.7, 0.8, 0.9, 1.0),
    "stiffness_springref50": (80.0, 90.0, 100.0), "stiffness_springref100": (80.0, 90.0, 100.0)}
#: the paper's methods and the model-free ones (trained on the true simulator P^o).
PAPER_METHODS = ("MVR+RFQI", "MVR+FQI", "RFQI", "FQI", "SAC", "MPC")
MODEL_FREE = ("SAC", "MPC", "RFQI", "FQI")
SUPERSEDED = ("[unrepaired]", "[earlier-build]")
#: the true-query ratio RFQI / MVR of the paper's Table 2 (10^6 transitions against 60 / 150 / 2000)
PAPER_RATIO = {"pendulum": 1e6 / 60, "cartpole": 1e6 / 150, "reacher": 1e6 / 2000}


# ------------------------------------------------------------------ scores
class Scores:
    """Per-seed scores of every (protocol, method) of one system."""

    def __init__(self, rows: list[dict]) -> None:
        per = defaultdict(list)
        self.queries: dict[str, tuple[int, float]] = {}
        for r in rows:
            key = (r.get("protocol") or "paper_text", r["method"], r["perturbation"], r["seed"], float(r["value"]))
            per[key].append(float(r["return"]))
            self.queries[r["method"]] = (int(r["queries"]), float(r.get("queries_per_step") or 0.0))
        self.point = {k: math.fsum(v) / len(v) for k, v in per.items()}
        self.sweeps: dict[str, list[str]] = defaultdict(list)
        self.values: dict[tuple[str, str], list[float]] = defaultdict(list)
        for (proto, _, pert, _, value) in self.point:
            if pert not in self.sweeps[proto]:
                self.sweeps[proto].append(pert)
            if value not in self.values[(proto, pert)]:
                self.values[(proto, pert)].append(value)
        for k in self.sweeps:
            self.sweeps[k].sort()
        for k in self.values:
            self.values[k].sort()

    def methods(self, proto: str) -> list[str]:
        return sorted({m for p, m, *_ in self.point if p == proto}, key=method_sort_key)

    def seeds(self, proto: str, method: str) -> list[str]:
        return sorted({s for p, m, _, s, _ in self.point if (p, m) == (proto, method)}, key=int)

    def large(self, proto: str, pert: str) -> list[float]:
        values = self.values[(proto, pert)]
        if proto == "paper_text":
            return [v for v in values if v in LARGE_PAPER_TEXT.get(pert, ())]
        far = sorted(values, key=lambda v: (abs(v), v))
        return sorted(far[len(far) - max(1, len(far) // 3):])

    def pick(self, proto: str, pert: str, which: str) -> list[float]:
        values = self.values[(proto, pert)]
        return {"nominal": [v for v in values if v == 0.0], "large": self.large(proto, pert), "average": values}[which]

    def per_seed(self, proto: str, method: str, which: str) -> dict[str, float]:
        """seed -> the score over the system's sweeps (the mean of the sweeps' means), where every point exists."""
        out = {}
        for s in self.seeds(proto, method):
            sweeps = []
            for pert in self.sweeps[proto]:
                pts = [self.point.get((proto, method, pert, s, v)) for v in self.pick(proto, pert, which)]
                if not pts or any(p is None for p in pts):
                    break
                sweeps.append(math.fsum(pts) / len(pts))
            else:
                out[s] = math.fsum(sweeps) / len(sweeps)
        return out

    def score(self, proto: str, method: str, which: str) -> tuple[float, float, int] | None:
        """(mean, s.e., seeds) of ``which`` (nominal / large / average) or, for ``worst``, the
        minimum over the grid's points of the mean over seeds."""
        if which == "worst":
            worst = []
            for pert in self.sweeps[proto]:
                for v in self.values[(proto, pert)]:
                    xs = [self.point[k] for k in self.point if k[:3] == (proto, method, pert) and k[4] == v]
                    if xs:
                        worst.append(math.fsum(xs) / len(xs))
            return (min(worst), float("nan"), len(self.seeds(proto, method))) if worst else None
        xs = self.per_seed(proto, method, which)
        if not xs:
            return None
        mu, se = mean_se(list(xs.values()), single=float("nan"))
        return mu, se, len(xs)

    def paired(self, proto: str, a: str, b: str, which: str = "large") -> tuple[float, float, int, int] | None:
        """(mean, s.e., seeds where a > b, seeds) of a - b over the seeds both have."""
        xa, xb = self.per_seed(proto, a, which), self.per_seed(proto, b, which)
        common = sorted(set(xa) & set(xb), key=int)
        if not common:
            return None
        d = [xa[s] - xb[s] for s in common]
        mu, se = mean_se(d, single=float("nan"))
        return mu, se, sum(x > 0 for x in d), len(d)


def load(env: str) -> Scores:
    return Scores(read_csv(ROOT / "results" / env / "results.csv"))


# ------------------------------------------------------------------ costs (from the archived timings)
def method_cost_table(env: str, path: Path | None = None) -> dict[str, dict]:
    """Per method of ``env``: what one seed costs, from the archived runs (the published settings).

    Each stage is counted at the wall / CPU seconds and peak RSS of the run that computed it
    (:func:`torchrl_dr.pipeline.costs.method_costs`), summed over its attempts where it was resumed
    (a resumed stage without cost records of its earlier attempts takes an archived uninterrupted
    computation of the same artefact where one exists, ``merge.py``, and is a lower bound
    otherwise); a stacked group records its whole cost in its first run, so the mean over seeds
    splits it. Each computation (a method's set of stage
    artefacts) counts once, so evaluation-only reruns under another protocol change nothing.

    Args:
        env: the system.
        path: its archive (default ``results/archive/<env>.tar.xz``).

    Returns:
        ``label -> {"wall_s", "cpu_s", "peak_rss_mb", "true_queries", "lower_bound", "computations",
        "stages": {stage: {"wall_s", "cpu_s", "peak_rss_mb"}}}``: seconds are means over the
        method's computations, the peak RSS their maximum; ``lower_bound`` where an upstream
        stage's cost was not archived or is that of its last attempts only. Methods that depend on
        no stage (MPC, whose cost is its planning while acting, and zero-action) are left out.
    """
    members = archive.read(path or ROOT / "results" / "archive" / f"{env}.tar.xz")
    runs, computed = [], {}
    for name, data in sorted(members.items()):
        if name.endswith("timings.json"):
            stages = json.loads(data).get("stages", [])
            for e in stages:  # the last archived computation of an artefact, unless only it is a lower bound
                if not e.get("skipped") and e.get("artefact") and (
                        cost_is_known(e) or not cost_is_known(computed.get(e["artefact"], e))):
                    computed[e["artefact"]] = e
            results, config = (name[: -len("timings.json")] + f for f in ("results.csv", "config.yaml"))
            if results in members:
                rows = list(csv.DictReader(members[results].decode().splitlines()))
                runs.append((stages, relabel(rows, yaml.safe_load(members[config]) if config in members else {})))
    per: dict[str, dict[tuple[str, ...], dict]] = defaultdict(dict)
    for stages, rows in runs:
        for label, c in method_costs(stages, rows, computed).items():
            # one cost per computation: runs that reuse the same artefacts (an evaluation-only rerun
            # under another protocol, a study on a preset's store) count once
            used = [e for e in stages if e.get("stage") in method_stages(label) and e.get("artefact")]
            key = tuple(sorted(e["artefact"] for e in used))
            if c["stages"] and key not in per[label]:
                per[label][key] = c
    out = {}
    for m, comps in per.items():
        cs = list(comps.values())
        stage_names = [s for s in method_stages(m) if any(s in c["per_stage"] for c in cs)]
        out[m] = {
            "wall_s": round(math.fsum(c["wall_s"] for c in cs) / len(cs), 1),
            "cpu_s": round(math.fsum(c["cpu_s"] for c in cs) / len(cs), 1),
            "peak_rss_mb": round(max(c["peak_rss_mb"] for c in cs), 1),
            "true_queries": max(c["true_queries"] for c in cs),
            "lower_bound": any(c["lower_bound"] for c in cs),
            "computations": len(cs),
            # per stage: the mean over the computations (0 where one has no entry for it, so that the
            # stages sum to the method's cost)
            "stages": {s: {k: round(math.fsum(c["per_stage"].get(s, {}).get(k, 0.0) for c in cs) / len(cs), 1)
                           for k in ("wall_s", "cpu_s")}
                       | {"peak_rss_mb": round(max(c["per_stage"].get(s, {}).get("peak_rss_mb", 0.0) for c in cs), 1)}
                       for s in stage_names},
        }
    return out


# ------------------------------------------------------------------ formatting
def fmt(x: tuple | None, digits: int = 1) -> str:
    if x is None:
        return "–"
    mu, se = x[0], x[1]
    return f"{mu:.{digits}f}" + ("" if math.isnan(se) else f" ± {se:.{digits}f}")


def fmt_queries(q: tuple[int, float]) -> str:
    n, per_step = q
    text = f"{n:.2g}" if n >= 1e5 else f"{n:,}"
    return f"{per_step:g}/step" if per_step else text.replace("e+0", "·10^").replace("e+", "·10^")


def recommended(sc: Scores) -> str | None:
    """The recommended method at MVR's budget (the rule in the module docstring)."""
    budget = min((q for m, (q, s) in sc.queries.items() if m.startswith("MVR+") and not s), default=None)
    cands = [m for m in sc.methods("paper_text") if m.startswith("MVR+") and not any(t in m for t in SUPERSEDED)
             and sc.queries[m] == (budget, 0.0)]
    scored = {m: (sc.score("paper_text", m, "nominal"), sc.score("paper_text", m, "large")) for m in cands}
    scored = {m: (n, lg) for m, (n, lg) in scored.items() if n and lg and n[2] >= 3 and lg[2] >= 3}
    return pick_by_rule(scored)


def pick_by_rule(scored: dict[str, tuple[tuple, tuple]]) -> str | None:
    """Of ``{method: (nominal, large)}`` scores, those whose nominal is within 10 % of the best
    nominal, the one with the best large score (None if there is none)."""
    if not scored:
        return None
    best = max(n[0] for n, _ in scored.values())
    ok = {m: lg for m, (n, lg) in scored.items() if n[0] >= best - 0.1 * abs(best)}
    return max(ok, key=lambda m: ok[m][0])


def best_model_free(sc: Scores) -> str | None:
    cands = [m for m in MODEL_FREE if m in sc.methods("paper_text") and sc.score("paper_text", m, "large")]
    return max(cands, key=lambda m: sc.score("paper_text", m, "large")[0]) if cands else None


def table_which_method(scores: dict[str, Scores], costs: dict[str, dict[str, dict]]) -> str:
    """The "which method to use" table; ``costs``: each system's :func:`method_cost_table`."""
    head = ("| system | row | method | true queries | CPU s / seed | nominal (text) | large (text) "
            "| nominal (released) | large (released) |")
    lines = [head, "|---|---|---|---|---|---|---|---|---|"]
    for env in SYSTEMS:
        sc = scores[env]
        rows = [("recommended at MVR's budget", recommended(sc)), ("best model-free", best_model_free(sc)),
                ("reference", "zero-action")]
        for role, m in rows:
            if m is None:
                lines.append(f"| {env} | {role} | – | | | | | | |")
                continue
            cells = [fmt(sc.score(p, m, w)) for p in PROTOCOLS for w in ("nominal", "large")]
            lines.append(f"| {env} | {role} | {m} | {fmt_queries(sc.queries[m])} | {fmt_cost(costs[env].get(m))[0]} | "
                         + " | ".join(cells) + " |")
    return "\n".join(lines)


def main_methods(sc: Scores, proto: str) -> list[str]:
    """The rows of a system's main table: the paper's methods, the plain planners, the recommended
    row and zero-action (superseded and other tagged rows are in the studies' tables)."""
    rec = recommended(sc)
    return [m for m in sc.methods(proto) if not any(t in m for t in SUPERSEDED)
            and (m.split(" [")[0] in PAPER_METHODS and " [" not in m or m in ("zero-action",)
                 or m == rec or m.split(" [")[0] in ("MVR+RFVI", "MVR+FVI") and " [" not in m)]


def fmt_cost(c: dict | None) -> tuple[str, str]:
    """(CPU s, peak RSS MB) cells of one :func:`method_cost_table` entry (``≥``: a lower bound)."""
    if c is None:
        return "–", "–"
    return f"{'≥ ' if c['lower_bound'] else ''}{c['cpu_s']:,.0f}", f"{c['peak_rss_mb']:,.0f}"


def table_main(sc: Scores, env: str, proto: str, costs: dict[str, dict] | None = None) -> str:
    """A system's main table under one protocol; with ``costs`` (:func:`method_cost_table`) also each
    row's CPU seconds and peak RSS per seed."""
    methods = main_methods(sc, proto)
    if not methods:
        return f"No {env} rows under `{proto}` yet."
    head = "| method | true queries | seeds | nominal | large | average | worst |"
    if costs is not None:
        head += " CPU s / seed | peak RSS MB |"
    lines = [head, "|---" * head.count(" | ") + "|---|"]
    for m in methods:
        cells = [fmt(sc.score(proto, m, w)) for w in ("nominal", "large", "average", "worst")]
        if costs is not None:
            cells += fmt_cost(costs.get(m))
        lines.append(f"| {m} | {fmt_queries(sc.queries[m])} | {len(sc.seeds(proto, m))} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table_studies(sc: Scores) -> str:
    """Every tagged model-based row, under each protocol it was evaluated in."""
    lines = ["| method | protocol | seeds | nominal | large | average | worst |", "|---|---|---|---|---|---|---|"]
    for proto in PROTOCOLS:
        for m in sc.methods(proto):
            if m.split(" [")[0] in ("MVR+RFVI", "MVR+FVI", "MVR+RFQI", "MVR+FQI") and " [" in m \
                    and not any(t in m for t in SUPERSEDED):
                cells = [fmt(sc.score(proto, m, w)) for w in ("nominal", "large", "average", "worst")]
                lines.append(f"| {m} | {proto} | {len(sc.seeds(proto, m))} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _verdict(d: tuple | None, comparable_to: tuple | None = None) -> str:
    if d is None:
        return "–"
    mu, se, agree, n = d
    text = f"{mu:+.1f}" + ("" if math.isnan(se) else f" ± {se:.1f}") + f" ({agree}/{n})"
    if comparable_to is not None:
        ok = mu >= -0.1 * abs(comparable_to[0])
    else:
        ok = mu > 0 and agree == n
    word = "holds" if ok else ("mixed" if mu > 0 else "does not hold")
    return f"{text}: {word}"


MODEL_BASED = ("MVR+RFVI", "MVR+FVI", "MVR+RFQI", "MVR+FQI")
ROBUST = ("MVR+RFVI", "MVR+RFQI")


def _at_budget(sc: Scores, proto: str) -> dict[str, tuple[tuple, tuple]]:
    """method -> (nominal, large) scores of the model-based rows at MVR's budget with >= 3 seeds."""
    out = {}
    for m in sc.methods(proto):
        if m.split(" [")[0] in MODEL_BASED and not any(t in m for t in SUPERSEDED):
            n, lg = sc.score(proto, m, "nominal"), sc.score(proto, m, "large")
            if n and lg and n[2] >= 3 and lg[2] >= 3:
                out[m] = (n, lg)
    return out


def goal(sc: Scores, proto: str) -> dict | None:
    """The goal check on one system and protocol: the robust row chosen by the rule of
    :func:`recommended` among the robust ones, against every non-robust row at MVR's budget.

    Met when its large score is above every non-robust row's and its nominal is within 10 % of the
    best non-robust nominal.
    """
    rows = _at_budget(sc, proto)
    robust = {m: v for m, v in rows.items() if m.split(" [")[0] in ROBUST}
    plain = {m: v for m, v in rows.items() if m.split(" [")[0] not in ROBUST}
    if not robust or not plain:
        return None
    pick = pick_by_rule(robust)
    (n, lg) = robust[pick]
    rival = max(plain, key=lambda m: plain[m][1][0])
    nominal_best = max(plain, key=lambda m: plain[m][0][0])
    ref = plain[nominal_best][0][0]
    cost = (ref - n[0]) / abs(ref) if ref else 0.0
    return {"robust": pick, "nominal": n, "large": lg, "rival": rival, "rival_large": plain[rival][1],
            "nominal_ref": nominal_best, "cost": cost, "beats": lg[0] > plain[rival][1][0], "cheap": cost <= 0.1}


def table_goal(scores: dict[str, Scores]) -> str:
    lines = ["| system | protocol | robust row (rule) | nominal | large | best non-robust on large | its large "
             "| nominal cost vs best non-robust | goal |", "|---|---|---|---|---|---|---|---|---|"]
    for env in SYSTEMS:
        for proto in PROTOCOLS:
            g = goal(scores[env], proto)
            if g is None:
                lines.append(f"| {env} | {proto} | – | | | | | | no rows yet |")
                continue
            word = "met" if g["beats"] and g["cheap"] else "not met: " + " and ".join(
                w for w, bad in (("below on large", not g["beats"]), ("nominal cost > 10 %", not g["cheap"])) if bad)
            lines.append(f"| {env} | {proto} | {g['robust']} | {fmt(g['nominal'])} | {fmt(g['large'])} | {g['rival']} | "
                         f"{fmt(g['rival_large'])} | {100 * g['cost']:+.0f} % ({g['nominal_ref']}) | {word} |")
    return "\n".join(lines)


def table_verdicts(scores: dict[str, Scores]) -> str:
    lines = ["| claim | system | paper_text | released_code |", "|---|---|---|---|"]
    for env in SYSTEMS:
        sc = scores[env]
        online = "SAC" if "SAC" in sc.queries else "MPC"
        claims = [
            ("(a) MVR+RFQI comparable to RFQI (large; within 10 %)", "MVR+RFQI", "RFQI", True),
            ("(b) MVR+RFQI above MVR+FQI (large)", "MVR+RFQI", "MVR+FQI", False),
            (f"(b) MVR+RFQI above {online} (large)", "MVR+RFQI", online, False),
            ("(c) RFQI above FQI (large)", "RFQI", "FQI", False),
        ]
        for name, a, b, comparable in claims:
            cells = []
            for p in PROTOCOLS:
                ref = sc.score(p, b, "large") if comparable else None
                cells.append(_verdict(sc.paired(p, a, b), ref))
            lines.append(f"| {name} | {env} | " + " | ".join(cells) + " |")
        q_mvr, q_rfqi = sc.queries.get("MVR+RFQI", (0, 0))[0], sc.queries.get("RFQI", (0, 0))[0]
        ratio = f"{q_rfqi / q_mvr:,.0f}×" if q_mvr else "–"
        lines.append(f"| Table 2: RFQI / MVR true queries (paper's data alone: {PAPER_RATIO[env]:,.0f}×) | {env} | "
                     f"{ratio} | {ratio} |")
    return "\n".join(lines)


def blocks() -> dict[str, str]:
    scores = {env: load(env) for env in SYSTEMS}
    cost_tables = {env: method_cost_table(env) for env in SYSTEMS}
    out = {"which_method": table_which_method(scores, cost_tables), "verdicts": table_verdicts(scores),
           "goal": table_goal(scores)}
    for env in SYSTEMS:
        for proto in PROTOCOLS:
            out[f"{env}_{proto}"] = table_main(scores[env], env, proto,
                                               cost_tables[env] if proto == "paper_text" else None)
        out[f"{env}_studies"] = table_studies(scores[env])
    return out


BLOCK = re.compile(r"(<!-- BEGIN GENERATED: (\w+) -->\n)(.*?)(<!-- END GENERATED: \2 -->)", re.S)


def render(text: str, tables: dict[str, str]) -> str:
    """``text`` with every generated block replaced by its table.

    Raises:
        SystemExit: a block names no known table.
    """
    def sub(m: re.Match) -> str:
        if m.group(2) not in tables:
            raise SystemExit(f"REPORT.md block {m.group(2)!r} names no table; expected one of {sorted(tables)}")
        return m.group(1) + tables[m.group(2)] + "\n" + m.group(4)

    return BLOCK.sub(sub, text)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true", help="exit 1 if REPORT.md is not current")
    p.add_argument("--report", type=Path, default=REPORT)
    args = p.parse_args(argv)
    text = args.report.read_text()
    new = render(text, blocks())
    if args.check:
        if new != text:
            stale = [m.group(2) for m, n in zip(BLOCK.finditer(text), BLOCK.finditer(new)) if m.group(0) != n.group(0)]
            print(f"{args.report}: generated blocks not current: {stale}; run python experiments/report.py")
            return 1
        return 0
    args.report.write_text(new)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
