"""What every stage shares: per-stage seeds, the nominal simulator, the device's share of a key.

A stage is a function ``(out_dir, work_dir) -> meta`` built from a typed stage config (a frozen
dataclass of each stage module, made from the hydra config at the runner's edge); ``meta``
holds ``queries``: the true-simulator queries the stage itself made, read from the simulator's
counter (``sim.num_queries``), never computed from the config.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Union

from torchrl.envs import EnvBase

from torchrl_dr.pipeline.config import EnvConfig
from torchrl_dr.envs import make_simulator
from torchrl_dr.envs.simulator import Simulator
from torchrl_dr.pipeline.keys import device_key
from torchrl_dr.seeds import stage_seed

__all__ = ["StageFn", "StageConfig", "stage_seed", "device_key", "build_simulator", "as_record", "projected_fraction"]

#: a stage: ``(artefact_dir, work_dir) -> meta``.
StageFn = Callable[[Path, Path], dict[str, Any]]
#: the ``env`` config, typed (``EnvConfig``) or as the plain mapping recorded in an artefact.
EnvLike = Union[EnvConfig, Mapping[str, Any]]


@dataclass(frozen=True, kw_only=True)
class StageConfig:
    """The settings a stage config shares with the others: its seed, device and progress reports.

    A stage's config subclasses it with its own sections (keyword-only, like these) and builds
    itself from the root config with :meth:`from_root`.

    Attributes:
        seed: seed of the stage's generators and of torch's global generator.
        device: where the stage's networks and updates run.
        progress: send progress lines to the stage's ``log``.
    """

    seed: int
    device: str = "cpu"
    progress: bool = False

    @classmethod
    def from_root(cls, cfg: Any, seed: int, **sections: Any) -> "StageConfig":
        """``cls(**sections)`` with ``seed`` and the root config's ``device`` and ``progress``."""
        return cls(**sections, seed=int(seed), device=str(cfg.device) if "device" in cfg else "cpu",
                   progress=bool(cfg.progress))


def as_record(cfg: Any) -> dict[str, Any]:
    """A typed config dataclass (or a mapping) as the plain dict artefacts record and hash."""
    if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):
        return dataclasses.asdict(cfg)
    if isinstance(cfg, Mapping):
        return dict(cfg)
    raise TypeError(f"expected a config dataclass or a mapping, got {type(cfg).__name__}")


def build_simulator(env_cfg: EnvLike) -> Simulator:
    """The nominal true simulator P^o from the ``env`` config (typed, or the mapping an artefact recorded).

    Args:
        env_cfg: ``EnvConfig`` or a mapping with ``name`` and optional ``noise_std`` and ``params``.

    Returns:
        The simulator, its query counter at 0.
    """
    env = as_record(env_cfg)
    return make_simulator(env["name"], noise_std=float(env.get("noise_std", 0.0)),
                          **{k: float(v) for k, v in dict(env.get("params", {})).items()})


def projected_fraction(env: EnvBase) -> float | None:
    """Fraction of predicted next states a ``GPModelEnv(project_to_state_box=True)`` moved onto S."""
    return getattr(env, "projected_fraction", None)
