"""Stacked networks of S independent runs: one batched matmul per layer for all runs.

S runs that differ only in seeds or hyperparameters that do not change shapes (radius ρ, γ, ...)
hold their parameters stacked along a leading run dimension; an input [S, B, in] passes through
every run's own weights with one ``torch.baddbmm`` per layer. Gradients of run s only reach run
s's slice, and Adam / Polyak updates are elementwise, so S stacked runs do the arithmetic of S
separate runs (benchmarks/bench_stacked.py measures this against ``torch.vmap`` over
``torch.func.functional_call``, the tensordict-functional alternative).

The layers are built from the project's own per-run modules (``nn.Linear``, the
``nn.Sequential`` MLPs of :func:`torchrl_dr.modules.bcq.mlp`, torchrl's ``MLP``, the ensemble
layers of :class:`torchrl_dr.modules.bcq.TwinCritic`), so a stacked run starts from exactly
the initial weights a sequential run with the same seed would have.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

__all__ = ["StackedLinear", "StackedMLP", "stack_linears", "linears_of"]


class StackedLinear(nn.Module):
    """S independent affine maps: ``x [S, B, in] -> x @ W_s + b_s`` [S, B, out].

    Args:
        weight: stacked weights [S, in, out] (the transposes of ``nn.Linear.weight``).
        bias: stacked biases [S, out].
    """

    def __init__(self, weight: Tensor, bias: Tensor) -> None:
        super().__init__()
        if weight.ndim != 3 or bias.shape != (weight.shape[0], weight.shape[2]):
            raise ValueError(
                f"expected weight [S, in, out] and bias [S, out], got {tuple(weight.shape)} and {tuple(bias.shape)}"
            )
        self.weight = nn.Parameter(weight.detach().clone().contiguous())
        self.bias = nn.Parameter(bias.detach().clone()[:, None, :].contiguous())

    @property
    def num_runs(self) -> int:
        """S, the number of stacked maps."""
        return self.weight.shape[0]

    def forward(self, x: Tensor, detach: bool = False) -> Tensor:
        """Applies each map to its slice of ``x`` [S, B, in] (``detach``: without parameter gradients)."""
        w, b = (self.weight.detach(), self.bias.detach()) if detach else (self.weight, self.bias)
        return torch.baddbmm(b, x, w)


def linears_of(module: nn.Module) -> list[nn.Module]:
    """The affine layers of an MLP in forward order (``nn.Linear`` or ensemble layers with [n, in, out] weights)."""
    return [m for m in module.modules() if isinstance(m, nn.Linear) or (
        hasattr(m, "weight") and hasattr(m, "bias") and getattr(m, "weight").ndim == 3)]


def stack_linears(layers: Sequence[nn.Module]) -> StackedLinear:
    """One :class:`StackedLinear` from per-run layers of equal shape.

    An ``nn.Linear`` (or any layer with ``weight`` [out, in] and ``bias`` [out]) contributes one map; an ensemble layer with ``weight`` [n, in, out] and
    ``bias`` [n, 1, out] (e.g. :class:`~torchrl_dr.modules.bcq.TwinCritic`'s heads) contributes
    its n maps in order, so runs × heads become S·n stacked maps.

    Raises:
        ValueError: an empty list, a layer of another kind, or shapes that differ between runs.
    """
    if not layers:
        raise ValueError("need at least one layer to stack")
    ws, bs = [], []
    for layer in layers:
        weight = getattr(layer, "weight", None)
        if getattr(layer, "bias", None) is None or not isinstance(weight, torch.Tensor):
            raise ValueError(f"cannot stack a {type(layer).__name__}: expected a layer with weight and bias")
        if weight.ndim == 2:  # nn.Linear convention: weight [out, in], bias [out]
            ws.append(layer.weight.detach().T[None])
            bs.append(layer.bias.detach()[None])
        elif weight.ndim == 3:
            ws.append(layer.weight.detach())
            bs.append(layer.bias.detach().reshape(layer.weight.shape[0], -1))
        else:
            raise ValueError(f"cannot stack a {type(layer).__name__}: expected nn.Linear or an ensemble layer")
    if len({tuple(w.shape[1:]) for w in ws}) != 1:
        raise ValueError(f"layers differ in shape across runs: {sorted({tuple(w.shape[1:]) for w in ws})}")
    return StackedLinear(torch.cat(ws), torch.cat(bs))


class StackedMLP(nn.Module):
    """S stacked ReLU MLPs (no output activation), ``[S, B, in] -> [S, B, out]``.

    Args:
        layers: the stacked affine layers in forward order.
    """

    def __init__(self, layers: Sequence[StackedLinear]) -> None:
        super().__init__()
        if not layers:
            raise ValueError("a StackedMLP needs at least one layer")
        self.layers = nn.ModuleList(layers)

    @classmethod
    def from_modules(cls, modules: Sequence[nn.Module]) -> "StackedMLP":
        """Stacks per-run ReLU MLPs of identical architecture (their affine layers, in order).

        Args:
            modules: one MLP per run (``nn.Sequential`` of Linear/ReLU, torchrl ``MLP``, or an
                ensemble such as ``TwinCritic``, whose heads become consecutive stacked maps).

        Raises:
            ValueError: the runs have different numbers or shapes of layers.
        """
        per_run = [linears_of(m) for m in modules]
        depths = {len(p) for p in per_run}
        if len(depths) != 1 or 0 in depths:
            raise ValueError(f"the runs' MLPs have different depths or no affine layer: {sorted(depths)}")
        return cls([stack_linears([p[i] for p in per_run]) for i in range(depths.pop())])

    @property
    def num_runs(self) -> int:
        """Number of stacked MLPs."""
        return self.layers[0].num_runs

    def forward(self, x: Tensor, detach: bool = False) -> Tensor:
        """Runs every MLP on its slice [S, B, in]; ``detach``: no gradients to the parameters."""
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            x = layer(x, detach=detach)
            if i < last:
                x = torch.relu(x)
        return x

    def forward_with(self, params: Sequence[tuple[Tensor, Tensor]], x: Tensor) -> Tensor:
        """Same as :meth:`forward` with other parameters ``[(W [S, in, out], b [S, 1, out]), ...]``
        (e.g. the target networks' copies)."""
        last = len(params) - 1
        for i, (w, b) in enumerate(params):
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = torch.relu(x)
        return x

    def parameter_pairs(self) -> list[tuple[Tensor, Tensor]]:
        """[(weight, bias), ...] of the layers (live parameters)."""
        return [(layer.weight, layer.bias) for layer in self.layers]
