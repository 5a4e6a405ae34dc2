"""GP hyperparameters per system (ARD SE kernel per output, normalised inputs and delta outputs).

Pendulum and Cartpole: the values the paper reused (fitted offline by ML-II in the BARL code base,
Mehta et al. 2022), see ../shared/reference-notes.md §2. Reacher: per output the better of the
published set and an ML-II refit, see ``REACHER_SOURCE`` below.

Keys per system: ``lengthscales`` ℓ [ds][ds + da] (input order: state dims, then action dims),
``signal_std`` α [ds] (k = α² exp(-½ Σ ((x - x')/ℓ)²)), ``noise_std`` √λ (normalised delta units).
"""

from __future__ import annotations

__all__ = ["HYPERPARAMS", "REACHER_FIT", "REACHER_PUBLISHED", "REACHER_SOURCE"]

PENDULUM = {
    # inputs (θ, θ̇, u); outputs Δθ, Δθ̇
    "lengthscales": [[2.27, 7.73, 138.94], [0.84, 288.15, 11.05]],
    "signal_std": [0.54, 0.22],
    "noise_std": 0.01,
}

CARTPOLE = {
    # inputs (x, ẋ, θ, θ̇, u); outputs Δx, Δẋ, Δθ, Δθ̇
    "lengthscales": [
        [80430.0, 4.40, 116218.0, 108521.0, 103427.0],
        [290.0, 318.2, 0.39, 1.57, 33.17],
        [1063051.0, 1135236.0, 1239431.0, 25.09, 1176016.0],
        [331.7, 374.0, 0.32, 1.88, 39.83],
    ],
    "signal_std": [0.26, 2.32, 11.59, 3.01],
    "noise_std": 0.01,
}

# Reacher as published (rounded) in the BARL config; inputs (θ0, θ1, tx, ty, ω0, ω1, (f-t)x, (f-t)y, a0, a1).
REACHER_PUBLISHED = {
    "lengthscales": [
        [286950.0, 253061.0, 325172.0, 277677.0, 5.33, 171941.0, 241700.0, 213581.0, 84.0, 222984.0],
        [2341.0, 1485.0, 2476.0, 2092.0, 1467.0, 6.86, 1913.0, 1714.0, 1576.0, 73.76],
        [2.30, 2.57, 1.82, 1.51, 1.95, 2.14, 1.86, 1.82, 3.93, 4.0],
        [2.30, 2.57, 1.82, 1.51, 1.95, 2.14, 1.86, 1.82, 3.93, 4.0],
        [284371.0, 228666.0, 335956.0, 295749.0, 23.25, 171333.0, 251175.0, 215452.0, 9.2, 143176.0],
        [238805.0, 0.344, 154315.0, 177981.0, 148042.0, 0.809, 175206.0, 139659.0, 157683.0, 16.7],
        [19.76, 12388.0, 5.27, 2.98, 0.85, 0.77, 3.53, 2.23, 16.57, 12499.0],
        [2.35, 899.0, 3.266, 71.7, 1.08, 0.885, 2.142, 6.523, 21.11, 29.56],
    ],
    "signal_std": [0.999, 0.669, 1e-6, 1e-6, 0.433, 0.865, 0.632, 0.698],
    "noise_std": 0.01,
}

# ML-II refit (gpytorch, noise fixed 0.01) on 1500 uniform random Reacher transitions:
# benchmarks/fit_gp_hyperparams.py, first Adam 60 steps lr 0.05 from unit values
# (benchmarks/results/fit_gp_hyperparams_reacher.json), then outputs Δθ1, Δω1, Δ(f-t) continued for
# 80 steps lr 0.1 (..._reacher_continued.json). Held-out RMSE 0.0118 vs 0.104 published.
REACHER_FIT = {
    "lengthscales": [
        [3.092, 3.097, 3.095, 3.094, 3.041, 3.095, 3.095, 3.092, 3.092, 3.096],
        [8.247, 0.331, 8.084, 7.986, 8.371, 0.9907, 8.061, 8.36, 8.107, 7.826],
        [3.079, 3.083, 3.056, 3.082, 3.082, 3.082, 3.082, 3.078, 3.08, 3.084],
        [3.077, 3.082, 3.081, 3.05, 3.082, 3.082, 3.08, 3.078, 3.08, 3.083],
        [3.089, 3.094, 3.092, 3.091, 3.093, 3.092, 3.092, 3.089, 3.086, 3.094],
        [6.317, 0.1014, 7.436, 2.42, 6.339, 0.3971, 5.015, 6.986, 6.213, 2.492],
        [0.7342, 0.6816, 6.733, 8.92, 2.178, 2.516, 4.737, 8.94, 8.868, 8.911],
        [0.7331, 0.6915, 9.0, 6.684, 2.045, 2.463, 8.961, 4.871, 8.93, 8.962],
    ],
    "signal_std": [0.3233, 0.06919, 0.3217, 0.3219, 0.3196, 0.1185, 0.8551, 0.8575],
    "noise_std": 0.01,
}

# Shipped: per output the set with the lower held-out RMSE (outputs are independent GPs), except
# the target deltas, which keep the published constant model (α = 1e-6): the target never moves
# inside an episode; the simulator only moves it at its joint limits (|t| > 0.27, outside the start
# disc), which the refit would otherwise spend MVR queries on.
#   output:        Δθ0  Δθ1  Δtx  Δty  Δω0  Δω1  Δ(f-t)x Δ(f-t)y
#   held-out RMSE published: 2.4e-4 .0204 .0050 .0048 1.2e-4 .0236 .224 .187
#   held-out RMSE refit:     1.2e-3 .0041 .0041 .0040 3.1e-4 .0255 .0141 .0144
REACHER_SOURCE = ("published", "fit", "published", "published", "published", "published", "fit", "fit")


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
