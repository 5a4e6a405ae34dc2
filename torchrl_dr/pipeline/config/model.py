"""Schema of the ``model`` group (the GP world model f_hat_n) and its checks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional

from torchrl_dr.pipeline.config.checks import at_least, choice

__all__ = ["ModelConfig", "validate_model_choices", "validate_model_sizes"]


@dataclass
class ModelConfig:
    """The GP world model f_hat_n (independent exact GPs on normalised state deltas).

    Attributes:
        hyperparameters: ``paper`` (the fixed published values of the reference notes, in
            :data:`torchrl_dr.models.HYPERPARAMS`) or ``fit`` (ML-II with gpytorch on
            ``fit_points`` uniform random transitions before MVR; those queries are counted too).
        fit_points: transitions used by ``fit``.
        fit_iterations: Adam steps of the ML-II fit.
        noise_std: GP observation-noise std in normalised units (None: the hyperparameter set's
            value, 0.01 in the paper).
        project_to_state_box: project the learned model's predicted next states onto the state
            space S (``sim.state_bounds``) and recompute the known reward there (see
            :class:`torchrl_dr.pipeline.stages.make_model_env`); keeps model rewards inside
            ``sim.reward_bounds``, which the robust losses require.
    """

    hyperparameters: str = "paper"
    fit_points: int = 1500
    fit_iterations: int = 200
    noise_std: Optional[float] = None
    project_to_state_box: bool = True


def validate_model_choices(cfg: Any) -> None:
    """``model.hyperparameters`` is ``paper`` or ``fit``."""
    choice("model.hyperparameters", cfg.model.hyperparameters)


def validate_model_sizes(cfg: Any) -> None:
    """The ML-II fit's point and step counts (``fit`` only) and the observation-noise std."""
    if cfg.model.hyperparameters == "fit":
        at_least("model.fit_points", cfg.model.fit_points, 1)
        at_least("model.fit_iterations", cfg.model.fit_iterations, 1)
    if cfg.model.noise_std is not None:
        at_least("model.noise_std", cfg.model.noise_std, 0)
