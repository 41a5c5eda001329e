"""The optimiser's RK4 map as one compiled loop over a model's numba kernel.

Importing it loads (or compiles) the cached loop, so :mod:`.engine` imports it
only where it uses compiled kernels (:func:`~dlqg_cli.optimize.engine._compiled_kernels`).
"""

from __future__ import annotations

import numpy as np
from numba import njit, types

from ..jitcache import cache_option
from ..models.compiled import F_TYPE

_v, _m = types.float64[::1], types.float64[:, ::1]
_t3, _t4 = types.float64[:, :, ::1], types.float64[:, :, :, ::1]


def _here() -> None:
    """Names this file for :func:`~dlqg_cli.jitcache.cache_option`."""


@njit(types.void(F_TYPE, _v, _v, _t3, _v, types.float64, types.int64, _v, _v, _m, _m, _v, _v, _t3, _t4, _t4),
      cache=cache_option(_here), nogil=True)
def rk4_map(f, f_params, x0, Us, h, t0, s, w, c, Q, R, x_ref, u_ref, nodes, stages, slopes):
    """``B`` members of ``L`` RK4 steps: writes ``nodes`` (B, L+1, n), ``stages`` and ``slopes`` (4, B, L, n)
    with the operations of :func:`dlqg_cli.integrate.rk4_stages`, in its order.

    ``Us`` (B, L, m): each step's input; ``h`` (B,): step lengths. Step l starts at ``t0 + (l // s) s h + (l % s) h``,
    or with aperiodic weights ``w`` and offsets ``c`` (L,) is ``w_l h`` long from ``t0 + c_l h`` (empty ``w``:
    equidistant). A nonempty ``Q`` (q, q) with ``x0`` of q + 1 entries appends the running cost
    ``(x - x_ref)' Q (x - x_ref) + (u - u_ref)' R (u - u_ref)`` as a quadrature state.
    """
    B, L, m = Us.shape
    n = x0.shape[0]
    q = Q.shape[0] if Q.shape[0] > 0 else n
    y, yp, kp, u = np.empty(n), np.empty((1, q)), np.empty((1, q)), np.empty((1, m))  # state; f's x, slope, u
    weighted = w.shape[0] > 0
    for b in range(B):
        hb = h[b]
        y[:] = x0
        nodes[b, 0] = x0
        for l in range(L):
            u[0] = Us[b, l]
            if weighted:
                hl, t = hb * w[l], t0 + c[l] * hb
            else:
                hl, t = hb, t0 + (l // s) * (s * hb) + (l % s) * hb
            half, h6 = 0.5 * hl, hl / 6.0
            for st in range(4):
                ts = t if st == 0 else (t + half if st < 3 else t + hl)
                yp[0] = y[:q]
                f(yp, u, ts, f_params, kp)
                slopes[st, b, l, :q] = kp[0]
                if q < n:
                    cost = 0.0
                    for i in range(q):
                        acc = 0.0
                        for j in range(q):
                            acc += Q[i, j] * (y[j] - x_ref[j])
                        cost += (y[i] - x_ref[i]) * acc
                    for i in range(m):
                        acc = 0.0
                        for j in range(m):
                            acc += R[i, j] * (u[0, j] - u_ref[j])
                        cost += (u[0, i] - u_ref[i]) * acc
                    slopes[st, b, l, q] = cost
                stages[st, b, l] = y
                step = half if st < 2 else hl
                for i in range(n):
                    y[i] = nodes[b, l, i] + step * slopes[st, b, l, i]
            for i in range(n):
                nodes[b, l + 1, i] = nodes[b, l, i] + h6 * (
                    slopes[0, b, l, i] + 2.0 * (slopes[1, b, l, i] + slopes[2, b, l, i]) + slopes[3, b, l, i])
                y[i] = nodes[b, l + 1, i]
