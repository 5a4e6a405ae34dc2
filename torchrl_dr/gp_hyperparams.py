"""GP hyperparameters per system (ARD SE kernel per output, normalised inputs and delta outputs).

The tables are data, shipped beside this module as ``gp_hyperparams.json`` (package data of the
wheel) and read once at import; this module names them and says where they come from.

Pendulum and Cartpole: the values the paper reused (fitted offline by ML-II in the BARL code base,
Mehta et al. 2022), see ../shared/reference-notes.md §2. Pendulum inputs (θ, θ̇, u), outputs Δθ,
Δθ̇; Cartpole inputs (x, ẋ, θ, θ̇, u), outputs Δx, Δẋ, Δθ, Δθ̇.

Reacher, inputs (θ0, θ1, tx, ty, ω0, ω1, (f-t)x, (f-t)y, a0, a1): per output the better of two sets,
:data:`REACHER_SOURCE`:

* :data:`REACHER_PUBLISHED`: as published (rounded) in the BARL config;
* :data:`REACHER_FIT`: an ML-II refit (gpytorch, noise fixed 0.01) on 1500 uniform random Reacher
  transitions: benchmarks/fit_gp_hyperparams.py, first Adam 60 steps lr 0.05 from unit values
  (benchmarks/results/fit_gp_hyperparams_reacher.json), then outputs Δθ1, Δω1, Δ(f-t) continued
  for 80 steps lr 0.1 (..._reacher_continued.json). Held-out RMSE 0.0118 vs 0.104 published.

Shipped (:data:`REACHER`): per output the set with the lower held-out RMSE (outputs are independent
GPs), except the target deltas, which keep the published constant model (α = 1e-6): the target
never moves inside an episode; the simulator only moves it at its joint limits (|t| > 0.27, outside
the start disc), which the refit would otherwise spend MVR queries on::

    output:                  Δθ0    Δθ1   Δtx   Δty   Δω0    Δω1   Δ(f-t)x Δ(f-t)y
    held-out RMSE published: 2.4e-4 .0204 .0050 .0048 1.2e-4 .0236 .224    .187
    held-out RMSE refit:     1.2e-3 .0041 .0041 .0040 3.1e-4 .0255 .0141   .0144

Keys per system: ``lengthscales`` ℓ [ds][ds + da] (input order: state dims, then action dims),
``signal_std`` α [ds] (k = α² exp(-½ Σ ((x - x')/ℓ)²)), ``noise_std`` √λ (normalised delta units).
"""

from __future__ import annotations

import json
from importlib import resources

__all__ = ["HYPERPARAMS", "REACHER_FIT", "REACHER_PUBLISHED", "REACHER_SOURCE", "TABLES_FILE"]

#: the data file of the tables, inside this package
TABLES_FILE = "gp_hyperparams.json"

_DATA = json.loads(resources.files(__package__).joinpath(TABLES_FILE).read_text(encoding="utf-8"))

PENDULUM: dict = _DATA["tables"]["pendulum"]
CARTPOLE: dict = _DATA["tables"]["cartpole"]
REACHER_PUBLISHED: dict = _DATA["tables"]["reacher_published"]
REACHER_FIT: dict = _DATA["tables"]["reacher_fit"]
#: per Reacher output, the set it takes its hyperparameters from ("published" or "fit")
REACHER_SOURCE: tuple[str, ...] = tuple(_DATA["reacher_source"])


def _pick(sources: tuple[str, ...]) -> dict:
    sets = {"published": REACHER_PUBLISHED, "fit": REACHER_FIT}
    return {
        "lengthscales": [list(sets[src]["lengthscales"][i]) for i, src in enumerate(sources)],
        "signal_std": [sets[src]["signal_std"][i] for i, src in enumerate(sources)],
        "noise_std": 0.01,
    }


REACHER = _pick(REACHER_SOURCE)

HYPERPARAMS: dict[str, dict] = {
    "pendulum": PENDULUM,
    "cartpole": CARTPOLE,
    "reacher": REACHER,
}
