"""The evaluation stage: every policy on every perturbation of P^o -> ``results.csv``.

Also the do-nothing reference policy (:func:`zero_action_policy`). The harness rolls the
policies out in CPU simulators; policies that live on another ``device`` are wrapped by their
loaders' callers with :func:`torchrl_dr.modules.on_device`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig
from tensordict.nn import TensorDictModule

from torchrl_dr.envs.simulator import Simulator
from torchrl_dr.eval.harness import PAPER_TEXT, EvalMethod, Perturbation, evaluate, write_results
from torchrl_dr.pipeline.stages.common import StageFn, stage_seed

__all__ = ["EvaluationStageConfig", "evaluation_stage", "zero_action_policy"]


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
        rows = evaluate(nominal, list(methods), list(perturbations), episodes=config.episodes, seed=config.seed,
                        progress=log if config.progress else None, protocol=config.protocol)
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
