"""Batched float64 linear algebra of the exact GP: blocked triangular solves and a jittered Cholesky.

Everything here works on batches of per-output matrices ``[b, n, n]`` (b = the GP's outputs).

* :func:`solve_lower` / :func:`solve_upper_t`: ``L^{-1} B`` and ``L^{-T} B`` by blocks, so that a
  factor held as a strided view into a larger buffer (the GP's capacity-sized ``_L``) is never
  copied whole.
* :func:`cholesky_with_jitter`: ``torch.linalg.cholesky_ex`` with per-member escalating *relative*
  jitter and a pivot floor, returning the jitter added.

Why not ``linear_operator.utils.cholesky.psd_safe_cholesky``: on a matrix whose factorisation
succeeds it returns the very same ``torch.linalg.cholesky_ex`` factor (bit for bit,
``tests/test_gp.py::test_cholesky_with_jitter_matches_psd_safe_cholesky_when_no_jitter_is_needed``),
but its escalation has other semantics: an *absolute* jitter (1e-8 in float64) shared by the whole
batch, added cumulatively in place, only where ``info > 0`` (no pivot floor), and the jitter added
is not returned (the GP stores it per output in its extra state). Switching would change the
factors, hence the saved artefacts, of near-singular kernel matrices, so the library function is
the reference in the tests, not the implementation.
"""

from __future__ import annotations

import warnings

import torch

__all__ = ["solve_lower", "solve_upper_t", "cholesky_with_jitter"]

#: default block size of the triangular solves.
BLOCK = 512


def _check_triangular_system(L: torch.Tensor, B: torch.Tensor) -> None:
    if L.ndim != 3 or L.shape[-1] != L.shape[-2]:
        raise ValueError(f"L must be a batch of square factors [b, n, n], got shape {tuple(L.shape)}")
    if B.ndim != 3 or B.shape[:2] != L.shape[:2]:
        raise ValueError(
            f"B must have shape [b, n, r] = [{L.shape[0]}, {L.shape[1]}, r] to match L, got {tuple(B.shape)}"
        )


def solve_lower(L: torch.Tensor, B: torch.Tensor, block: int | None = None) -> torch.Tensor:
    """Blocked forward substitution ``L^{-1} B`` that works on strided views of ``L``.

    ``torch.linalg.solve_triangular`` copies non-contiguous factors (an O(n²) copy per call); the
    blocked form only copies the diagonal blocks and does the rest with strided matrix products.

    Args:
        L: lower-triangular factors [b, n, n] (may be a view into a larger buffer).
        B: right-hand sides [b, n, r].
        block: block size (default 128 for a few right-hand sides, else 512).

    Returns:
        ``L^{-1} B`` [b, n, r].

    Raises:
        ValueError: ``L`` is not a batch of square matrices or ``B`` does not match it.
    """
    _check_triangular_system(L, B)
    n = L.shape[-1]
    block = block or (128 if B.shape[-1] <= 8 else BLOCK)
    X = torch.empty_like(B)
    for s in range(0, n, block):
        e = min(n, s + block)
        rhs = B[:, s:e]
        if s > 0:
            rhs = rhs - L[:, s:e, :s] @ X[:, :s]
        X[:, s:e] = torch.linalg.solve_triangular(L[:, s:e, s:e].contiguous(), rhs, upper=False)
    return X


def solve_upper_t(L: torch.Tensor, B: torch.Tensor, block: int = BLOCK) -> torch.Tensor:
    """Blocked backward substitution ``L^{-T} B`` (see :func:`solve_lower`).

    Args:
        L: lower-triangular factors [b, n, n].
        B: right-hand sides [b, n, r].
        block: block size.

    Returns:
        ``L^{-T} B`` [b, n, r].

    Raises:
        ValueError: ``L`` is not a batch of square matrices or ``B`` does not match it.
    """
    _check_triangular_system(L, B)
    n = L.shape[-1]
    X = torch.empty_like(B)
    starts = list(range(0, n, block))
    for s in reversed(starts):
        e = min(n, s + block)
        rhs = B[:, s:e]
        if e < n:
            rhs = rhs - L[:, e:n, s:e].mT @ X[:, e:n]
        X[:, s:e] = torch.linalg.solve_triangular(
            L[:, s:e, s:e].mT.contiguous(), rhs, upper=True
        )
    return X


def cholesky_with_jitter(
    A: torch.Tensor, max_rel_jitter: float = 1e-2, what: str = "kernel matrix", scale: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Cholesky factors of a batch of SPD matrices, escalating diagonal jitter on failure.

    Jitter starts at 1e-10 × mean(diag) and grows ×10 per try up to ``max_rel_jitter`` × mean(diag)
    for the batch members whose factorisation fails or has a pivot below 1e-7 × √max(diag); each
    escalation emits a ``RuntimeWarning``.

    Args:
        A: matrices [b, q, q].
        max_rel_jitter: largest jitter relative to the mean diagonal before giving up.
        what: name used in messages.
        scale: [b] reference magnitude of the jitter and pivots (default: mean / max of diag(A));
            a Schur complement passes the diagonal of the unreduced kernel block.

    Returns:
        ``(L, jitter)``: factors [b, q, q] of ``A + diag(jitter_b)`` and the jitter added [b].

    Raises:
        ValueError: if even the largest jitter does not make a matrix positive definite.
    """
    b, q, _ = A.shape
    jitter = torch.zeros(b, dtype=A.dtype, device=A.device)
    diag = A.diagonal(dim1=-2, dim2=-1)
    ref_max = diag.max(-1).values if scale is None else scale
    scale = (diag.mean(-1) if scale is None else scale).clamp_min(torch.finfo(A.dtype).tiny)
    rel = 0.0
    eye = torch.eye(q, dtype=A.dtype, device=A.device)
    while True:
        L, info = torch.linalg.cholesky_ex(A + jitter[:, None, None] * eye)
        piv = L.diagonal(dim1=-2, dim2=-1)
        ok = (info == 0) & (piv.min(-1).values > 1e-7 * ref_max.clamp_min(0).sqrt())
        if bool(ok.all()):
            return L, jitter
        rel = 1e-10 if rel == 0.0 else rel * 10.0
        if rel > max_rel_jitter:
            raise ValueError(
                f"{what} is not positive definite even with jitter {max_rel_jitter:g} x mean diagonal "
                f"(outputs {(~ok).nonzero().flatten().tolist()}); check for duplicated inputs with "
                "zero noise or non-finite hyperparameters"
            )
        jitter = torch.where(ok, jitter, rel * scale)
        warnings.warn(
            f"{what} is near-singular for outputs {(~ok).nonzero().flatten().tolist()}: "
            f"adding jitter {rel:g} x mean diagonal",
            RuntimeWarning,
            stacklevel=3,
        )
