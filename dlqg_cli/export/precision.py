"""The nominal case on which ``--precision float`` is judged.

The nominal case is the loop the design was made for: its own linear
sampled-data model (``Phi_k``, ``Gamma_k``, ``C_k`` of the artifact) with its
own noise (initial state ``N(xbar_0 - x0(t_0), Sigma0)``, process noise
``W_k``, measurement noise ``Theta``), run by the double-precision
controller. Its measurement records are then replayed into the double and
the float controller (:func:`~dlqg_cli.export.reference.float_deviation`):
what differs is the arithmetic only. With a hold law the records continue
for another ``N`` samples under the stationary law.
"""

from __future__ import annotations

import tomllib

import numpy as np
from numpy.typing import NDArray

from ..artifacts import Artifact
from ..errors import ArtifactError
from .reference import _rowsum
from .tables import ControllerTables

__all__ = ["nominal_measurements", "NOMINAL_RUNS", "NOMINAL_SEED"]

NOMINAL_RUNS = 64
NOMINAL_SEED = 0


def _factor(M: NDArray) -> NDArray:
    lam, V = np.linalg.eigh(0.5 * (M + M.T))
    return V * np.sqrt(np.clip(lam, 0.0, None))


def nominal_measurements(art: Artifact, tables: ControllerTables, runs: int = NOMINAL_RUNS,
                         seed: int = NOMINAL_SEED) -> NDArray:
    """Measurement records ``y`` of the design's own linear loop, shape (runs, K, p).

    ``K = N``, or ``2 N`` with a hold law (then ``hold/Wk`` is the process
    noise after ``t_N``).

    Raises
    ------
    ArtifactError
        The artifact lacks ``Wk`` or its config lacks ``[noise]``.
    """
    try:
        noise = tomllib.loads(art.config_toml).get("noise")
    except tomllib.TOMLDecodeError as exc:
        raise ArtifactError(art.path, f"its config_toml is not valid TOML ({exc})") from None
    if not noise or "Theta" not in noise or "Sigma0" not in noise:
        raise ArtifactError(art.path, "its config_toml has no [noise] Sigma0 and Theta (needed for the nominal case)")
    N, n, p = tables.N, tables.n, tables.p
    Wk = np.asarray(art["Wk"], dtype=float)
    Th = np.asarray(noise["Theta"], dtype=float)
    Th = Th if Th.ndim == 3 else np.broadcast_to(Th, (N, p, p))
    Sigma0 = np.asarray(noise["Sigma0"], dtype=float)
    if tables.timed:
        return _timed_measurements(tables, Wk, Th, Sigma0, runs, seed)
    K = N
    stages = [(tables.Phi[k], tables.Gamma[k], tables.C[k], Wk[k], Th[k], tables.u_nominal[k],
               tables.L[k], tables.A[k], tables.H[k]) for k in range(N)]
    if tables.hold is not None:
        h = tables.hold
        Wh = np.asarray(art["hold/Wk"], dtype=float)
        stages += [(h.Phi, h.Gamma, h.C, Wh, Th[-1], h.u_eq, h.L, h.A, h.H)] * N
        K = 2 * N
    rng = np.random.Generator(np.random.PCG64(seed))
    dx = tables.dxhat0 + rng.standard_normal((runs, n)) @ _factor(Sigma0).T
    xh = np.tile(tables.dxhat0, (runs, 1))
    lim = tables.u_limit
    y = np.empty((runs, K, p))
    for k, (Phi, G, C, W, Theta, u0, L, A, H) in enumerate(stages):
        y0 = tables.y_nominal[k] if k < N else tables.hold.y_eq
        du = -_rowsum(L, xh)
        if lim is not None:
            du = np.clip(u0 + du, -lim, lim) - u0
        dy = _rowsum(C, dx) + rng.standard_normal((runs, p)) @ _factor(Theta).T
        y[:, k] = y0 + dy
        xh = _rowsum(A, xh) + _rowsum(G, du) + _rowsum(H, dy)
        dx = _rowsum(Phi, dx) + _rowsum(G, du) + rng.standard_normal((runs, n)) @ _factor(W).T
        if k == N - 1 and tables.hold is not None:  # deviations from x_eq after t_N
            xh, dx = xh + tables.hold.estimate_shift, dx + tables.hold.estimate_shift
    return y


def _timed_measurements(tables: ControllerTables, Wk: NDArray, Th: NDArray, Sigma0: NDArray, runs: int,
                        seed: int) -> NDArray:
    """:func:`nominal_measurements` of a timed law (docs/mathematics.md 5.8): u_k from y_k (current), du_k-1 held."""
    N, n, m, p = tables.N, tables.n, tables.m, tables.p
    rng = np.random.Generator(np.random.PCG64(seed))
    dx = tables.dxhat0 + rng.standard_normal((runs, n)) @ _factor(Sigma0).T
    xh = np.tile(tables.dxhat0, (runs, 1))
    dup = np.zeros((runs, m))
    lim = tables.u_limit
    y = np.empty((runs, N, p))
    for k in range(N):
        dy = _rowsum(tables.C[k], dx) + rng.standard_normal((runs, p)) @ _factor(Th[k]).T
        y[:, k] = tables.y_nominal[k] + dy
        xu = xh + _rowsum(tables.K[k], dy - _rowsum(tables.C[k], xh)) if tables.current else xh
        du = -(_rowsum(tables.L[k], xu) + _rowsum(tables.Lu[k], dup))
        if lim is not None:
            u0 = tables.u_nominal[k]
            du = np.clip(u0 + du, -lim, lim) - u0
        xh = _rowsum(tables.A[k], xh) + _rowsum(tables.Gamma1[k], dup) + _rowsum(tables.Gamma2[k], du) \
            + _rowsum(tables.H[k], dy)
        dx = (_rowsum(tables.Phi[k], dx) + _rowsum(tables.Gamma1[k], dup) + _rowsum(tables.Gamma2[k], du)
              + rng.standard_normal((runs, n)) @ _factor(Wk[k]).T)
        dup = du
    return y
