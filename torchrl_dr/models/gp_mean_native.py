"""The GP posterior mean μ_n(x, l) = Σ_i w_li k_l(x, x_i) by one fused float64 C kernel.

``GPDynamicsModel(mean_kernel="native")`` takes its mean-only path (the learned env in ``mean``
mode) through :func:`native_posterior_mean` instead of the tiled torch path. Per kernel group (the
outputs sharing length-scales and signal std), query point and training point it computes the
exponent, the exponential and the contraction with w = (K + λI)⁻¹ y in registers, so no
[batch, n] kernel tile is written to memory, and it evaluates 2^y with a degree-10 polynomial
(≤ 5·10⁻¹⁶ relative) instead of libm-grade ``exp``: on the Reacher GP (n = 2000, 7 kernel
groups, batch 1024) its mean path is 2.3× faster than the tiled path at one thread and 4× at two
(``benchmarks/bench_model_env.py``), and it agrees with the direct float64 kernel to ~1e-11 of a
target std, as the tiled path does.

The kernel is C (``gp_mean_native.c``, shipped beside this module), compiled on first use with the
C compiler ``$CC`` (default ``cc``) into a cache directory (``$TORCHRL_DR_CACHE``, default
``~/.cache/torchrl_dr``) under the hash of its source and flags, and loaded with :mod:`ctypes`. It
parallelises over query rows with OpenMP on ``torch.get_num_threads()`` threads, in torch's own
OpenMP runtime (already loaded under the same soname). x86-64 CPUs with AVX2 and FMA take the
vectorised path (chosen at run time), every other CPU a scalar loop over libm's ``exp2``. Without
a working compiler :func:`load_native_mean` raises, naming the compiler and its error: nothing
falls back silently.
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import os
import shutil
import subprocess
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

import torch

__all__ = ["NativeMeanCache", "load_native_mean", "native_mean_cache", "native_posterior_mean", "native_mean_available"]

_SOURCE = Path(__file__).with_name("gp_mean_native.c")
_FLAGS = ("-O3", "-fPIC", "-shared", "-std=c11", "-fopenmp")
_SERIAL_FLAGS = _FLAGS[:-1]  # a compiler without OpenMP (Apple's clang): one thread per call
_I64, _PTR = ctypes.c_int64, ctypes.c_void_p
_LOCK = threading.Lock()
_LIB: dict[str, ctypes.CDLL] = {}
_PAD = -4096.0  # C of the padding points: 2^y is 0 there, and w is 0 too
_LOG2E = 1.0 / math.log(2.0)
_SERIAL_ENTRIES = 1 << 16  # below this many (query, training point, group) entries: one thread


def _cache_dir() -> Path:
    return Path(os.environ.get("TORCHRL_DR_CACHE") or Path.home() / ".cache" / "torchrl_dr")


def _compiler() -> str:
    return os.environ.get("CC") or "cc"


def load_native_mean() -> ctypes.CDLL:
    """The compiled mean kernel (compiled once per source, flags and compiler, then cached on disk).

    It is built with OpenMP (``-fopenmp``) where the compiler has it, else without (then one
    thread per call; ``gp_mean_openmp()`` says which).

    Returns:
        The loaded library, with ``gp_mean``, ``gp_mean_vectorized`` and ``gp_mean_openmp``.

    Raises:
        RuntimeError: the C compiler (``$CC``, default ``cc``) is missing or fails; the message
            names it and quotes its error.
    """
    cc = _compiler()
    with _LOCK:
        if cc in _LIB:
            return _LIB[cc]
        exe = shutil.which(cc)
        if exe is None:
            raise RuntimeError(f"mean_kernel='native' needs a C compiler: CC={cc!r} is not on PATH; "
                               "install one (gcc or clang) or use mean_kernel='tiled'")
        try:
            version = subprocess.run([exe, "--version"], capture_output=True, text=True, timeout=60).stdout
        except (OSError, subprocess.SubprocessError) as err:
            raise RuntimeError(f"mean_kernel='native': the C compiler CC={cc!r} does not run ({err})") from err
        source = _SOURCE.read_bytes()
        digest = hashlib.sha256(source + " ".join(_FLAGS).encode() + version.encode()).hexdigest()[:16]
        target = _cache_dir() / f"gp_mean_native-{digest}.so"
        if not target.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            errors = []
            for flags in (_FLAGS, _SERIAL_FLAGS):
                err = _compile(exe, flags, target)
                if err is None:
                    break
                errors.append(err)
            else:
                raise RuntimeError(f"mean_kernel='native': compiling {_SOURCE.name} failed:\n" + "\n".join(errors))
        lib = ctypes.CDLL(str(target))
        lib.gp_mean.restype = ctypes.c_int
        lib.gp_mean.argtypes = [_I64, _I64, _I64, _I64, _I64, _PTR, _PTR, _PTR, _PTR, _PTR, _PTR, _PTR, _PTR,
                                _PTR, _PTR, ctypes.c_int, ctypes.c_int]
        for name in ("gp_mean_vectorized", "gp_mean_openmp"):
            getattr(lib, name).restype = ctypes.c_int
            getattr(lib, name).argtypes = []
        _LIB[cc] = lib
        return lib


def _compile(exe: str, flags: tuple[str, ...], target: Path) -> str | None:
    """Compiles the kernel into ``target`` (atomically); returns None, or the failed command and its error."""
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=target.parent)
    os.close(fd)
    cmd = [exe, *flags, "-o", tmp, str(_SOURCE), "-lm"]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        if res.returncode != 0:
            return f"{' '.join(cmd)}:\n{res.stderr.strip()}"
        os.replace(tmp, target)  # atomic: processes that compile at once agree on the file
        return None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def native_mean_available() -> bool:
    """Whether :func:`load_native_mean` succeeds here (a working C compiler)."""
    try:
        load_native_mean()
    except RuntimeError:
        return False
    return True


@dataclass(frozen=True)
class NativeMeanCache:
    """The training-side operands of :func:`native_posterior_mean`, built once per data and hyperparameters.

    Attributes:
        inv_ls: 1 / ℓ_g per kernel group [G, di].
        a_t: log₂e · x_i / ℓ_g, transposed and padded [G, di, n_pad].
        c: log₂e · (log α_g² − ½‖x_i / ℓ_g‖²), padded with a value where 2^y is 0 [G, n_pad].
        w: (K_l + λI)⁻¹ y_l, rows in group order, padded with 0 [do, n_pad].
        gstart: the rows of ``w`` of group g are ``gstart[g] .. gstart[g + 1] - 1`` [G + 1] int64.
        col: the output column of each row of ``w`` [do] int64.
        cmin: min_i C_gi over every point, padding included [G] (the kernel's underflow bound).
        anorm: max_i ‖A_gi‖ [G].
    """

    inv_ls: torch.Tensor
    a_t: torch.Tensor
    c: torch.Tensor
    w: torch.Tensor
    gstart: torch.Tensor
    col: torch.Tensor
    cmin: torch.Tensor
    anorm: torch.Tensor


def native_mean_cache(x_train: torch.Tensor, lengthscales: torch.Tensor, signal_std: torch.Tensor,
                      weights: torch.Tensor, groups: list[list[int]]) -> NativeMeanCache:
    """:class:`NativeMeanCache` of a GP's data, hyperparameters and mean weights.

    Args:
        x_train: normalised training inputs [n, di] float64.
        lengthscales: ℓ_l [do, di].
        signal_std: α_l [do].
        weights: w_l = (K_l + λI)⁻¹ y_l [do, n].
        groups: the outputs of each kernel group (identical ℓ_l and α_l), e.g.
            ``GPDynamicsModel._mean_tiles()[1]``.

    Returns:
        The cache (CPU, float64, contiguous).
    """
    n, di = x_train.shape
    n_pad = -(-n // 8) * 8
    reps = [g[0] for g in groups]
    ls = lengthscales[reps].to(torch.float64)
    a = x_train.to(torch.float64)[None] / ls[:, None, :]  # [G, n, di]
    a_t = torch.zeros(len(groups), di, n_pad, dtype=torch.float64)
    a_t[:, :, :n] = _LOG2E * a.mT
    c = torch.full((len(groups), n_pad), _PAD, dtype=torch.float64)
    c[:, :n] = _LOG2E * ((2 * torch.log(signal_std[reps].to(torch.float64)))[:, None] - 0.5 * (a * a).sum(-1))
    order = [l for g in groups for l in g]
    w = torch.zeros(len(order), n_pad, dtype=torch.float64)
    w[:, :n] = weights[order]
    gstart = torch.tensor([0, *torch.tensor([len(g) for g in groups]).cumsum(0).tolist()], dtype=torch.int64)
    return NativeMeanCache(inv_ls=(1.0 / ls).contiguous(), a_t=a_t, c=c.contiguous(), w=w,
                           gstart=gstart, col=torch.tensor(order, dtype=torch.int64),
                           cmin=c.min(-1).values.contiguous(), anorm=a_t.norm(dim=1).max(-1).values.contiguous())


def native_posterior_mean(cache: NativeMeanCache, x: torch.Tensor, num_threads: int | None = None,
                          vectorize: bool = True) -> torch.Tensor:
    """μ_n(x, l) [b, do] from the fused C kernel (float64).

    Args:
        cache: :func:`native_mean_cache` of the GP.
        x: normalised query inputs [b, di], finite (the caller checks).
        num_threads: OpenMP threads (default ``torch.get_num_threads()``; one for small batches).
        vectorize: take the AVX2 path where the CPU has it (False: the portable scalar loop).

    Returns:
        The posterior mean [b, do] float64, on the CPU.

    Raises:
        ValueError: ``x`` is not [b, di] on the CPU.
        RuntimeError: the kernel cannot be built (see :func:`load_native_mean`).
    """
    di = cache.inv_ls.shape[1]
    if x.dim() != 2 or x.shape[1] != di:
        raise ValueError(f"x must be [b, {di}], got shape {tuple(x.shape)}")
    if x.device.type != "cpu":
        raise ValueError(f"mean_kernel='native' runs on the CPU, got x on {x.device}")
    lib = load_native_mean()
    xc = x.to(torch.float64).contiguous()
    bsz = xc.shape[0]
    dout = cache.w.shape[0]
    out = torch.empty(bsz, dout, dtype=torch.float64)
    if bsz == 0:
        return out
    n_pad, ngroups = cache.a_t.shape[2], cache.a_t.shape[0]
    threads = num_threads or torch.get_num_threads()
    if bsz * n_pad * ngroups < _SERIAL_ENTRIES:
        threads = 1
    rc = lib.gp_mean(bsz, n_pad, di, ngroups, dout, xc.data_ptr(), cache.inv_ls.data_ptr(), cache.a_t.data_ptr(),
                     cache.c.data_ptr(), cache.w.data_ptr(), cache.gstart.data_ptr(), cache.col.data_ptr(),
                     cache.cmin.data_ptr(), cache.anorm.data_ptr(), out.data_ptr(), max(1, int(threads)), int(bool(vectorize)))
    if rc != 0:
        raise ValueError(f"gp_mean refused its arguments (n_pad={n_pad}, di={di}, groups={ngroups}, "
                         f"threads={threads}): expected n_pad % 8 == 0, 0 < di <= 64, groups > 0")
    return out
