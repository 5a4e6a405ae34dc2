"""Safe, atomic checkpoint and artefact files, and argument checks shared by the long-running loops.

The long-running loops (MVR data collection, SAC, RFQI/FQI/BCQ training) save a dict with
``torch.save`` and resume from it; the pipeline stages save their artefacts (GP model, actor,
loss) the same way. Every such file holds only tensors and plain containers (dict, list, tuple,
int, float, str, bool, None): :func:`save_atomic` refuses anything else, and
:func:`load_tensors` reads files with ``torch.load(weights_only=True)``, so a planted pickle
payload (an object whose ``__reduce__`` would run code) is refused, never executed. TensorDicts
are stored as plain dicts with :func:`tensordict_to_plain` / :func:`tensordict_from_plain`.

Integrity: ``torch.load`` does not check the CRC of a zip record, so a flipped byte inside a
tensor loads silently. :func:`save_atomic` therefore records the file's size and sha256 in a
sidecar ``<file>.sha256`` and :func:`load_tensors` refuses a file that matches no record
(truncated or altered). The sidecar is rewritten around the rename so that a kill at any moment
leaves a file that matches it.

A missing, truncated, altered, foreign or unsafe file fails with a ``ValueError`` that names the
file and what was expected, never with a bare unpickling error or a ``KeyError`` half-way through
restoring state.
"""

from __future__ import annotations

import contextlib
import copy
import errno
import hashlib
import json
import os
import pickle
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import torch

__all__ = [
    "check_int_args",
    "check_plain",
    "check_state_dict",
    "file_digest",
    "load_checkpoint_dict",
    "load_tensors",
    "save_atomic",
    "tensors_to",
    "tensordict_from_plain",
    "tensordict_to_plain",
]

#: the container and scalar types a checkpoint may hold besides tensors (all allowed by
#: ``torch.load(weights_only=True)``).
_PLAIN_SCALARS = (type(None), bool, int, float, str, torch.dtype, torch.device, torch.Size)


def check_int_args(items: Iterable[tuple[str, Any, int]]) -> None:
    """Checks that every ``(name, value, low)`` has an int ``value >= low`` (bools rejected).

    Args:
        items: ``(argument name, value, smallest allowed value)`` triples.

    Raises:
        ValueError: naming the first argument that is not an int ``>= low``.
    """
    for name, value, low in items:
        if not isinstance(value, int) or isinstance(value, bool) or value < low:
            raise ValueError(f"{name} must be an int >= {low}, got {value!r}")


def check_plain(obj: Any, where: str = "state") -> None:
    """Checks that ``obj`` holds only tensors and plain containers (what ``weights_only`` loads).

    Args:
        obj: the object to be saved.
        where: its name, for the error message (nested entries are named ``where.key[i]``).

    Raises:
        TypeError: naming the first entry of another type (e.g. a TensorDict or a module).
    """
    if isinstance(obj, torch.Tensor):
        if type(obj) is not torch.Tensor and not isinstance(obj, torch.nn.Parameter):
            raise TypeError(f"{where} is a {type(obj).__name__}; only plain tensors can be saved (use .as_subclass(torch.Tensor))")
        return
    if isinstance(obj, _PLAIN_SCALARS):
        return
    if isinstance(obj, Mapping) and type(obj).__module__ in ("builtins", "collections"):
        for key, value in obj.items():
            if not isinstance(key, (str, int)):
                raise TypeError(f"{where} has a key {key!r} of type {type(key).__name__}; expected str or int keys")
            check_plain(value, f"{where}.{key}")
        return
    if type(obj) in (list, tuple):
        for i, value in enumerate(obj):
            check_plain(value, f"{where}[{i}]")
        return
    raise TypeError(
        f"{where} is a {type(obj).__module__}.{type(obj).__name__}; a checkpoint may hold only tensors, dicts, "
        "lists, tuples, int, float, str, bool and None (store TensorDicts with tensordict_to_plain)"
    )


def file_digest(path: str | os.PathLike, chunk: int = 1 << 22) -> dict[str, Any]:
    """``{"size": bytes, "sha256": hex}`` of a file (read in chunks; memmap files are not loaded)."""
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
            size += len(block)
    return {"size": size, "sha256": h.hexdigest()}


def _sidecar(path: Path) -> Path:
    return path.with_name(path.name + ".sha256")


def _write_json_atomic(path: Path, obj: Any) -> None:
    tmp = path.with_name(f"{path.name}.part{os.getpid()}")
    tmp.write_text(json.dumps(obj))
    os.replace(tmp, path)


def _accepted_digests(path: Path) -> list[dict[str, Any]] | None:
    """The digests the sidecar of ``path`` accepts (None: no sidecar)."""
    side = _sidecar(path)
    if not side.is_file():
        return None
    try:
        accepted = json.loads(side.read_text())["accepted"]
        if not all(isinstance(d, dict) and {"size", "sha256"} <= set(d) for d in accepted):
            raise ValueError("malformed digest entry")
        return accepted
    except (ValueError, KeyError, TypeError) as err:
        raise ValueError(f"integrity record {side} of {path} is unreadable ({err}); expected JSON "
                         '{"accepted": [{"size", "sha256"}]}') from None


def save_atomic(state: dict, path: str | os.PathLike) -> Path:
    """Writes ``state`` with ``torch.save`` to a temporary file and renames it onto ``path``.

    A crash mid-write therefore never leaves a truncated checkpoint at ``path``. ``state`` must
    hold only tensors and plain containers (checked first), so :func:`load_tensors` can read it
    with ``weights_only=True``. The size and sha256 of the file go to ``<path>.sha256``, which
    :func:`load_tensors` checks (a kill at any moment leaves a file that its record accepts).

    Args:
        state: the checkpoint dict (or any tensor / plain container).
        path: destination file (parent directories are created).

    Returns:
        The destination path.

    Raises:
        TypeError: ``state`` holds another type (see :func:`check_plain`).
        OSError: the write failed (a full or failing disk; torch.save's own write errors are
            reported as EIO); the message names ``path``, the partial temporary file is removed and
            ``path`` keeps the previous complete file (or stays absent).
    """
    check_plain(state, Path(path).name)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.tmp{os.getpid()}")
    try:
        _save_and_swap(state, path, tmp)
    except (OSError, RuntimeError) as err:
        # a full or failing disk: the partial temporary files go; ``path`` (and its record) are
        # the previous, complete file or absent, never the partial one
        for partial in (tmp, _sidecar(path).with_name(f"{_sidecar(path).name}.part{os.getpid()}")):
            with contextlib.suppress(OSError):
                partial.unlink()
        if isinstance(err, RuntimeError) and "write" not in str(err) and "unexpected pos" not in str(err):
            raise  # not a write failure of torch.save's zip writer
        code = err.errno if isinstance(err, OSError) and err.errno else errno.EIO
        reason = err.strerror if isinstance(err, OSError) and err.strerror else f"torch.save failed: {err}"
        raise OSError(code, f"{reason} while writing {path.name} (the file there, if any, is the previous complete "
                      "one)", str(path)) from err
    return path


def _save_and_swap(state: Any, path: Path, tmp: Path) -> None:
    """``torch.save`` into ``tmp``, then the record-guarded rename onto ``path`` (see :func:`save_atomic`)."""
    torch.save(state, tmp)
    new = file_digest(tmp)
    side = _sidecar(path)
    if path.is_file():
        # while the rename happens accept the current file (when it is intact) and the new one,
        # so a kill in between leaves a recorded file; afterwards the new one only
        current = file_digest(path)
        try:
            record = _accepted_digests(path)
        except ValueError:
            record = []  # an unreadable record vouches for nothing
        keep = [current] if record is None or current in record else []
        _write_json_atomic(side, {"accepted": [*keep, new]})
    else:
        _write_json_atomic(side, {"accepted": [new]})
    os.replace(tmp, path)
    _write_json_atomic(side, {"accepted": [new]})


def load_tensors(path: str | os.PathLike, what: str = "file") -> Any:
    """Reads a file written by ``torch.save`` that holds only tensors and plain containers.

    The file is read with ``torch.load(weights_only=True, map_location="cpu")``: a pickle that
    references any other global (a class, or a function such as ``os.system`` that a planted
    ``__reduce__`` payload calls) is refused before anything of it runs.

    Args:
        path: the file.
        what: what the file is, for error messages (e.g. ``"GP model artefact"``).

    Returns:
        The loaded object.

    Raises:
        ValueError: the file is missing, does not match its ``.sha256`` integrity record
            (truncated or altered), is refused as unsafe (it holds objects other than tensors and
            plain containers), or is unreadable (truncated or corrupt); the message names it.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{what} {path} does not exist")
    accepted = _accepted_digests(path)
    if accepted is not None:
        got = file_digest(path)
        if got not in accepted:
            want = accepted[-1]
            how = "truncated" if got["size"] < want["size"] else "altered"
            raise ValueError(
                f"{what} {path} is corrupt ({how}): {got['size']} bytes with sha256 {got['sha256'][:16]}..., but "
                f"{_sidecar(path).name} records {want['size']} bytes with sha256 {want['sha256'][:16]}...; "
                "delete it (and its .sha256) to recompute"
            )
    try:
        return torch.load(path, weights_only=True, map_location="cpu")
    except pickle.UnpicklingError as err:
        lines = [ln.strip() for ln in str(err).splitlines() if ln.strip()]
        globals_named = [ln for ln in lines if "GLOBAL" in ln]
        if globals_named:  # a pickle that references a class or function: never run it
            raise ValueError(
                f"{what} {path} was refused: it holds objects other than tensors and plain containers, which "
                f"torch.load(weights_only=True) does not unpickle (a planted or foreign file?): "
                f"{globals_named[0].split(' was not an allowed global')[0].split('. Please use')[0]}"
            ) from None
        detail = next((ln for ln in lines if "Unsupported" in ln), lines[-1] if lines else "")
        raise ValueError(
            f"{what} {path} could not be read (UnpicklingError: {detail}); expected a file written by torch.save "
            "(truncated or corrupt?)"
        ) from None
    except Exception as err:  # zip / unpickling errors of a truncated or foreign file
        raise ValueError(
            f"{what} {path} could not be read ({type(err).__name__}: {err}); expected a file written by torch.save "
            "(truncated or corrupt?)"
        ) from err


def tensors_to(obj: Any, device: str | torch.device) -> Any:
    """``obj`` with every tensor inside its dicts, lists and tuples moved to ``device``.

    What a device-free checkpoint or artefact is saved from (``tensors_to(state, "cpu")``) and
    what a loaded one is moved back with. Containers whose tensors are already on ``device`` are
    returned as they are (the same objects), so on the CPU nothing changes, not even the bytes
    ``torch.save`` writes; a changed mapping is a shallow copy of the original (an
    ``OrderedDict`` keeps its ``_metadata``).

    Args:
        obj: a tensor, or dicts / lists / tuples of tensors and plain values.
        device: the target device.

    Returns:
        The moved object (other values unchanged).
    """
    if isinstance(obj, torch.Tensor):
        return obj.to(device)
    if isinstance(obj, Mapping):
        moved = {k: tensors_to(v, device) for k, v in obj.items()}
        if all(moved[k] is v for k, v in obj.items()):
            return obj
        out = copy.copy(obj)
        for k, v in moved.items():
            out[k] = v
        return out
    if type(obj) in (list, tuple):
        items = [tensors_to(v, device) for v in obj]
        return obj if all(a is b for a, b in zip(items, obj)) else type(obj)(items)
    return obj


def tensordict_to_plain(td: Any) -> dict:
    """A TensorDict as a plain dict ``{"batch_size": [...], "data": nested dict of tensors}``."""
    return {"batch_size": list(td.batch_size), "data": td.to_dict()}


def tensordict_from_plain(blob: Any, what: str = "entry") -> Any:
    """Rebuilds the TensorDict stored by :func:`tensordict_to_plain` (a TensorDict is returned as is).

    Raises:
        ValueError: ``blob`` is not such a dict (naming ``what``).
    """
    from tensordict import TensorDict, TensorDictBase

    if isinstance(blob, TensorDictBase):  # checkpoints of earlier versions stored the TensorDict itself
        return blob
    if not (isinstance(blob, dict) and set(blob) == {"batch_size", "data"} and isinstance(blob["data"], dict)):
        got = sorted(blob) if isinstance(blob, dict) else type(blob).__name__
        raise ValueError(f"{what} holds {got}; expected a dict with 'batch_size' and 'data' (a stored TensorDict)")
    try:
        return TensorDict(blob["data"], batch_size=list(blob["batch_size"]))
    except Exception as err:
        raise ValueError(f"{what} could not be rebuilt as a TensorDict: {err}") from err


def check_state_dict(loaded: Any, module: torch.nn.Module, path: str | os.PathLike, what: str = "file") -> dict:
    """Checks a loaded state dict against ``module``'s: the same entries, each tensor of the same shape and dtype.

    ``load_state_dict`` casts a tensor of another dtype silently and names only the entry of a
    wrong shape; a file planted in a shared artefact directory is refused here, naming the file.

    Args:
        loaded: what :func:`load_tensors` read.
        module: the freshly built module the state is for (its tensors give the expected shapes).
        path: the file, for error messages.
        what: what the file is (e.g. ``"GP model artefact"``).

    Returns:
        ``loaded``.

    Raises:
        ValueError: ``loaded`` is not a dict, lacks or adds entries, or holds a tensor of another
            shape or dtype; naming the file and the entry.
    """
    if not isinstance(loaded, Mapping):
        raise ValueError(f"{what} {path} holds a {type(loaded).__name__}; expected a state dict")
    want = module.state_dict()
    missing, extra = sorted(set(want) - set(loaded)), sorted(set(loaded) - set(want))
    if missing or extra:
        raise ValueError(f"{what} {path} does not fit its module: missing entries {missing}, unexpected {extra}")
    for key, ref in want.items():
        got = loaded[key]
        if isinstance(ref, torch.Tensor):
            if not isinstance(got, torch.Tensor):
                raise ValueError(f"{what} {path}: entry {key!r} is a {type(got).__name__}; expected a tensor")
            if got.shape != ref.shape or got.dtype != ref.dtype:
                raise ValueError(f"{what} {path}: entry {key!r} has shape {list(got.shape)} and dtype {got.dtype}; "
                                 f"expected shape {list(ref.shape)} and dtype {ref.dtype}")
    return loaded


def load_checkpoint_dict(path: str | os.PathLike, required: Iterable[str], what: str = "checkpoint") -> dict:
    """Loads a checkpoint dict written by :func:`save_atomic` and checks its top-level keys.

    Args:
        path: the checkpoint file.
        required: keys the dict must hold.
        what: what the file is, for error messages (e.g. ``"MVR checkpoint"``).

    Returns:
        The loaded dict.

    Raises:
        ValueError: the file is missing, refused as unsafe (see :func:`load_tensors`), unreadable
            (truncated or corrupt), not a dict, or lacks one of the ``required`` keys.
    """
    path = Path(path)
    state = load_tensors(path, what)
    if not isinstance(state, dict):
        raise ValueError(f"{what} {path} holds a {type(state).__name__}, expected a dict")
    missing = [k for k in required if k not in state]
    if missing:
        raise ValueError(f"{what} {path} lacks the entries {missing}; it holds {sorted(state)}")
    return state
