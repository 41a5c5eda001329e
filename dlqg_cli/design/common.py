"""Helpers every part of the design stage shares: tolerances, safe solves, checks of definiteness and of the grid."""

from __future__ import annotations

import functools
from typing import Callable, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import lapack

from ..errors import NumericalError

_EPS = float(np.finfo(float).eps)

#: A symmetric matrix that has to be inverted (``Lambda_k``, the innovation
#: covariance, ``R0``) counts as not positive definite when its 2-norm
#: condition number exceeds this: a solve with it would keep fewer than about
#: two significant digits (``1 / (64 eps)`` is about 7e13).
MAX_COND: float = 1.0 / (64.0 * _EPS)

#: ``S_k`` and ``P_k`` count as positive semidefinite when their smallest
#: eigenvalue is at least ``-PSD_RTOL`` times their largest eigenvalue
#: magnitude: round-off in a well-posed Riccati recursion stays orders of
#: magnitude below this, a real loss of definiteness does not.
PSD_RTOL: float = 1e-9

#: Step doubling: the error of the fine RK4 result is ``|fine - coarse| / (2^4 - 1)`` in the
#: asymptotic regime, times this safety factor. The doubling sees the integration of the interval
#: ODEs only, not the O(h^4) error of the nominal the Jacobians were evaluated along (re-integrated
#: on the same grid, shared by both): on the IBM arm the plain ``/ 15`` was 0.77-0.92 of the true
#: error of the cost and 0.78-0.88 of the gains' at 5-80 substeps (against 1280), so 2 covers it.
DOUBLING_SAFETY: float = 2.0

#: The factor the fine-minus-coarse difference is multiplied by to estimate the fine result's error.
DOUBLING_FACTOR: float = DOUBLING_SAFETY / 15.0


# --------------------------------------------------------------------------- helpers
_F = TypeVar("_F", bound=Callable)


def _quiet(fn: _F) -> _F:
    """Run *fn* without numpy floating-point warnings.

    Every public routine checks its results for non-finite values and raises
    :class:`NumericalError` instead, so an overflow warning on stderr would
    only duplicate (and precede) that message.
    """

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
            return fn(*args, **kwargs)

    return wrapper  # type: ignore[return-value]


def _sym(X: NDArray) -> NDArray:
    """Symmetric part over the last two axes."""
    return 0.5 * (X + np.swapaxes(X, -1, -2))


def _readonly(*arrays: NDArray | None) -> None:
    for a in arrays:
        if a is not None:
            a.setflags(write=False)


def _cond(M: NDArray) -> float:
    """2-norm condition number, ``inf`` for a singular or non-finite matrix."""
    if not np.all(np.isfinite(M)):
        return float("inf")
    try:
        return float(np.linalg.cond(M))
    except np.linalg.LinAlgError:  # pragma: no cover - SVD failure
        return float("inf")


def _not_pd(where: str, what: str, k: int | None, M: NDArray) -> NumericalError:
    at = f" at k={k}" if k is not None else ""
    if not np.all(np.isfinite(M)):
        return NumericalError(f"{where}: {what}{at} has non-finite entries")
    # the eigenvalues say why; a condition number of a 1x1 matrix is always 1
    if M.size == 1:
        return NumericalError(f"{where}: {what}{at} is {float(M.ravel()[0]):.3g}, not positive")
    eig = np.linalg.eigvalsh(0.5 * (M + M.T))
    return NumericalError(
        f"{where}: {what}{at} is not positive definite (condition number {_cond(M):.1e}; eigenvalues from "
        f"{eig[0]:.3g} to {eig[-1]:.3g})"
    )


def _pd_solve(M: NDArray, b: NDArray) -> NDArray | None:
    """Solve ``M x = b`` for symmetric ``M`` by Cholesky (LAPACK ``dposv``).

    Returns ``None`` when the factorisation fails or its pivots reveal
    ``cond(M) > MAX_COND``: ``cond(M) >= (max l_ii / min l_ii)^2`` for
    ``M = l l'``, so a large pivot ratio proves ill-conditioning (the exact
    test is :func:`_first_ill`, run on the whole stack afterwards).
    ``dposv`` is called directly because the recursions call it once per
    sample on tiny matrices, where ``numpy.linalg``'s overhead dominates.
    """
    c, x, info = lapack.dposv(M, b, lower=1)
    if info != 0:
        return None
    d = np.diagonal(c).tolist()  # python floats: min/max on a list is far cheaper here
    dmin, dmax = min(d), max(d)
    if not (dmin > 0.0 and sum(d) < np.inf and (dmax / dmin) ** 2 <= MAX_COND):  # NaN fails
        return None
    return x


def _first_ill(stack: NDArray, order: NDArray) -> int | None:
    """First index in *order* whose symmetric matrix is not PD or has ``cond > MAX_COND``."""
    if stack.shape[0] == 0:
        return None
    sub = stack[order]
    finite = np.all(np.isfinite(sub), axis=(-1, -2))
    bad = ~finite
    if np.any(finite):
        lam = np.linalg.eigvalsh(np.where(finite[:, None, None], sub, 1.0 * np.eye(sub.shape[-1])))
        lo, hi = lam[:, 0], lam[:, -1]
        bad |= ~(lo > 0.0) | (hi > MAX_COND * np.where(lo > 0.0, lo, 1.0))
    idx = np.flatnonzero(bad)
    return int(order[idx[0]]) if idx.size else None


def _check_psd(where: str, name: str, stack: NDArray, backward: bool = False) -> None:
    """Raise unless every matrix of *stack* is PSD within :data:`PSD_RTOL`.

    The error names the first offending ``k`` in the order the recursion
    computed them (descending when *backward*).
    """
    pick = -1 if backward else 0
    if not np.all(np.isfinite(stack)):
        k = int(np.flatnonzero(~np.all(np.isfinite(stack), axis=(-1, -2)))[pick])
        raise NumericalError(f"{where}: {name} at k={k} has non-finite entries")
    lam = np.linalg.eigvalsh(_sym(stack))
    scale = np.max(np.abs(lam), axis=-1)
    bad = lam[:, 0] < -PSD_RTOL * scale
    if np.any(bad):
        k = int(np.flatnonzero(bad)[pick])
        raise NumericalError(
            f"{where}: {name} at k={k} is not positive semidefinite (smallest eigenvalue "
            f"{lam[k, 0]:.3e}, largest {lam[k, -1]:.3e}; tolerance {PSD_RTOL:g} relative)"
        )


def _per_interval(X: ArrayLike, N: int, shape: tuple[int, ...], name: str) -> NDArray:
    """A constant ``shape`` matrix broadcast to ``(N,) + shape``, or a stack checked to be so."""
    X = np.asarray(X, dtype=float)
    if X.shape == shape:
        return np.broadcast_to(X, (N,) + shape)
    if X.shape == (N,) + shape:
        return X
    raise ValueError(f"{name} must have shape {shape} or {(N,) + shape}, got {X.shape}")


def _square(X: ArrayLike, k: int, name: str) -> NDArray:
    X = np.asarray(X, dtype=float)
    if X.shape != (k, k):
        raise ValueError(f"{name} must have shape ({k}, {k}), got {X.shape}")
    return X


def _check_grid(
    t_samples: ArrayLike, t_grid: ArrayLike, A: ArrayLike, B: ArrayLike, substeps: int
) -> tuple[NDArray, NDArray, NDArray, int]:
    """Validate the per-interval half-step grid contract; return ``t, A, B, s``.

    ``t_grid`` must have shape ``(N, 2s+1)`` and equal
    ``t_k + (t_{k+1} - t_k) * j / (2s)`` to ``1e-9`` of the horizon (so its
    first and last columns are ``t_samples[:-1]`` and ``t_samples[1:]``);
    ``A`` must have shape ``(N, 2s+1, n, n)`` and ``B`` ``(N, 2s+1, n, m)``.
    """
    t = np.asarray(t_samples, dtype=float)
    tg = np.asarray(t_grid, dtype=float)
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    s = int(substeps)
    if s < 1 or s != substeps:
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"t_samples must have shape (N+1,) with N >= 1, got {t.shape}")
    if not np.all(np.diff(t) > 0):
        raise ValueError("t_samples must be strictly increasing")
    N = t.size - 1
    G = 2 * s + 1
    if tg.shape != (N, G):
        raise ValueError(
            f"t_grid must have shape ({N}, {G}) (one half-step grid per interval) for N={N}, "
            f"substeps={s}, got {tg.shape}"
        )
    atol = 1e-9 * (t[-1] - t[0])
    if not (np.allclose(tg[:, 0], t[:-1], rtol=0.0, atol=atol)
            and np.allclose(tg[:, -1], t[1:], rtol=0.0, atol=atol)):
        raise ValueError("t_grid[k, 0] and t_grid[k, -1] must match t_samples[k] and t_samples[k+1]")
    frac = np.arange(G) / (2 * s)
    if not np.allclose(tg, t[:-1, None] + np.diff(t)[:, None] * frac, rtol=0.0, atol=atol):
        raise ValueError(
            f"t_grid rows must be the half-step grids of their intervals (substeps={s} equal RK4 "
            "steps, midpoints in the odd columns)"
        )
    if A.ndim != 4 or A.shape[:2] != (N, G) or A.shape[2] != A.shape[3]:
        raise ValueError(f"A must have shape ({N}, {G}, n, n), got {A.shape}")
    if B.ndim != 4 or B.shape[:3] != (N, G, A.shape[2]):
        raise ValueError(f"B must have shape ({N}, {G}, {A.shape[2]}, m), got {B.shape}")
    for name, X in (("A", A), ("B", B)):
        if not np.all(np.isfinite(X)):
            raise NumericalError(f"design: the linearisation {name} has non-finite entries")
    return t, A, B, s



# Pade(13) scaling and squaring (Higham 2005), the algorithm of scipy.linalg.expm,
# vectorised over a stack of small matrices: scipy's loops over the stack in
# Python (about 100 us per 8x8 matrix), this runs a handful of batched products.
_PADE13 = (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
           129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
           40840800.0, 960960.0, 16380.0, 182.0, 1.0)
_THETA13 = 5.371920351148152
_EXPM_CHUNK = 1024


def expm_stack(M: NDArray) -> NDArray:
    """Matrix exponential of each matrix of a stack, shape (K, d, d), to round-off.

    Each matrix is scaled by its own power of two so that its 1-norm is at
    most ``theta_13``, exponentiated by the [13/13] Pade approximant and
    squared back.
    """
    M = np.asarray(M, dtype=float)
    if M.shape[0] > _EXPM_CHUNK:  # bounded temporaries (a dozen stack-sized arrays)
        return np.concatenate([expm_stack(M[i:i + _EXPM_CHUNK]) for i in range(0, M.shape[0], _EXPM_CHUNK)])
    if M.shape[0] == 0:
        return M.copy()
    norm = np.abs(M).sum(axis=-2).max(axis=-1)
    with np.errstate(divide="ignore"):
        sq = np.maximum(0, np.ceil(np.log2(np.where(norm > 0, norm, 1.0) / _THETA13))).astype(int)
    X = M / (2.0 ** sq)[:, None, None]
    b = _PADE13
    eye = np.eye(M.shape[-1])
    X2 = X @ X
    X4 = X2 @ X2
    X6 = X4 @ X2
    U = X @ (X6 @ (b[13] * X6 + b[11] * X4 + b[9] * X2) + b[7] * X6 + b[5] * X4 + b[3] * X2 + b[1] * eye)
    V = X6 @ (b[12] * X6 + b[10] * X4 + b[8] * X2) + b[6] * X6 + b[4] * X4 + b[2] * X2 + b[0] * eye
    R = np.linalg.solve(V - U, V + U)
    for i in range(int(sq.max(initial=0))):
        sel = sq > i
        R[sel] = R[sel] @ R[sel]
    return R
