"""torchrl_dr: distributionally robust model-based RL in continuous state spaces, on TorchRL.

Implements "Distributionally Robust Model-based Reinforcement Learning with Large State
Spaces" (Ramesh, Sessa, Hu, Krause, Bogunovic): a GP world model learned by Maximum Variance
Reduction (MVR) from a generative model, and Robust Fitted Q-Iteration (RFQI) on offline data
generated on the learned model.

The names a TorchRL user composes are importable from here (``from torchrl_dr import
MVRCollector``); each is defined in one module of the package (:data:`PUBLIC_NAMES` says which)
and loaded on first use, so ``import torchrl_dr`` imports neither torch nor gymnasium and
registers nothing (the gymnasium ids: :func:`register_gym_envs`).
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

#: public name -> the module that defines it (its one home).
PUBLIC_NAMES: dict[str, str] = {
    # simulators (generative models), their start law, TorchRL / gymnasium views, the learned env
    "Simulator": "torchrl_dr.envs.simulator",
    "PendulumSimulator": "torchrl_dr.envs.pendulum",
    "CartpoleSimulator": "torchrl_dr.envs.cartpole",
    "ReacherSimulator": "torchrl_dr.envs.reacher",
    "make_simulator": "torchrl_dr.envs.factory",
    "StartDistribution": "torchrl_dr.envs.start",
    "SimulatorEnv": "torchrl_dr.envs.torchrl_env",
    "PlanningSimulatorEnv": "torchrl_dr.envs.planning_env",
    "SimulatorGymEnv": "torchrl_dr.envs.gym_envs",
    "register_gym_envs": "torchrl_dr.envs.gym_envs",
    "GPModelEnv": "torchrl_dr.envs.gp_env",
    # the GP world model
    "GPDynamicsModel": "torchrl_dr.models.gp",
    "DeltaTransitionModel": "torchrl_dr.models.transition",
    "gp_world_model": "torchrl_dr.models.world_model",
    "KnownReward": "torchrl_dr.models.world_model",
    # MVR (Algorithm 1)
    "MVRCollector": "torchrl_dr.collectors.mvr",
    # behaviour policies, offline data, trainers
    "EpsilonGreedy": "torchrl_dr.modules.exploration",
    "train_sac": "torchrl_dr.trainers.sac",
    "generate_dataset": "torchrl_dr.data.dataset",
    "load_dataset": "torchrl_dr.data.dataset",
    "OfflineTrainer": "torchrl_dr.trainers.offline",
    # the losses and the robust operator
    "worst_case_expectation": "torchrl_dr.objectives.functional",
    "FQILoss": "torchrl_dr.objectives.fqi",
    "RFQILoss": "torchrl_dr.objectives.rfqi",
    "RobustSACLoss": "torchrl_dr.planners.actor_critic",
    # robust planning on the world model
    "RobustFittedValueIteration": "torchrl_dr.planners.fvi",
    "planner_from_gp": "torchrl_dr.planners.gp_planner",
    "GridValueFunction": "torchrl_dr.planners.values",
    "MLPValueFunction": "torchrl_dr.planners.values",
    "RobustGreedyPolicy": "torchrl_dr.planners.policies",
    "ModelCEMPolicy": "torchrl_dr.planners.policies",
    "RobustActorCritic": "torchrl_dr.planners.actor_critic",
    "make_planner": "torchrl_dr.planners.build",
    "make_policy": "torchrl_dr.planners.build",
    "fit_planner": "torchrl_dr.planners.build",
    "save_planner": "torchrl_dr.planners.build",
    "load_planner": "torchrl_dr.planners.build",
    # the evaluation harness
    "evaluate": "torchrl_dr.eval.harness",
    "rollout_returns": "torchrl_dr.eval.harness",
    "EvalMethod": "torchrl_dr.eval.harness",
    "Perturbation": "torchrl_dr.eval.harness",
    "EvalProtocol": "torchrl_dr.eval.harness",
    "evaluate_env_sweeps": "torchrl_dr.eval.harness",
    "EnvSweep": "torchrl_dr.eval.harness",
    "write_results": "torchrl_dr.eval.results",
    "read_results": "torchrl_dr.eval.results",
    "make_report": "torchrl_dr.eval.report",
}

__all__ = ["__version__", *PUBLIC_NAMES]


def __getattr__(name: str) -> Any:
    """Loads a public name from its home module on first access (PEP 562)."""
    home = PUBLIC_NAMES.get(name)
    if home is None:
        raise AttributeError(f"module 'torchrl_dr' has no attribute {name!r}")
    value = getattr(importlib.import_module(home), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *PUBLIC_NAMES})
