"""ML-II (type-II maximum likelihood) fitting of the GP hyperparameters with gpytorch.

Glossary: ℓ = ``lengthscales`` [do, di], α = ``signal_std`` [do] (gpytorch ``outputscale`` = α²),
√λ = ``noise_std`` [do] (gpytorch likelihood ``noise`` = λ). One independent exact GP per output
(a gpytorch batch of size do), zero prior mean, ARD RBF kernel, as in :mod:`torchrl_dr.models.gp`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from torchrl_dr.models.kernels import make_ard_rbf_kernel

if TYPE_CHECKING:
    import gpytorch

__all__ = ["fit_exact_gp_hyperparameters", "make_gpytorch_model"]


def make_gpytorch_model(
    x: torch.Tensor,
    y: torch.Tensor,
    lengthscales: torch.Tensor,
    signal_std: torch.Tensor,
    noise_std: torch.Tensor,
) -> tuple[gpytorch.models.ExactGP, gpytorch.likelihoods.GaussianLikelihood]:
    """Builds a batched gpytorch ``ExactGP`` (one batch member per output) with given hyperparameters.

    Args:
        x: normalised inputs [n, di].
        y: normalised targets [n, do].
        lengthscales: ℓ [do, di].
        signal_std: α [do].
        noise_std: √λ [do].

    Returns:
        ``(model, likelihood)`` in float64, in train mode.
    """
    import gpytorch

    do, di = lengthscales.shape
    batch = torch.Size([do])
    xb = x.to(torch.float64).unsqueeze(0).expand(do, -1, -1).contiguous()
    yb = y.to(torch.float64).mT.contiguous()

    class _BatchGP(gpytorch.models.ExactGP):
        def __init__(self, tx, ty, lik):
            super().__init__(tx, ty, lik)
            self.mean_module = gpytorch.means.ZeroMean(batch_shape=batch)
            self.covar_module = make_ard_rbf_kernel(lengthscales, signal_std.to(torch.float64) ** 2)

        def forward(self, inp):
            return gpytorch.distributions.MultivariateNormal(self.mean_module(inp), self.covar_module(inp))

    lik = gpytorch.likelihoods.GaussianLikelihood(
        batch_shape=batch, noise_constraint=gpytorch.constraints.GreaterThan(1e-10)
    ).double()
    model = _BatchGP(xb, yb, lik).double().to(xb.device)  # the data's device (the likelihood is a submodule)
    lik.noise = (noise_std.to(torch.float64) ** 2).clamp_min(2e-10).unsqueeze(-1)
    return model, lik


def fit_exact_gp_hyperparameters(
    x: torch.Tensor,
    y: torch.Tensor,
    lengthscales: torch.Tensor | None = None,
    signal_std: torch.Tensor | None = None,
    noise_std: torch.Tensor | float = 0.01,
    fix_noise: bool = True,
    iterations: int = 200,
    lr: float = 0.05,
) -> dict[str, torch.Tensor]:
    """Maximises the exact marginal likelihood over ℓ, α (and √λ) with Adam.

    Args:
        x: normalised inputs [n, di].
        y: normalised targets [n, do].
        lengthscales: initial ℓ [do, di] (default ones).
        signal_std: initial α [do] (default ones).
        noise_std: (initial) √λ, scalar or [do].
        fix_noise: keep √λ fixed.
        iterations: Adam steps (>= 1).
        lr: learning rate.

    Returns:
        dict ``lengthscales`` [do, di], ``signal_std`` [do], ``noise_std`` [do], ``mll`` (final
        marginal log-likelihood per point, summed over outputs), all float64.
    """
    import gpytorch

    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    if x.ndim != 2 or y.ndim != 2 or x.shape[0] != y.shape[0]:
        raise ValueError(f"expected x [n, di] and y [n, do], got {tuple(x.shape)} and {tuple(y.shape)}")
    if not (torch.isfinite(x).all() and torch.isfinite(y).all()):
        raise ValueError("x and y must be finite to fit hyperparameters")
    do, di = y.shape[1], x.shape[1]
    dev = x.device  # the fit runs where the data lives; the starting values must be there too
    for name, value in (("y", y), ("lengthscales", lengthscales), ("signal_std", signal_std), ("noise_std", noise_std)):
        if isinstance(value, torch.Tensor) and value.device != dev:
            raise ValueError(f"fit_exact_gp_hyperparameters: {name} is on {value.device}, x on {dev}; "
                             "expected every tensor on x's device")
    ls = torch.ones(do, di, dtype=torch.float64, device=dev) if lengthscales is None else lengthscales.to(torch.float64)
    alpha = torch.ones(do, dtype=torch.float64, device=dev) if signal_std is None else signal_std.to(torch.float64)
    noise = torch.as_tensor(noise_std, dtype=torch.float64, device=dev).flatten().expand(do).clone()
    model, lik = make_gpytorch_model(x, y, ls, alpha, noise)
    model.train()
    lik.train()
    if fix_noise:
        lik.raw_noise.requires_grad_(False)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=lr)
    mll = gpytorch.mlls.ExactMarginalLogLikelihood(lik, model)
    value = torch.tensor(float("nan"))
    with gpytorch.settings.max_cholesky_size(10**9):
        for _ in range(iterations):
            opt.zero_grad()
            out = model(*model.train_inputs)
            loss = -mll(out, model.train_targets).sum()
            loss.backward()
            opt.step()
            value = -loss.detach()
    return {
        "lengthscales": model.covar_module.base_kernel.lengthscale.detach().squeeze(-2).clone(),
        "signal_std": model.covar_module.outputscale.detach().sqrt().clone(),
        "noise_std": lik.noise.detach().squeeze(-1).sqrt().clone(),
        "mll": value,
    }
