"""The paper's environments as inputs to the bounds: dimensions and GP kernels.

The kernel hyperparameters are the ones the paper reused from the BARL code base (ARD
squared-exponential per output, k = alpha^2 exp(-0.5 sum ((x - x') / l)^2), inputs (s, a)
normalised to [-1, 1], GP noise std 0.01), read from
:data:`torchrl_dr.registry.SYSTEMS` (dimensions, budgets, GP hyperparameters) so the bounds use
the kernels the GP uses.

Glossary (code name -> paper symbol):
    state_dim: d = dim(S), the number of GP outputs.
    input_dim: p = dim(S x A).
    lengthscales[l], outputscales[l]: l_j and alpha of the kernel k_l of output l.
    noise_std: sigma (GP noise std; lambda = sigma^2).
    budget: the number of MVR queries N the paper used.
"""

from __future__ import annotations

from dataclasses import dataclass

import gpytorch

from torchrl_dr.registry import SYSTEMS
from torchrl_dr.models.kernels import make_ard_rbf_kernel

__all__ = ["PaperSetting", "PAPER_SETTINGS", "paper_kernels"]


@dataclass(frozen=True)
class PaperSetting:
    """One environment of the paper, as the bounds see it.

    Attributes:
        name: environment name.
        state_dim: d.
        action_dim: dim(A).
        lengthscales: per output, the ARD length-scales over the p inputs.
        outputscales: per output, the signal std alpha (the kernel variance is alpha^2).
        noise_std: GP noise std sigma.
        budget: MVR queries the paper used for this environment.
    """

    name: str
    state_dim: int
    action_dim: int
    lengthscales: tuple[tuple[float, ...], ...]
    outputscales: tuple[float, ...]
    noise_std: float
    budget: int

    @property
    def input_dim(self) -> int:
        """p = dim(S) + dim(A)."""
        return self.state_dim + self.action_dim


def _from_registry(name: str) -> PaperSetting:
    system = SYSTEMS[name]
    hp = system.gp_hyperparams
    ds, da, budget = system.state_dim, system.action_dim, system.budget
    noise = hp["noise_std"]
    noise = float(noise if isinstance(noise, (int, float)) else max(noise))
    return PaperSetting(
        name, ds, da,
        tuple(tuple(float(v) for v in row) for row in hp["lengthscales"]),
        tuple(float(v) for v in hp["signal_std"]), noise, budget,
    )


PAPER_SETTINGS: dict[str, PaperSetting] = {name: _from_registry(name) for name in SYSTEMS}


def paper_kernels(setting: PaperSetting) -> list[gpytorch.kernels.ScaleKernel]:
    """The d per-output float64 gpytorch kernels k_l of a setting (variance alpha_l^2)."""
    return [make_ard_rbf_kernel(ls, a**2) for ls, a in zip(setting.lengthscales, setting.outputscales)]
