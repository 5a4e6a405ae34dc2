"""Schema of the ``model`` group (the GP world model f_hat_n) and its checks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional

import torch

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
        mean_kernel: how the learned model evaluates its mean μ_n (the learned env in ``mean``
            mode, the planners): ``tiled`` (torch tiles, any device, the default: the published
            keys) or ``native`` (one fused float64 C kernel, CPU only, compiled on first use with
            ``$CC``; ~2.3x faster on Reacher, the learned env then at least as fast as MuJoCo; see
            :class:`torchrl_dr.models.GPDynamicsModel`). The two agree to float64 rounding, not bit
            for bit, so ``native`` gets its own artefact keys.
    """

    hyperparameters: str = "paper"
    fit_points: int = 1500
    fit_iterations: int = 200
    noise_std: Optional[float] = None
    project_to_state_box: bool = True
    mean_kernel: str = "tiled"


def validate_model_choices(cfg: Any) -> None:
    """``model.hyperparameters`` is ``paper`` or ``fit``; ``model.mean_kernel`` ``tiled`` or ``native``,
    and ``native`` only on the CPU with a working C compiler (built here, before any stage runs)."""
    choice("model.hyperparameters", cfg.model.hyperparameters)
    choice("model.mean_kernel", cfg.model.mean_kernel)
    if cfg.model.mean_kernel == "native":
        device = str(cfg.device) if "device" in cfg else "cpu"
        if torch.device(device).type != "cpu":
            raise ValueError(f"model.mean_kernel='native' runs on the CPU only, got device={device!r}; "
                             "use model.mean_kernel=tiled")
        from torchrl_dr.models.gp_mean_native import load_native_mean

        try:
            load_native_mean()
        except RuntimeError as err:
            raise ValueError(f"model.mean_kernel='native' cannot be built here: {err}") from err


def validate_model_sizes(cfg: Any) -> None:
    """The ML-II fit's point and step counts (``fit`` only) and the observation-noise std."""
    if cfg.model.hyperparameters == "fit":
        at_least("model.fit_points", cfg.model.fit_points, 1)
        at_least("model.fit_iterations", cfg.model.fit_iterations, 1)
    if cfg.model.noise_std is not None:
        at_least("model.noise_std", cfg.model.noise_std, 0)
