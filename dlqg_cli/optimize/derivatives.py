"""Exact derivatives of the discrete RK4 map.

The Jacobians of one RK4 step with
respect to its start state, its held input and its step length ``h`` are
assembled from ``model.dfdx`` and ``model.dfdu`` evaluated at the four RK4
stage points (forward differentiation of the discrete scheme itself, not of
the ODE), so the gradients are those of the computed map to round-off.
``t_f`` enters only through ``h = t_f / (N s)``. Sensitivities are
propagated for all inputs at once, interval by interval (the sensitivity of
x_{j+1} to u_k exists only for j >= k), vectorised over intervals.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .trajectory import _mv

_STAGE_C = (0.0, 0.5, 0.5, 1.0)  # stage time offsets in units of h


class _RK4Derivatives:
    """The step maps and sensitivities of :class:`~dlqg_cli.optimize.engine._Engine`'s RK4 map.

    Needs the engine's ``model``, ``n``, ``m``, ``s``, ``t0``, ``time_invariant``,
    ``stats`` and ``_step_time``."""

    def _stage_jacobians(self, st: NDArray, Us: NDArray, h: NDArray, want_u: bool):
        """dfdx (4,B,L,n,n), dfdu (4,B,L,n,m) at the stage points, and for a
        time-varying model df/dt (4,B,L,n) by central differences."""
        model = self.model
        Ub = np.broadcast_to(Us, st.shape[:-1] + (self.m,))
        if self.time_invariant:
            J = np.asarray(model.dfdx(st, Ub, self.t0))
            Ju = np.asarray(model.dfdu(st, Ub, self.t0)) if want_u else None
            return J, Ju, None
        _, B, L, n = st.shape
        wc = self.step_weights(L)
        J = np.empty(st.shape + (n,))
        Ju = np.empty(st.shape + (self.m,)) if want_u else None
        ft = np.empty(st.shape) if want_u else None
        for b in range(B):
            hh = float(h[b])
            for l in range(L):
                t = self._step_time(hh, l, wc)
                hl = hh if wc is None else hh * wc[0][l]
                u = Us[b, l]
                for i, c in enumerate(_STAGE_C):
                    ti = t + c * hl
                    x = st[i, b, l]
                    J[i, b, l] = model.dfdx(x, u, ti)
                    if want_u:
                        Ju[i, b, l] = model.dfdu(x, u, ti)
                        dt = 1e-6 * max(1.0, abs(ti))
                        ft[i, b, l] = (np.asarray(model.f(x, u, ti + dt))
                                       - np.asarray(model.f(x, u, ti - dt))) / (2.0 * dt)
        return J, Ju, ft

    def _step_maps(self, st, ks, Us, h, want_u: bool):
        """Jacobians of every RK4 step: A (B,L,n,n) [, Bu (B,L,n,m), c (B,L,n) = d/dh]."""
        J, Ju, ft = self._stage_jacobians(st, Us, h, want_u)
        # step l is w_l h long from t0 + C_l h (d/dh through both); w = 1 (h * 1.0 is h): bit for bit
        w, C = self.step_weights(st.shape[2]) or (np.ones(st.shape[2]), np.arange(st.shape[2], dtype=float))
        h3 = h[:, None, None, None] * w[None, :, None, None]
        J1, J2, J3, J4 = J[0], J[1], J[2], J[3]
        K2 = J2 + (0.5 * h3) * (J2 @ J1)
        K3 = J3 + (0.5 * h3) * (J3 @ K2)
        K4 = J4 + h3 * (J4 @ K3)
        A = (h3 / 6.0) * (J1 + 2.0 * (K2 + K3) + K4)
        A += np.eye(self.n)
        if not want_u:
            return A, None, None
        B1, B2, B3, B4 = Ju[0], Ju[1], Ju[2], Ju[3]
        L2 = B2 + (0.5 * h3) * (J2 @ B1)
        L3 = B3 + (0.5 * h3) * (J3 @ L2)
        L4 = B4 + h3 * (J4 @ L3)
        Bu = (h3 / 6.0) * (B1 + 2.0 * (L2 + L3) + L4)
        # d(step)/dh: stage i is f(y + c_i h k_{i-1}) (at time t0 + (l + c_i) h)
        w2 = w[None, :, None]
        h2 = h[:, None, None] * w2
        k1, k2, k3, k4 = w2 * ks[0], w2 * ks[1], w2 * ks[2], w2 * ks[3]  # dH/dh = w: the slopes' share scales
        if ft is None:
            d2 = _mv(J2, 0.5 * k1)
            d3 = _mv(J3, 0.5 * k2 + (0.5 * h2) * d2)
            d4 = _mv(J4, k3 + h2 * d3)
            dsum = 2.0 * (d2 + d3) + d4
        else:
            g = [ft[i] * (C + c * w)[None, :, None] for i, c in enumerate(_STAGE_C)]  # at t0 + (C_l + c_i w_l) h
            d1 = g[0]
            d2 = _mv(J2, 0.5 * k1 + (0.5 * h2) * d1) + g[1]
            d3 = _mv(J3, 0.5 * k2 + (0.5 * h2) * d2) + g[2]
            d4 = _mv(J4, k3 + h2 * d3) + g[3]
            dsum = d1 + 2.0 * (d2 + d3) + d4
        c = (k1 + 2.0 * (k2 + k3) + k4) / 6.0 + (h2 / 6.0) * dsum
        return A, Bu, c

    def sensitivities(self, st, ks, U, h, nodes: bool):
        """Sensitivities to w = (U.ravel(), h) for a batch.

        Returns S_end (B,n,W) of the final state and, if ``nodes``,
        S_nodes (B,L+1,n,W) (else None).

        Without ``nodes`` only the final state's sensitivities are formed, by
        one backward (adjoint) sweep through the interval maps: O(N n^2 m)
        time and O(N n m) memory, where the sensitivities of every sampling
        instant (needed for state bounds at every node) are O(N^2 n m) of
        both (256 MB per evaluation for the robot at N = 2000)."""
        B, N, m = U.shape
        n, s = self.n, self.s
        Us = np.repeat(U, s, axis=1)
        A, Bu, c = self._step_maps(st, ks, Us, h, want_u=True)
        A = A.reshape(B, N, s, n, n)
        Bu = Bu.reshape(B, N, s, n, m)
        c = c.reshape(B, N, s, n)
        PA = np.empty_like(A)
        PB = np.empty_like(Bu)
        Pc = np.empty_like(c)
        PA[:, :, 0], PB[:, :, 0], Pc[:, :, 0] = A[:, :, 0], Bu[:, :, 0], c[:, :, 0]
        for j in range(1, s):
            Aj = A[:, :, j]
            PA[:, :, j] = Aj @ PA[:, :, j - 1]
            PB[:, :, j] = Aj @ PB[:, :, j - 1] + Bu[:, :, j]
            Pc[:, :, j] = _mv(Aj, Pc[:, :, j - 1]) + c[:, :, j]
        Ak, Bk, ck = PA[:, :, -1], PB[:, :, -1], Pc[:, :, -1]
        W = N * m + 1
        self.stats["jacobians"] += B
        if not nodes:
            # Phi_k = d x_N / d x_{k+1}: x_N depends on u_k through Phi_k B_k, on h through sum Phi_k c_k
            S_end = np.empty((B, n, W))
            Phi = np.broadcast_to(np.eye(n), (B, n, n)).copy()
            dh = np.zeros((B, n))
            for k in range(N - 1, -1, -1):
                S_end[:, :, k * m:(k + 1) * m] = Phi @ Bk[:, k]
                dh += _mv(Phi, ck[:, k])
                Phi = Phi @ Ak[:, k]
            S_end[:, :, -1] = dh
            return S_end, None
        S = np.zeros((B, N + 1, n, W))
        for k in range(N):
            cols = k * m
            if cols:
                S[:, k + 1, :, :cols] = Ak[:, k] @ S[:, k, :, :cols]
            S[:, k + 1, :, cols : cols + m] = Bk[:, k]
            S[:, k + 1, :, -1] = _mv(Ak[:, k], S[:, k, :, -1]) + ck[:, k]
        inner = PA @ S[:, :N, None]  # (B,N,s,n,W)
        for k in range(N):
            inner[:, k, :, :, k * m : (k + 1) * m] += PB[:, k]
        inner[..., -1] += Pc
        S_nodes = np.concatenate([S[:, :1], inner.reshape(B, N * s, n, W)], axis=1)
        return S[:, -1], S_nodes

