"""The compiled engine: one numba loop per block of 64 runs, the runs advancing together.

It needs a model with compiled kernels (:mod:`dlqg_cli.models.compiled`) and
the built-in compensator. It draws the same random numbers as the numpy
engine (numba's ``Generator.standard_normal`` is numpy's algorithm on the
same bit generator, :meth:`~.plan.Plan.generator`: tested equal; 6x faster
than numpy's own fill, measured) and does the same arithmetic per run, so the per-run results agree with the numpy
engine to round-off (1e-10 is tested; the sums differ in order only). It
releases the GIL: threads run chunks on several cores.

Importing this module imports numba and loads (or, after a change, compiles)
the cached loop: about 0.4 s, or some seconds the first time.
"""

from __future__ import annotations

import numpy as np
import numba
from numba import njit, types

from ..jitcache import cache_option
from ..models.compiled import F_TYPE, G_TYPE, ModelKernels, rk4_step_kernel
from .numpy_engine import plan_meta
from .plan import BLOCK_SIZE, Plan
from .result import BlockResults

__all__ = ["run_chunk"]

_i8, _b1 = types.int64, types.boolean
_GEN = numba.typeof(np.random.default_rng(0))
_v, _m, _t3 = types.float64[::1], types.float64[:, ::1], types.float64[:, :, ::1]
_SIG = types.void(
    F_TYPE, G_TYPE, _v, _v,  # f, g, f_params, g_params
    _GEN,  # the block's generator (numba draws the same numbers as numpy, 6x faster)
    _i8,  # first run of the block
    _v, _i8, _i8, _b1,  # t_samples, substeps, noise_substeps, held
    _t3, _m, _v, _v,  # noise factors (S, n, n), Sigma0 factor, x0 mean, dxhat0
    _m, _m, _m, _v, _m, _m, _m,  # u0 (N, m), y0 (N, p), x nominal (S+1, n), sqrt_w, Q factor, R0, F0
    _t3, _t3, _t3, _t3, _t3,  # L, Phi - H C, Gamma, H, Theta factors
    _v, _b1, _i8, _i8,  # u limit (inf: none), open loop, kept runs, stored runs
    _v, _m, _m, _m, _m, _m,  # cost, final error, max deviation, peak input; this block's node and sample sums
    _t3, _t3, _t3, _t3, types.int64[::1], _b1[::1],  # stored x, u, y, xhat; diverged at sample; left out
    _t3, _t3, _t3,  # work arrays (15, B, n), (5, B, m), (3, B, p)
    _i8, types.float64, _v,  # the shift: sample k0 (-1: none), sqrt of its trapezoid weight after t_k0, the shift
    _b1, _b1, types.float64, types.int64[::1], _v,  # timed, current, delay, switch step and offset per interval
    _t3, _t3, _t3, _t3,  # Lu (N, m, m), Gamma1 (N, n, m), K (N, n, p), C (N, p, n)
)


# The helpers are inlined into the loop (numba's inline="always"): called as functions,
# their array arguments cost more than their arithmetic (measured: the noise matvec
# alone took 30 us of a 75 us run).
@njit(inline="always")
def _draw_matvec(M, gen, z, out, r):
    """out[r] = M z with z (M.shape[1],) freshly drawn normals, summed in increasing column order."""
    for j in range(z.size):
        z[j] = gen.standard_normal()
    for i in range(M.shape[0]):
        acc = M[i, 0] * z[0]
        for j in range(1, M.shape[1]):
            acc += M[i, j] * z[j]
        out[r, i] = acc


@njit(inline="always")
def _node(j, run0, nreal, X, xn, sqrt_w, qf, D, ACC, MDEV, node_sums, st, xs, out):
    """Cost, largest deviation and block sums at design node j for the rows of a block; D = dx.

    Rows whose run is *out* (diverged) are left out of the sums."""
    B, n = X.shape
    for r in range(B):
        for i in range(n):
            D[r, i] = X[r, i] - xn[j, i]
        for i in range(n):
            v = qf[i, 0] * D[r, 0]
            for c in range(1, n):
                v += qf[i, c] * D[r, c]
            w = v * sqrt_w[j]
            ACC[r, i] += w * w
            a = abs(D[r, i])
            if a > MDEV[r, i]:
                MDEV[r, i] = a
    for r in range(nreal):
        if not out[run0 + r]:
            for i in range(n):
                node_sums[j, i] += D[r, i]
                node_sums[j, n + i] += D[r, i] * D[r, i]
        if run0 + r < st:
            for i in range(n):
                xs[run0 + r, j, i] = X[r, i]


@njit(inline="always")
def _sample(D, nreal, sample_sums, k, diverged, out, run0):
    """Block sums of dx_i dx_j at sample k over the runs not *out*; a run first not finite here is
    recorded in *diverged* (and left out of these sums)."""
    n = D.shape[1]
    for r in range(nreal):
        if out[run0 + r]:
            continue
        finite = True
        for i in range(n):
            if not np.isfinite(D[r, i]):
                finite = False
        if not finite:
            if diverged[run0 + r] < 0:
                diverged[run0 + r] = k
            continue
        c = 0
        for i in range(n):
            for j in range(i, n):
                sample_sums[k, c] += D[r, i] * D[r, j]
                c += 1


def _here() -> None:
    """Names this file for :func:`~dlqg_cli.jitcache.cache_option`."""


@njit(_SIG, cache=cache_option(_here), nogil=True, _nrt=False)
def _kernel(f, g, fp, gp, gen, run0, t, s, q, held, noise, sig0, x0_mean, dxhat0, u0, y0, xn, sqrt_w, qf,
            R0, F0, Lg, Acl, Gam, Hg, thf, lim, open_loop, real, st, cost, fe, mdev_out, pk_out, node_sums,
            sample_sums, xs, us, ys, xh, diverged, out, wn, wm, wp, ksh, wsh, csh, timed, current, tau, jsw,
            asw, Lug, G1g, Kg, Cg):
    """One block of BLOCK_SIZE runs (runs run0 .. of the chunk); *gen* is the block's generator.

    The normals are drawn in the documented order as they are consumed: the
    (64, n) initial states, then per interval the (64, p) measurement errors
    and, step by step, the (64, n) noise vectors.

    *timed* (docs/mathematics.md 5.8): the law ``du_k = -L_k dxu_k - Lu_k du_{k-1}`` with
    ``dxu_k`` the filtered estimate (*current*) or ``dxhat_k``, the update adding
    ``Gamma1_k du_{k-1}`` (*Gam* is then Gamma2), and the plant holding ``u_{k-1}``
    until ``t_k + tau``: plant step ``jsw[k]`` of interval k is split at ``asw[k]`` (0: none).
    """
    B = BLOCK_SIZE
    n, m, p = x0_mean.size, u0.shape[1], y0.shape[1]
    N = t.size - 1
    nreal = min(B, real - run0)  # kept runs of this block (the rest: drawn, simulated, discarded)
    X, XT, K1, K2, K3, K4, C = wn[0], wn[1], wn[2], wn[3], wn[4], wn[5], wn[6]
    E, D, DXH, NXT, TMPN, ACC, MDEV = wn[7], wn[8], wn[9], wn[10], wn[11], wn[12], wn[13]
    U, DU, TMPM, PK, UC = wm[0], wm[1], wm[2], wm[3], wm[4]
    UP, DUP = wm[5], wm[6]  # the input applied before (u_{k-1}, du_{k-1}), timed only
    DXF = wn[15]  # the estimate the input uses (timed only)
    Y, TY, TI = wp[0], wp[1], wp[3]
    zn, zp = wn[14, 0], wp[2, 0]  # draw buffers, (n,) and (p,)
    for r in range(B):
        _draw_matvec(sig0, gen, zn, X, r)
        for i in range(n):
            X[r, i] += x0_mean[i]
            DXH[r, i] = dxhat0[i]
            ACC[r, i] = 0.0
            MDEV[r, i] = 0.0
            C[r, i] = 0.0
        for i in range(m):
            PK[r, i] = 0.0
            UP[r, i] = u0[0, i]
            DUP[r, i] = 0.0
        UC[r, 0] = 0.0
    for k in range(N):
        _node(k * s, run0, nreal, X, xn, sqrt_w, qf, D, ACC, MDEV, node_sums, st, xs, out)
        _sample(D, nreal, sample_sums, k, diverged, out, run0)
        if k == ksh:  # interval k0's half of the node's weight, about the new nominal
            for r in range(B):
                for i in range(n):
                    v = qf[i, 0] * (D[r, 0] + csh[0])
                    for c in range(1, n):
                        v += qf[i, c] * (D[r, c] + csh[c])
                    w = v * wsh
                    ACC[r, i] += w * w
        g(X, t[k], gp, Y)
        T = t[k + 1] - t[k]
        for r in range(B):
            # measurement
            _draw_matvec(thf[k], gen, zp, TY, r)
            for i in range(p):
                Y[r, i] += TY[r, i]
        for r in range(B):
            if timed:  # the estimate the input uses: dxhat_k, or filtered with y_k
                for i in range(n):
                    DXF[r, i] = DXH[r, i]
                if current and not open_loop:
                    for i in range(p):
                        acc = Cg[k, i, 0] * DXH[r, 0]
                        for j in range(1, n):
                            acc += Cg[k, i, j] * DXH[r, j]
                        TI[r, i] = (Y[r, i] - y0[k, i]) - acc
                    for i in range(n):
                        acc = Kg[k, i, 0] * TI[r, 0]
                        for j in range(1, p):
                            acc += Kg[k, i, j] * TI[r, j]
                        DXF[r, i] = acc + DXH[r, i]
            # input, saturated, and its cost
            for i in range(m):
                if open_loop:
                    U[r, i] = u0[k, i]
                elif timed:
                    acc = Lg[k, i, 0] * DXF[r, 0]
                    for j in range(1, n):
                        acc += Lg[k, i, j] * DXF[r, j]
                    acc2 = Lug[k, i, 0] * DUP[r, 0]
                    for j in range(1, m):
                        acc2 += Lug[k, i, j] * DUP[r, j]
                    U[r, i] = u0[k, i] - (acc + acc2)
                else:
                    acc = Lg[k, i, 0] * DXH[r, 0]
                    for j in range(1, n):
                        acc += Lg[k, i, j] * DXH[r, j]
                    U[r, i] = u0[k, i] - acc
                U[r, i] = min(max(U[r, i], -lim[i]), lim[i])
                DU[r, i] = U[r, i] - u0[k, i]
                if abs(U[r, i]) > PK[r, i]:
                    PK[r, i] = abs(U[r, i])
            uc = 0.0
            for i in range(m):
                acc = R0[i, 0] * DU[r, 0]
                for j in range(1, m):
                    acc += R0[i, j] * DU[r, j]
                uc = acc * DU[r, i] if i == 0 else uc + acc * DU[r, i]
            if tau > 0.0:  # u_{k-1} on [t_k, t_k + tau), u_k on the rest
                ucp = 0.0
                for i in range(m):
                    acc = R0[i, 0] * DUP[r, 0]
                    for j in range(1, m):
                        acc += R0[i, j] * DUP[r, j]
                    ucp = acc * DUP[r, i] if i == 0 else ucp + acc * DUP[r, i]
                UC[r, 0] += tau * ucp + (T - tau) * uc
            else:
                UC[r, 0] += T * uc
            if run0 + r < st:
                for i in range(n):
                    if timed:
                        xh[run0 + r, k, i] = xn[k * s, i] + DXF[r, i]
                    else:
                        xh[run0 + r, k, i] = xn[k * s, i] + DXH[r, i] - (csh[i] if k == ksh else 0.0)
                for i in range(m):
                    us[run0 + r, k, i] = U[r, i]
                for i in range(p):
                    ys[run0 + r, k, i] = Y[r, i]
            # one-step-ahead predictor
            for i in range(n):
                acc = Acl[k, i, 0] * DXH[r, 0]
                for j in range(1, n):
                    acc += Acl[k, i, j] * DXH[r, j]
                NXT[r, i] = acc
            if timed:
                for i in range(n):
                    acc = G1g[k, i, 0] * DUP[r, 0]
                    for j in range(1, m):
                        acc += G1g[k, i, j] * DUP[r, j]
                    NXT[r, i] += acc
            for i in range(n):
                acc = Gam[k, i, 0] * DU[r, 0]
                for j in range(1, m):
                    acc += Gam[k, i, j] * DU[r, j]
                NXT[r, i] += acc
            for i in range(p):
                TY[r, i] = Y[r, i] - y0[k, i]
            for i in range(n):
                acc = Hg[k, i, 0] * TY[r, 0]
                for j in range(1, p):
                    acc += Hg[k, i, j] * TY[r, j]
                DXH[r, i] = NXT[r, i] + acc
                if k + 1 == ksh:
                    DXH[r, i] += csh[i]
        # the plant over the interval
        h = T / (s * q)
        step = 0
        for j in range(s):
            G = noise[k * s + j]
            if held:  # one draw held over the design step
                for r in range(B):
                    _draw_matvec(G, gen, zn, C, r)
            for _ in range(q):
                if tau > 0.0 and step < jsw[k]:
                    rk4_step_kernel(f, fp, X, UP, t[k] + step * h, h, C, K1, K2, K3, K4, XT, X)
                elif tau > 0.0 and step == jsw[k] and asw[k] > 0.0:  # an RK4 node at t_k + tau
                    ts = t[k] + step * h
                    rk4_step_kernel(f, fp, X, UP, ts, asw[k], C, K1, K2, K3, K4, XT, X)
                    rk4_step_kernel(f, fp, X, U, ts + asw[k], h - asw[k], C, K1, K2, K3, K4, XT, X)
                else:
                    rk4_step_kernel(f, fp, X, U, t[k] + step * h, h, C, K1, K2, K3, K4, XT, X)
                if not held:
                    for r in range(B):
                        _draw_matvec(G, gen, zn, E, r)
                        for i in range(n):
                            X[r, i] += E[r, i]
                step += 1
            if j < s - 1:
                _node(k * s + j + 1, run0, nreal, X, xn, sqrt_w, qf, D, ACC, MDEV, node_sums, st, xs, out)
        if timed:
            for r in range(B):
                for i in range(m):
                    UP[r, i] = U[r, i]
                    DUP[r, i] = DU[r, i]
    _node(N * s, run0, nreal, X, xn, sqrt_w, qf, D, ACC, MDEV, node_sums, st, xs, out)
    _sample(D, nreal, sample_sums, N, diverged, out, run0)
    for r in range(nreal):
        run = run0 + r
        if run < st:
            for i in range(n):
                xh[run, N, i] = xn[N * s, i] + DXH[r, i]
        total = ACC[r, 0]
        for i in range(1, n):
            total += ACC[r, i]
        total += UC[r, 0]
        term = 0.0
        for i in range(n):
            acc = F0[i, 0] * D[r, 0]
            for j in range(1, n):
                acc += F0[i, j] * D[r, j]
            term = acc * D[r, i] if i == 0 else term + acc * D[r, i]
        cost[run] = total + term
        for i in range(n):
            fe[run, i] = D[r, i]
            mdev_out[run, i] = MDEV[r, i]
        for i in range(m):
            pk_out[run, i] = PK[r, i]


def _timing_args(comp, q: int, c) -> tuple:
    """The kernel's timing arguments (docs/mathematics.md 5.8): flags, delay, where each interval switches."""
    from ..integrate import switch_step

    N, n, m, p = comp.N, comp.n, comp.m, comp.p
    T = np.diff(comp.t_samples)
    sw = [switch_step(T[k], comp.substeps * q, comp.delay) for k in range(N)] if comp.delay > 0 else [(0, 0.0)] * N
    jsw = np.array([j for j, _ in sw], dtype=np.int64)
    asw = np.array([a for _, a in sw], dtype=float)
    Lu = np.zeros((N, m, m)) if comp.Lu is None else c(comp.Lu)
    G1 = np.zeros((N, n, m)) if comp.Gamma1 is None else c(comp.Gamma1)
    K = np.zeros((N, n, p)) if comp.K is None else c(comp.K)
    return (comp.timed, comp.estimator == "current", float(comp.delay), jsw, asw, Lu, G1, K, c(comp.C))


def run_chunk(plan: Plan, kernels: ModelKernels, b0: int, nb: int) -> BlockResults:
    """Simulate blocks ``b0 .. b0 + nb - 1`` of *plan* with the compiled loop."""
    B = BLOCK_SIZE
    comp = plan.comp
    N, s, n, m, p = plan.N, plan.s, plan.n, plan.m, plan.p
    r0 = b0 * B
    real = min(plan.runs - r0, nb * B)
    st = max(0, min(plan.R_store - r0, real))
    npairs = n * (n + 1) // 2
    cost, fe, mdev, pk = np.empty(real), np.empty((real, n)), np.empty((real, n)), np.empty((real, m))
    node_sums = np.zeros((nb, N * s + 1, 2 * n))
    sample_sums = np.zeros((nb, N + 1, npairs))
    xs, us = np.empty((st, N * s + 1, n)), np.empty((st, N, m))
    ys, xh = np.empty((st, N, p)), np.empty((st, N + 1, n))
    diverged = np.full(real, -1, dtype=np.int64)
    out = np.zeros(real, dtype=np.bool_)
    lim = np.full(m, np.inf) if plan.lim is None else np.asarray(plan.lim, dtype=float)

    def c(a):  # writable C-contiguous copies: the loop's signature takes plain arrays
        return np.array(a, dtype=float, order="C")

    shared = (c(comp.t_samples), s, plan.q, plan.held, c(plan.noise_factor), c(plan.sig0), c(plan.x0_mean),
              c(comp.dxhat0), c(comp.u_nominal), c(comp.y_nominal), c(comp.x_nominal), c(plan.sqrt_w),
              c(plan.q_factor), c(plan.R0), c(plan.F0), c(comp.L), c(comp.Phi - comp.H @ comp.C),
              c(comp.Gamma if comp.Gamma2 is None else comp.Gamma2), c(comp.H), c(plan.th_factor), c(lim), plan.open_loop, real, st, cost, fe, mdev, pk)
    work = (np.zeros((16, B, n)), np.zeros((7, B, m)), np.zeros((4, B, p)))
    shift = (-1, 0.0, np.zeros(n)) if plan.estimate_shift is None else \
        (comp.shift_sample, plan.shift_sqrt_w, c(plan.estimate_shift))
    shift = shift + _timing_args(comp, plan.q, c)
    for i in range(nb):
        _kernel(kernels.f, kernels.g, kernels.f_params, kernels.g_params, plan.generator(b0 + i), i * B,
                *shared, node_sums[i], sample_sums[i], xs, us, ys, xh, diverged, out, *work, *shift)
        if (diverged[i * B:(i + 1) * B] >= 0).any():
            # again with the diverged runs left out of the block's sums from the start (the
            # block's generator repeats its numbers, the other runs repeat bit for bit)
            out[i * B:(i + 1) * B] = diverged[i * B:(i + 1) * B] >= 0
            node_sums[i] = 0.0
            sample_sums[i] = 0.0
            _kernel(kernels.f, kernels.g, kernels.f_params, kernels.g_params, plan.generator(b0 + i), i * B,
                    *shared, node_sums[i], sample_sums[i], xs, us, ys, xh, diverged, out, *work, *shift)
    stored = {"x": xs, "u": us, "y": ys, "xhat": xh} if st else {}
    return BlockResults(meta=plan_meta(plan, "compiled"), first_block=b0, blocks=nb, cost=cost,
                        final_error=fe, max_deviation=mdev, peak_input=pk, node_sums=node_sums,
                        sample_sums=sample_sums, stored=stored, diverged=diverged)
