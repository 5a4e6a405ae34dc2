"""Running a policy on a device while its env lives on the CPU."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

__all__ = ["OnDevice", "on_device"]


class OnDevice(TensorDictModuleBase):
    """Wraps a TensorDict policy that lives on ``device`` for callers whose TensorDicts live elsewhere.

    The ``in_keys`` entries are copied to ``device``, the policy runs there, and its ``out_keys``
    entries are written back on the device of the first input entry (e.g. the CPU simulator's).

    Args:
        module: the policy (its parameters already on ``device``).
        device: where it runs.
        in_keys: what it reads (default ``observation``).
        out_keys: what it writes (default ``action``).
    """

    def __init__(self, module: nn.Module, device: str | torch.device, in_keys: Sequence[str] = ("observation",),
                 out_keys: Sequence[str] = ("action",)) -> None:
        super().__init__()
        self.module = module
        self.device = torch.device(device)
        self.in_keys = list(in_keys)
        self.out_keys = list(out_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Runs the policy on ``device`` and writes its outputs into ``tensordict``."""
        home = tensordict.get(self.in_keys[0]).device
        out = self.module(tensordict.select(*self.in_keys).to(self.device))
        for key in self.out_keys:
            tensordict.set(key, out.get(key).to(home))
        return tensordict


def on_device(module: nn.Module, device: str | torch.device) -> nn.Module:
    """``module`` itself on the CPU (nothing changes), else :class:`OnDevice` around it (reading the
    module's own ``in_keys`` when it has them)."""
    if torch.device(device).type == "cpu":
        return module
    return OnDevice(module, device, in_keys=list(getattr(module, "in_keys", ["observation"])))
