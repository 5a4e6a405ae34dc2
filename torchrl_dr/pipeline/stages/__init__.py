"""The stages of the paper's experiment, one module each, each built from a typed stage config.

Module 1 (learn the model): :mod:`~torchrl_dr.pipeline.stages.mvr` (``mvr_stage``: MVR queries
of P^o, the GP world model f_hat_n; ``make_model_env``: the learned env on it).

Module 2 (robust policy from offline data): :mod:`~torchrl_dr.pipeline.stages.behaviour`
(``sac_stage``: SAC on the learned model or P^o; ``make_mpc_policy``: CEM MPC),
:mod:`~torchrl_dr.pipeline.stages.dataset` (``dataset_stage``: |D| epsilon-greedy transitions),
:mod:`~torchrl_dr.pipeline.stages.offline` (``offline_stage``: RFQI / FQI on a dataset),
:mod:`~torchrl_dr.pipeline.stages.planner` (``planner_stage``: robust FVI on f_hat_n).

Then :mod:`~torchrl_dr.pipeline.stages.evaluation` (``evaluation_stage``: ``results.csv``).

Each stage function is ``(out_dir, work_dir) -> meta`` and takes a frozen config dataclass
(``MVRStageConfig``, ``SACStageConfig``, ...) built from the hydra config
(``<StageConfig>.from_config(cfg, ...)``); ``meta`` holds ``queries``, read from the simulator's
counter.

Each stage module also plans its stage for a run (:mod:`~torchrl_dr.pipeline.stages.plan`):
``mvr_plans``, ``behaviour_plans``, ``dataset_plans``, ``offline_plans``, ``planner_plans``
(``(ctx, resolved) -> [StagePlan]``) and ``evaluation_plan``: the stage name, its artefact key
(:mod:`torchrl_dr.pipeline.keys`), the upstream artefacts that key names and the stage function,
from one :class:`~torchrl_dr.pipeline.stages.plan.RunContext`. The runner
(:mod:`torchrl_dr.pipeline.runner`) loops over the plans.
"""

from torchrl_dr.pipeline.stages.behaviour import SACStageConfig, load_sac_actor, make_mpc_policy, sac_stage
from torchrl_dr.pipeline.stages.common import StageFn, as_record, build_simulator, device_key, projected_fraction, stage_seed
from torchrl_dr.pipeline.stages.dataset import DatasetStageConfig, dataset_stage
from torchrl_dr.pipeline.stages.evaluation import EvaluationStageConfig, evaluation_stage, zero_action_policy
from torchrl_dr.pipeline.stages.mvr import MVRStageConfig, load_gp_model, make_model_env, mvr_stage
from torchrl_dr.pipeline.stages.offline import (
    OfflineStageConfig,
    algo_record,
    build_loss,
    load_offline_policy,
    offline_stage,
    policy_model_return,
)
from torchrl_dr.pipeline.stages.planner import PlannerStageConfig, load_planner_policy, planner_stage
from torchrl_dr.pipeline.stages.behaviour import behaviour_plans
from torchrl_dr.pipeline.stages.dataset import dataset_plans
from torchrl_dr.pipeline.stages.evaluation import evaluation_plan, publish_results
from torchrl_dr.pipeline.stages.mvr import learned_env, mvr_plans
from torchrl_dr.pipeline.stages.offline import offline_plans
from torchrl_dr.pipeline.stages.plan import ArtefactRef, PlannedArtefact, RunContext, Stackable, StagePlan
from torchrl_dr.pipeline.stages.planner import planner_plans

__all__ = [
    "StageFn",
    "stage_seed",
    "device_key",
    "as_record",
    "build_simulator",
    "projected_fraction",
    "MVRStageConfig",
    "mvr_stage",
    "load_gp_model",
    "make_model_env",
    "SACStageConfig",
    "sac_stage",
    "load_sac_actor",
    "make_mpc_policy",
    "DatasetStageConfig",
    "dataset_stage",
    "OfflineStageConfig",
    "algo_record",
    "build_loss",
    "offline_stage",
    "load_offline_policy",
    "policy_model_return",
    "PlannerStageConfig",
    "planner_stage",
    "load_planner_policy",
    "EvaluationStageConfig",
    "evaluation_stage",
    "zero_action_policy",
    "StagePlan",
    "Stackable",
    "PlannedArtefact",
    "ArtefactRef",
    "RunContext",
    "learned_env",
    "mvr_plans",
    "behaviour_plans",
    "dataset_plans",
    "offline_plans",
    "planner_plans",
    "evaluation_plan",
    "publish_results",
]
