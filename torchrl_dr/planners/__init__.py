"""Robust planning directly on a learned world model (beyond the paper): MVR+RFVI / MVR+FVI.

* :mod:`~torchrl_dr.planners.values`: value approximators (grid averager, MLP with angle features).
* :mod:`~torchrl_dr.planners.fvi`: robust fitted value iteration with exact K-sample KL / chi2 / TV
  targets (optionally epistemic), the closed-form TV-over-S target, and the nominal target.
* :mod:`~torchrl_dr.planners.model_sets`: the adversary's finite model sets of the ``delta`` /
  ``gain`` targets and their next-state atoms.
* :mod:`~torchrl_dr.planners.gp_planner`: the action grid, the uniform state sampler and
  :func:`planner_from_gp` (robust FVI on a learned GP for a simulator's task).
* :mod:`~torchrl_dr.planners.policies`: greedy robust lookahead and CEM with a robust terminal value.
* :mod:`~torchrl_dr.planners.actor_critic`: a robust soft actor-critic trained on the model with
  the same exact robust targets over K next-state atoms (multi-dimensional actions).
* :mod:`~torchrl_dr.planners.actor_critic_stacked`: S of those actor-critics trained together (the
  lean maths: one stacked update of all S per step).
* :mod:`~torchrl_dr.planners.build`: planners from plain settings, the radius rules (fixed,
  calibrated, price of robustness on f_hat), save / load.

Internals of the pipeline (``planner_key``, ``fit_planners_stacked``, ``VALUES`` in
:mod:`~torchrl_dr.planners.build`; ``stack_signature`` in
:mod:`~torchrl_dr.planners.actor_critic_stacked`) are imported from their modules.
"""

from torchrl_dr.planners.actor_critic import ActorCriticHistory, RobustActorCritic, RobustSACLoss
from torchrl_dr.planners.actor_critic_stacked import fit_actor_critics_stacked
from torchrl_dr.planners.build import (
    RADIUS_RULES,
    ROUTES,
    calibrated_rho,
    fit_planner,
    load_planner,
    make_planner,
    make_policy,
    save_planner,
)
from torchrl_dr.planners.fvi import TARGETS, FitHistory, RobustFittedValueIteration
from torchrl_dr.planners.gp_planner import action_grid, planner_from_gp, uniform_state_sampler
from torchrl_dr.planners.model_sets import delta_factors, gain_factors
from torchrl_dr.planners.policies import ModelCEMPolicy, RobustGreedyPolicy, as_tensordict_policy
from torchrl_dr.planners.values import GridValueFunction, MLPValueFunction, ValueFunction

__all__ = [
    "RADIUS_RULES", "ROUTES", "TARGETS", "RobustActorCritic", "RobustSACLoss", "ActorCriticHistory",
    "RobustFittedValueIteration", "FitHistory", "action_grid", "delta_factors", "gain_factors", "uniform_state_sampler",
    "planner_from_gp",
    "GridValueFunction", "MLPValueFunction", "ValueFunction",
    "RobustGreedyPolicy", "ModelCEMPolicy", "as_tensordict_policy",
    "make_planner", "make_policy", "fit_planner", "save_planner", "load_planner", "calibrated_rho",
    "fit_actor_critics_stacked",
]
