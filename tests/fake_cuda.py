"""A fake CUDA device for CPU-only machines: checks *where* tensors live, not GPU numerics.

Inside :func:`fake_cuda` a tensor "on cuda" is a CPU tensor of the subclass :class:`FakeCudaTensor`,
whose ``device`` reads ``cuda:0``. A :class:`~torch.overrides.TorchFunctionMode` sees every torch
call and enforces what a real GPU enforces:

* factories with ``device="cuda"`` (``torch.zeros``, ``torch.as_tensor``, ``new_*``, ...),
  ``.to("cuda")``, ``.cuda()`` and ``nn.Module.to("cuda")`` make fake CUDA tensors (a module's
  parameters keep their identity, so an optimiser built before the move follows them); ``.cpu()`` /
  ``.to("cpu")`` make plain CPU copies; every other op on fake CUDA inputs returns fake CUDA
  outputs;
* an op mixing a fake CUDA tensor with a CPU tensor of one or more dimensions raises the error a
  GPU raises ("Expected all tensors to be on the same device"), except the cross-device copies a
  GPU allows (``copy_``, slice assignment, CPU index tensors);
* a random draw on CUDA with a CPU generator (or on the CPU with a CUDA one) raises;
* ``numpy()`` of a CUDA tensor raises, and so does ``torch.save`` of anything holding one: what
  the project saves must be device-free;
* ``torch.Generator(device="cuda")`` is a CPU generator tagged CUDA, and ``torch.cuda``'s
  availability, device count and RNG state answer as for one GPU.

The numbers are the CPU's, so a stage run under the harness must give the CPU run's results
exactly; what the harness adds is that a tensor left on (or moved to) the wrong device fails.
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Iterator
from typing import Any
from unittest import mock

import torch
from torch.overrides import TorchFunctionMode

__all__ = ["FakeCudaTensor", "fake_cuda", "is_fake_cuda", "CUDA"]

CUDA = torch.device("cuda", 0)
_CPU = torch.device("cpu")


class FakeCudaTensor(torch.Tensor):
    """A CPU tensor that says it lives on ``cuda:0`` (see the module docstring)."""

    __torch_function__ = torch._C._disabled_torch_function_impl

    @property
    def device(self) -> torch.device:  # type: ignore[override]
        return CUDA

    @property
    def is_cuda(self) -> bool:  # type: ignore[override]
        return True

    @property
    def is_cpu(self) -> bool:  # type: ignore[override]
        return False

    def __repr__(self, *args, **kwargs) -> str:  # noqa: D105
        with torch._C.DisableTorchFunction():
            return "fake-cuda " + torch.Tensor.__repr__(self.as_subclass(torch.Tensor))


_REAL_GENERATOR = torch.Generator


class _FakeCudaGenerator(_REAL_GENERATOR):
    """A CPU generator tagged ``cuda:0``."""

    @property
    def device(self) -> torch.device:  # type: ignore[override]
        return CUDA


def _generator(device: Any = "cpu") -> torch.Generator:
    dev = torch.device(device)
    if dev.type == "cuda":
        if dev.index not in (None, 0):
            raise RuntimeError(f"fake CUDA has one device, cuda:0; got {dev}")
        return _FakeCudaGenerator()
    return _REAL_GENERATOR(dev)


class _GeneratorMeta(type):
    """``torch.Generator`` under the harness: builds real or fake CUDA generators, and
    ``isinstance(g, torch.Generator)`` holds for both."""

    def __instancecheck__(cls, obj: Any) -> bool:
        return isinstance(obj, _REAL_GENERATOR)

    def __call__(cls, device: Any = "cpu") -> torch.Generator:
        return _generator(device)


class _PatchedGenerator(metaclass=_GeneratorMeta):
    pass


def is_fake_cuda(t: Any) -> bool:
    """Whether ``t`` is a tensor (or generator) on the fake CUDA device."""
    return isinstance(t, (FakeCudaTensor, _FakeCudaGenerator))


def _tensors(obj: Any) -> Iterator[torch.Tensor]:
    if isinstance(obj, torch.Tensor):
        yield obj
    elif isinstance(obj, (list, tuple)):
        for item in obj:
            yield from _tensors(item)
    elif isinstance(obj, dict):
        for item in obj.values():
            yield from _tensors(item)


def _generators(args: tuple, kwargs: dict) -> list[torch.Generator]:
    found = [a for a in args if isinstance(a, torch.Generator)]
    g = kwargs.get("generator")
    return found + ([g] if isinstance(g, torch.Generator) else [])


def _wrap(out: Any, inputs: tuple = ()) -> Any:
    if isinstance(out, FakeCudaTensor):
        return out
    if isinstance(out, torch.Tensor):
        if type(out) is not torch.Tensor and not isinstance(out, torch.nn.Parameter):
            return out  # another subclass: leave it
        return out.as_subclass(FakeCudaTensor)
    if isinstance(out, tuple):
        items = [_wrap(o) for o in out]
        if type(out) is tuple:
            return tuple(items)
        return type(out)(*items) if hasattr(out, "_fields") else type(out)(items)  # namedtuple / torch.return_types
    if isinstance(out, list):
        return [_wrap(o) for o in out]
    return out


def _retag(t: torch.Tensor, on_cuda: bool) -> None:
    """Moves the tensor object ``t`` itself between the devices (after ``t.data = ...``)."""
    if on_cuda and not isinstance(t, FakeCudaTensor):
        is_param = isinstance(t, torch.nn.Parameter)
        t.__class__ = FakeCudaTensor
        if is_param:
            t._is_param = True
    elif not on_cuda and isinstance(t, FakeCudaTensor):
        t.__class__ = torch.nn.Parameter if getattr(t, "_is_param", False) else torch.Tensor


def _unwrap_copy(t: torch.Tensor) -> torch.Tensor:
    """A plain CPU copy of a fake CUDA tensor (the device-to-host copy)."""
    with torch._C.DisableTorchFunction():
        return torch.Tensor.clone(t.as_subclass(torch.Tensor))


def _device_of(value: Any) -> torch.device | None:
    if value is None:
        return None
    if isinstance(value, torch.Tensor):
        return CUDA if isinstance(value, FakeCudaTensor) else value.device
    if isinstance(value, (str, int, torch.device)):
        dev = torch.device(value) if not isinstance(value, int) else torch.device("cuda", value)
        if dev.type == "cuda" and dev.index not in (None, 0):
            raise RuntimeError(f"fake CUDA has one device, cuda:0; got {dev}")
        return CUDA if dev.type == "cuda" else dev
    return None


def _parse_to(args: tuple, kwargs: dict) -> tuple[torch.device | None, dict]:
    """``Tensor.to(...)``'s target device (None: it stays) and its other arguments as keywords."""
    rest = args[1:]
    tensor_arg = next((a for a in rest if isinstance(a, torch.Tensor)), None)
    if tensor_arg is None and isinstance(kwargs.get("other"), torch.Tensor):
        tensor_arg = kwargs["other"]
    if tensor_arg is not None:
        target: torch.device | None = _device_of(tensor_arg)
        dtype, non_blocking = tensor_arg.dtype, bool(next((a for a in rest if isinstance(a, bool)), False))
        memory_format = kwargs.get("memory_format")
    else:
        device, dtype, non_blocking, memory_format = torch._C._nn._parse_to(
            *rest, **{k: v for k, v in kwargs.items() if k != "copy"})
        target = _device_of(device)
    keywords: dict[str, Any] = {"non_blocking": non_blocking, "copy": bool(kwargs.get("copy", False))}
    if dtype is not None:
        keywords["dtype"] = dtype
    if memory_format is not None:
        keywords["memory_format"] = memory_format
    return target, keywords


# ops a GPU runs across devices: copies, and the ones that read only the other tensor's shape
_COPY_OPS = {torch.Tensor.copy_, torch.Tensor.__setitem__, torch.Tensor.module_load, torch.Tensor.view_as,
             torch.Tensor.expand_as, torch.Tensor.reshape_as}
_INDEX_OPS = {torch.Tensor.__getitem__, torch.Tensor.__setitem__, torch.Tensor.index_select, torch.index_select}
_PASS_THROUGH = {"__get__", "__set__", "__delete__", "_has_compatible_shallow_copy_type", "is_set_to", "is_same_size"}
_TO_CPU = {torch.Tensor.cpu}
_TO_CUDA = {torch.Tensor.cuda}


class _FakeCudaMode(TorchFunctionMode):
    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = dict(kwargs or {})
        name = getattr(func, "__name__", str(func))
        if func is torch.Tensor.to:
            src = args[0]
            target, kw = _parse_to(args, kwargs)
            out = func(src, **kw)
            if target is None:
                return _wrap(out) if isinstance(src, FakeCudaTensor) else out
            if target.type == "cuda":
                if isinstance(src, FakeCudaTensor):
                    return _wrap(out)
                return _wrap(out.clone() if out is src else out)
            if isinstance(src, FakeCudaTensor):
                return _unwrap_copy(out) if out is src else out.as_subclass(torch.Tensor)
            return out
        if func is torch.Tensor.__deepcopy__ and isinstance(args[0], FakeCudaTensor):
            src, memo = args[0], args[1]
            if id(src) in memo:
                return memo[id(src)]
            with torch.no_grad():
                new = src.as_subclass(torch.Tensor).clone().as_subclass(FakeCudaTensor)
            new.requires_grad_(src.requires_grad)
            new.__dict__ = copy.deepcopy(src.__dict__, memo)  # _is_param of a parameter among them
            memo[id(src)] = new
            return new
        if func in _TO_CPU:
            src = args[0]
            return _unwrap_copy(src) if isinstance(src, FakeCudaTensor) else func(*args, **kwargs)
        if func in _TO_CUDA:
            src = args[0]
            return src if isinstance(src, FakeCudaTensor) else _wrap(src.clone())
        if func in (torch.Tensor.numpy, torch.Tensor.__array__):
            if isinstance(args[0], FakeCudaTensor):
                raise TypeError("can't convert cuda:0 device type tensor to numpy. Use Tensor.cpu() to copy the "
                                "tensor to host memory first.")
            return func(*args, **kwargs)
        if name == "__set__" and getattr(getattr(func, "__self__", None), "__name__", None) == "data":
            target, value = args[0], args[1]
            func(*args, **kwargs)
            _retag(target, isinstance(value, FakeCudaTensor))  # t.data = x moves t to x's device
            return None
        if name in _PASS_THROUGH:  # attribute access, type checks: no computation
            out = func(*args, **kwargs)
            if name == "__get__" and args and isinstance(args[0], FakeCudaTensor):
                return _wrap(out)  # .grad, .data, .mT, ... of a CUDA tensor live on CUDA
            return out
        tensors = list(_tensors(args)) + list(_tensors(kwargs))
        if any(torch._C._functorch.is_functorch_wrapped_tensor(t) for t in tensors):
            return func(*args, **kwargs)  # inside vmap: the patched vmap tags what comes out
        fake = [t for t in tensors if isinstance(t, FakeCudaTensor)]
        gens = _generators(args, kwargs)
        if "device" in kwargs:  # a factory / conversion: the output goes where it says
            target = _device_of(kwargs["device"])
            if target is not None and target.type == "cuda":
                for g in gens:
                    if not isinstance(g, _FakeCudaGenerator):
                        raise RuntimeError("Expected a 'cuda' device type for generator but found 'cpu'")
                kwargs["device"] = _CPU
                out = func(*args, **kwargs)
                if any(out is t for t in tensors if not isinstance(t, FakeCudaTensor)):
                    out = out.clone()
                return _wrap(out)
            if target is not None:
                for g in gens:
                    if isinstance(g, _FakeCudaGenerator):
                        raise RuntimeError(f"Expected a '{target.type}' device type for generator but found 'cuda'")
                out = func(*args, **kwargs)
                if isinstance(out, FakeCudaTensor):
                    return _unwrap_copy(out)
                if isinstance(out, torch.Tensor) and any(out is t for t in fake):
                    return _unwrap_copy(out)
                return out
        if not fake:
            for g in gens:
                if isinstance(g, _FakeCudaGenerator):
                    raise RuntimeError("Expected a 'cpu' device type for generator but found 'cuda'")
            return func(*args, **kwargs)
        for g in gens:
            if not isinstance(g, _FakeCudaGenerator):
                raise RuntimeError("Expected a 'cuda' device type for generator but found 'cpu'")
        if func not in _COPY_OPS:
            plain = [t for t in tensors if not isinstance(t, FakeCudaTensor) and t.dim() > 0
                     and t.device.type == "cpu"]
            if func in _INDEX_OPS:  # CPU index tensors are allowed
                plain = [t for t in plain if t.dtype not in (torch.long, torch.int, torch.bool)]
            if plain:
                raise RuntimeError(f"Expected all tensors to be on the same device, but found at least two devices, "
                                   f"cuda:0 and cpu! (fake CUDA: {name} got CPU tensors of shapes "
                                   f"{[tuple(t.shape) for t in plain]})")
        out = func(*args, **kwargs)
        if func is torch.Tensor.__setitem__:
            return out
        return _wrap(out)


def _leaves(obj: Any) -> list[torch.Tensor]:
    if hasattr(obj, "items") and hasattr(obj, "batch_size"):  # a TensorDict
        return list(obj.values(include_nested=True, leaves_only=True))
    if isinstance(obj, (list, tuple)):
        return [t for item in obj for t in _leaves(item)]
    return [obj] if isinstance(obj, torch.Tensor) else []


def _tag(obj: Any) -> Any:
    if hasattr(obj, "items") and hasattr(obj, "batch_size"):
        return obj.apply(_wrap)
    if isinstance(obj, (list, tuple)):
        return type(obj)(_tag(o) for o in obj)
    return _wrap(obj)


_REAL_VMAP = torch.vmap


def _vmap(func, *vargs, **vkwargs):
    """``torch.vmap`` whose outputs are CUDA tensors when its inputs are (vmap unwraps subclasses)."""
    mapped = _REAL_VMAP(func, *vargs, **vkwargs)

    def run(*args, **kwargs):
        out = mapped(*args, **kwargs)
        leaves = _leaves(list(args)) + _leaves(list(kwargs.values()))
        if any(isinstance(t, FakeCudaTensor) for t in leaves):
            return _tag(out)
        return out

    return run


def _check_save(obj: Any, *args, **kwargs):
    on_cuda = _find_fake(obj)
    if on_cuda:
        raise RuntimeError(f"fake CUDA: torch.save of CUDA tensors ({on_cuda[:5]}): artefacts must be device-free")
    return _REAL_SAVE(obj, *args, **kwargs)


def _find_fake(obj: Any, where: str = "obj", seen: set | None = None) -> list[str]:
    seen = set() if seen is None else seen
    if id(obj) in seen:
        return []
    seen.add(id(obj))
    if isinstance(obj, FakeCudaTensor):
        return [where]
    if isinstance(obj, dict):
        return [p for k, v in obj.items() for p in _find_fake(v, f"{where}[{k!r}]", seen)]
    if isinstance(obj, (list, tuple)):
        return [p for i, v in enumerate(obj) for p in _find_fake(v, f"{where}[{i}]", seen)]
    if hasattr(obj, "_tensordict") or type(obj).__name__.endswith("TensorDict"):
        try:
            return [p for k, v in obj.items(include_nested=True, leaves_only=True)
                    for p in _find_fake(v, f"{where}[{k!r}]", seen)]
        except Exception:  # noqa: BLE001
            return []
    return []


_REAL_SAVE = torch.save
_RNG: dict[str, torch.Tensor] = {}


def _get_rng_state(device: Any = "cuda") -> torch.Tensor:
    return _RNG.get("state", torch.get_rng_state()).clone()


def _set_rng_state(state: torch.Tensor, device: Any = "cuda") -> None:
    _RNG["state"] = state.clone()


@contextlib.contextmanager
def fake_cuda() -> Iterator[None]:
    """Runs the block with a fake ``cuda:0`` (see the module docstring)."""
    patches = [
        mock.patch("torch.cuda.is_available", return_value=True),
        mock.patch("torch.cuda.device_count", return_value=1),
        mock.patch("torch.cuda.current_device", return_value=0),
        mock.patch("torch.cuda.get_device_name", return_value="fake CUDA (the CPU)"),
        mock.patch("torch.cuda.synchronize", lambda *a, **k: None),
        mock.patch("torch.cuda.is_current_stream_capturing", return_value=False),
        mock.patch("torch.cuda.get_rng_state", _get_rng_state),
        mock.patch("torch.cuda.set_rng_state", _set_rng_state),
        mock.patch("torch.cuda.manual_seed", lambda seed: None),
        mock.patch("torch.cuda.manual_seed_all", lambda seed: None),
        mock.patch("torch.Generator", _PatchedGenerator),
        mock.patch("torch.save", _check_save),
        mock.patch("torch.vmap", _vmap),
        mock.patch("torchrl.objectives.utils.vmap", _vmap),
    ]
    swap = torch.__future__.get_swap_module_params_on_conversion()
    with contextlib.ExitStack() as stack:
        for p in patches:
            stack.enter_context(p)
        torch.__future__.set_swap_module_params_on_conversion(True)  # parameters keep their identity
        try:
            with _FakeCudaMode():
                yield
        finally:
            torch.__future__.set_swap_module_params_on_conversion(swap)
