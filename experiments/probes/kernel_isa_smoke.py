"""Probe: does the CPU kernel set torch dispatches to change the numbers of a run with the same keys?

Usage: python experiments/probes/kernel_isa_smoke.py avx2 default   (capabilities this CPU offers)

Runs ``experiment=smoke`` (one torch thread) once per ``ATEN_CPU_CAPABILITY`` value named and
compares its fingerprint (stage keys, artefact file hashes, ``results.csv``) with the committed
smoke-identity golden file (``tests/smoke_identity_golden.json``, recorded here with the CPU's own
kernels). Prints one JSON object: per capability, whether the keys and ``results.csv`` are equal,
how many artefact files changed bytes, and each method's mean return. ``default`` is torch's
non-vectorised kernel set; ``avx512`` exists only on CPUs that have it. Quoted in the research log
(notes/) for the rebuilds whose trained rows differ from the committed ones at equal keys; its
output here is ``experiments/probes/kernel_isa_smoke.json``.
"""
from __future__ import annotations

import csv
import json
import os
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))
import test_smoke_identity as smoke  # noqa: E402


def main(capabilities: list[str]) -> dict:
    golden = json.loads(smoke.GOLDEN.read_text())
    out = {}
    for cap in capabilities:
        os.environ["ATEN_CPU_CAPABILITY"] = cap  # inherited by the smoke run's subprocess
        with tempfile.TemporaryDirectory() as tmp:
            run = Path(tmp) / "run"
            smoke.run_smoke(run)
            fp = smoke.fingerprint(run)
            returns = defaultdict(list)
            with open(run / "results.csv", newline="") as fh:
                for r in csv.DictReader(fh):
                    returns[r["method"]].append(float(r["return"]))
        changed = sorted(k for k, v in golden["files"].items() if fp["files"].get(k) != v)
        out[cap] = {"keys_equal": fp["keys"] == golden["keys"], "results_csv_equal": fp["results_csv"] == golden["results_csv"],
                    "files_changed": len(changed), "files": len(golden["files"]), "first_changed": changed[:8],
                    "mean_return_by_method": {m: round(sum(v) / len(v), 4) for m, v in returns.items()}}
    return out


if __name__ == "__main__":
    if not sys.argv[1:]:
        sys.exit(__doc__)
    print(json.dumps(main(sys.argv[1:])))
