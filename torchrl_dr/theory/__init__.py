"""The paper's theory as tools: sample-complexity calculators and calibrated radii.

* :mod:`torchrl_dr.theory.bounds`: beta_n(delta), Lemma 1's model-error bound, and N for
  the KL (Theorem 1), chi^2 (Proposition 2) and TV (Proposition 3) uncertainty sets.
* :mod:`torchrl_dr.theory.information_gain`: the maximum information gain Gamma_n, greedy
  (a (1 - 1/e)-approximation of the maximum over a candidate pool) and a certified upper
  bound of the pool maximum.
* :mod:`torchrl_dr.theory.radius`: the uncertainty-calibrated radius rho(s, a) from the GP
  posterior (beyond the paper).
* Robust planning on the learned GP (beyond the paper) lives in :mod:`torchrl_dr.planners`.
* :mod:`torchrl_dr.theory.settings`: the paper's environments (dimensions, GP kernels).
* ``python -m torchrl_dr.theory`` prints the table of N.
"""

from torchrl_dr.theory.bounds import (
    SampleComplexity,
    beta_fixed,
    beta_n,
    chi2_rhs,
    kl_rhs,
    lemma1_model_error_bound,
    sample_complexity,
    solve_sample_complexity,
    tv_rhs,
)
from torchrl_dr.theory.information_gain import (
    GreedyTrace,
    InformationGainEstimate,
    greedy_information_gain,
    information_gain_brute_force,
    information_gain_of,
    information_gain_upper_bound,
    uniform_pool,
)
from torchrl_dr.theory.radius import (
    CalibratedRadius,
    bayesian_beta,
    calibrated_radius,
    gaussian_divergence,
    radius_coverage,
)
from torchrl_dr.theory.settings import PAPER_SETTINGS, PaperSetting, paper_kernels

__all__ = [
    "SampleComplexity",
    "beta_fixed",
    "beta_n",
    "chi2_rhs",
    "kl_rhs",
    "tv_rhs",
    "lemma1_model_error_bound",
    "sample_complexity",
    "solve_sample_complexity",
    "GreedyTrace",
    "InformationGainEstimate",
    "greedy_information_gain",
    "information_gain_brute_force",
    "information_gain_of",
    "information_gain_upper_bound",
    "uniform_pool",
    "PAPER_SETTINGS",
    "PaperSetting",
    "paper_kernels",
    "CalibratedRadius",
    "bayesian_beta",
    "calibrated_radius",
    "gaussian_divergence",
    "radius_coverage",
]
