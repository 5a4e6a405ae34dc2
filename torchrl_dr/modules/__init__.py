"""Network building blocks beyond the losses' own: stacked networks of S independent runs."""

from torchrl_dr.modules.batched import BatchedLinear, BatchedMLP, linears_of, stack_linears

__all__ = ["BatchedLinear", "BatchedMLP", "linears_of", "stack_linears"]
