"""The evaluation stage: every policy on every perturbation of P^o -> ``results.csv``.

Also the do-nothing reference policy (:func:`zero_action_policy`). The harness rolls the
policies out in CPU simulators; policies that live on another ``device`` are wrapped by their
loaders' callers with :func:`torchrl_dr.modules.on_device`.
"""

from __future__ import annotations

import shutil
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict.nn import TensorDictModule

from torchrl_dr import registry
from torchrl_dr.envs import PlanningSimulatorEnv
from torchrl_dr.envs.simulator import Simulator
from torchrl_dr.eval.harness import PAPER_TEXT, EvalMethod, Perturbation, evaluate, write_results
from torchrl_dr.eval.report import make_report
from torchrl_dr.pipeline import keys
from torchrl_dr.pipeline.artefacts import Artefact
from torchrl_dr.pipeline.config import ZERO_ACTION_LABEL, eval_protocol, perturbation_configs
from torchrl_dr.pipeline.stages.behaviour import make_mpc_policy, sac_policy
from torchrl_dr.pipeline.stages.common import StageFn, build_simulator, stage_seed
from torchrl_dr.pipeline.stages.plan import RunContext, StagePlan, plain
from torchrl_dr.pipeline.stages.planner import planner_label

__all__ = ["EvaluationStageConfig", "evaluation_stage", "zero_action_policy", "evaluation_plan", "publish_results"]

#: the evaluation stage's resumable checkpoint (in its work directory) and the seconds between its saves
EVAL_CHECKPOINT = "evaluation_checkpoint.pt"
EVAL_CHECKPOINT_EVERY_S = 60.0


@dataclass(frozen=True)
class EvaluationStageConfig:
    """Settings of the evaluation stage.

    Attributes:
        episodes: episodes per perturbation value (``eval.episodes``).
        seed: master seed of the run (episodes' initial states; torch's global generator is
            seeded with ``stage_seed(seed, "eval")``).
        progress: send progress lines to the stage's ``log``.
        protocol: the evaluation protocol's name (``eval.protocol``, the CSV ``protocol`` column).
    """

    episodes: int
    seed: int
    progress: bool = False
    protocol: str = PAPER_TEXT

    @classmethod
    def from_config(cls, cfg: DictConfig) -> "EvaluationStageConfig":
        """The stage's settings from the root config."""
        return cls(episodes=int(cfg.eval.episodes), seed=int(cfg.seed), progress=bool(cfg.progress),
                   protocol=str(cfg.eval.get("protocol", PAPER_TEXT)))


def evaluation_stage(nominal: Simulator, methods: Sequence[EvalMethod], perturbations: Sequence[Perturbation],
                     config: EvaluationStageConfig, log: Callable[[str], None] | None = None) -> StageFn:
    """Stage: evaluates ``methods`` on every value of every perturbation; writes ``results.csv``.

    Args:
        nominal: the evaluation's nominal simulator (the perturbations change its knobs; its start
            distribution starts the episodes).
        methods: the policies with their query counts.
        perturbations: the sweeps.
        config: the stage's settings.
        log: progress callable (used when ``config.progress``).

    Returns:
        The stage function; ``meta`` holds ``rows``.
    """

    def run(out: Path, work: Path) -> dict[str, Any]:
        torch.manual_seed(stage_seed(config.seed, "eval"))
        # resumable: a killed evaluation goes on after its last checkpointed point (the checkpoint
        # restores torch's global generator, which MPC's planner draws from, and the policies' own)
        rows = evaluate(nominal, list(methods), list(perturbations), episodes=config.episodes, seed=config.seed,
                        progress=log if config.progress else None, protocol=config.protocol,
                        checkpoint=work / EVAL_CHECKPOINT, checkpoint_every=EVAL_CHECKPOINT_EVERY_S)
        write_results(rows, out / "results.csv")
        return {"rows": len(rows)}

    return run


class _BoxCentre(torch.nn.Module):
    def __init__(self, centre: torch.Tensor) -> None:
        super().__init__()
        self.register_buffer("centre", centre)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.centre.to(observation.dtype).expand(*observation.shape[:-1], self.centre.numel())


def zero_action_policy(sim: Simulator) -> TensorDictModule:
    """The do-nothing reference: the action at the centre of the action box (0 for symmetric boxes).

    Args:
        sim: supplies the action box.

    Returns:
        A ``TensorDictModule`` (``observation`` -> ``action``).
    """
    low, high = sim.action_bounds
    return TensorDictModule(_BoxCentre((low + high) / 2), in_keys=["observation"], out_keys=["action"])


# ---------------------------------------------------------------------- plan of a run
def evaluation_plan(ctx: RunContext, resolved: Mapping[str, Artefact], methods: Sequence[EvalMethod]) -> StagePlan:
    """The run's ``evaluation`` stage: the trained methods, the zero-action reference and the online
    baseline on every perturbation.

    Its key holds each method's label and ``queries`` (read from the artefacts it consumed) and the
    names of every artefact of the run, so it is planned once those have run.

    Args:
        ctx: the run.
        resolved: every artefact of the run, by plan name (its upstream).
        methods: the trained methods' policies (the ``evaluated`` of their plans), in plan order.

    Returns:
        The plan, named ``evaluation``.

    Raises:
        ValueError: no method to evaluate.
    """
    cfg, seed = ctx.cfg, ctx.seed
    methods = list(methods)
    if bool(cfg.eval.zero_action):
        methods.append(EvalMethod(ZERO_ACTION_LABEL, zero_action_policy(ctx.nominal), queries=0))
    # the online baseline (SAC on P^o, or MPC planning in P^o)
    if ctx.online_label in ctx.wanted and ctx.kind == "sac":
        baseline = resolved["baseline_true"]
        methods.append(EvalMethod(ctx.online_label, sac_policy(ctx, baseline), queries=baseline.queries))
    elif ctx.online_label in ctx.wanted:
        plan_sim = build_simulator(ctx.env_cfg)
        mpc = make_mpc_policy(PlanningSimulatorEnv(plan_sim, seed=stage_seed(seed, "mpc_eval")),
                              OmegaConf.to_object(cfg.behavior.mpc))
        methods.append(EvalMethod(ctx.online_label, mpc, queries=0, planning_counter=lambda: plan_sim.num_queries))
    methods.sort(key=lambda e: registry.method_sort_key(e.label))
    if not methods:
        raise ValueError("no method to evaluate: every method is disabled or filtered out by eval.methods")
    perts = [Perturbation(name=k, knob=p.knob, values=list(p["values"]), mode=p.mode, fixed=dict(p.fixed))
             for k, p in perturbation_configs(cfg).items()]
    # acting settings outside the planner keys (they decide the evaluation)
    acting = {label: act for label, act in ((planner_label(name, p), keys.acting_key(plain(p)))
                                            for name, p in ctx.planners.items()) if act}
    key = keys.evaluation_stage_key([[e.label, e.queries] for e in methods],
                                    sorted(a.path.name for a in resolved.values()), plain(cfg.eval),
                                    ctx.env_cfg, seed, ctx.on_dev, acting)
    # the protocol's nominal model and start (training, data and MPC's planning model stay on env)
    run = evaluation_stage(eval_protocol(cfg).simulator(ctx.nominal), methods, perts,
                           EvaluationStageConfig.from_config(cfg), ctx.log)
    return StagePlan("evaluation", key, dict(resolved), run)


def publish_results(ctx: RunContext, evaluation: Artefact) -> dict[str, Any]:
    """Copies the evaluation's ``results.csv`` into the run directory and writes the report there.

    Returns:
        ``{"results": path of results.csv, "report": the report's markdown}``.
    """
    results = ctx.run_dir / "results.csv"
    shutil.copyfile(evaluation.path / "results.csv", results)
    report = make_report(results, ctx.run_dir, plots=bool(ctx.cfg.eval.plot), echo=True)
    sys.stdout.flush()
    return {"results": str(results), "report": report}
