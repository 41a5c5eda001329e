"""The numpy engine: all runs of a chunk advance together, one vectorised step at a time.

It works with any model (``f`` and ``g`` vectorised over the runs) and any
:class:`~.controller.SampleController`. Every operation on a run is
elementwise or an explicitly ordered sum (:class:`~dlqg_cli.models.base.RowMap`,
:func:`tree_sum`), never BLAS, whose results may depend on the batch size.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from ..integrate import delayed_step, rk4_step, switch_step
from ..models.base import RowMap
from .controller import SampleController, builtin_controller
from .plan import BLOCK_SIZE, Plan
from .result import BlockResults

__all__ = ["run_chunk", "rowdot", "tree_sum"]


def rowdot(a: NDArray, b: NDArray) -> NDArray:
    """Row-wise ``sum_i a[..., i] b[..., i]`` in increasing ``i``."""
    out = a[..., 0] * b[..., 0]
    for i in range(1, a.shape[-1]):
        out += a[..., i] * b[..., i]
    return out


def tree_sum(v: NDArray, width: int) -> NDArray:
    """Sum over the runs of each block by a fixed pairwise tree.

    ``v`` has shape ``(..., BLOCK_SIZE * width)``: the runs of a block, each
    ``width`` consecutive entries. Run ``r`` is added to run ``r + 32``, the
    32 results pairwise again, and so on: the same additions in the same order
    for any number of blocks, unlike a numpy reduction whose order may follow
    the memory layout. Returns shape ``(..., width)``.
    """
    half = v.shape[-1] // 2
    v = v[..., :half] + v[..., half:]
    while half > width:
        half //= 2
        v = v[..., :half] + v[..., half:]
    return v


class _Maps:
    """The plan's matrices as fixed-order row maps (built once per simulation)."""

    def __init__(self, plan: Plan):
        self.q_map = RowMap(plan.q_factor)
        self.r_map, self.f_map = RowMap(plan.R0), RowMap(plan.F0)
        self.sig0 = RowMap(plan.sig0)
        self.th = [RowMap(F) for F in plan.th_factor]
        fac = plan.noise_factor
        # held noise with a diagonal factor scales elementwise (the common case)
        self.noise_diag = plan.held and not np.any(fac[0] - np.diag(np.diag(fac[0])))
        self.noise = None if self.noise_diag else [RowMap(F) for F in fac]
        self.noise_scale = np.diag(fac[0]) if self.noise_diag else None


def run_chunk(plan: Plan, maps: _Maps | None, b0: int, nb: int,
              controller: SampleController | None = None) -> BlockResults:
    """Simulate blocks ``b0 .. b0 + nb - 1`` of *plan* (see the package docstring).

    *maps* are the plan's row maps (:func:`make_maps`, shared by chunks);
    *controller* replaces the built-in compensator. A run that leaves the
    finite range is recorded in ``diverged``; the chunk is then simulated
    again with those runs left out of the sums (runs are independent: the
    others repeat bit for bit), so the statistics are over the other runs.
    """
    res = _run_chunk(plan, maps, b0, nb, controller, None)
    gone = res.diverged >= 0
    if gone.any():
        res = replace(_run_chunk(plan, maps, b0, nb, controller, gone), diverged=res.diverged)
    return res


def _run_chunk(plan: Plan, maps: _Maps | None, b0: int, nb: int, controller: SampleController | None,
               exclude: NDArray | None) -> BlockResults:
    """One pass over the chunk; runs where *exclude* (shape (kept runs,)) is true are out of the sums."""
    maps = maps or make_maps(plan)
    ctrl = controller if controller is not None else builtin_controller(plan.comp)
    measure = getattr(ctrl, "measure", None)  # a controller that uses y_k (the current estimator)
    B = BLOCK_SIZE
    N, s, q, n, m, p = plan.N, plan.s, plan.q, plan.n, plan.m, plan.p
    comp, g_out = plan.comp, plan.plant.g
    t, xn = comp.t_samples, comp.x_nominal
    T = np.diff(t)
    r0 = b0 * B
    Rp = nb * B
    real = min(plan.runs - r0, Rp)
    st = max(0, min(plan.R_store - r0, real))
    gens = [plan.generator(b0 + i) for i in range(nb)]
    nd = plan.noise_draws

    z0 = np.empty((Rp, n))
    for i, g in enumerate(gens):
        g.standard_normal(out=z0[i * B : (i + 1) * B])
    x = maps.sig0(z0)
    x += plan.x0_mean
    state = ctrl.start(Rp)
    zbuf = np.empty((nb, nd, B, n))  # block-major: one block's draws are contiguous
    incr = np.empty_like(zbuf)
    incr_w = incr.reshape(nb, nd, B * n)
    zth = np.empty((Rp, p))
    acc = np.zeros((nb, B * n))  # trapezoid sums of w_j (F' dx)_i^2
    mdev = np.zeros((nb, B * n))
    tmp = np.empty((nb, B * n))
    dbuf = np.empty((2, nb, B * n))  # dx and dx^2 at the current node
    ucost = np.zeros(Rp)
    pk = np.zeros((Rp, m))
    pairs = plan.pairs
    node_sums = np.empty((N * s + 1, nb, 2 * n))
    sample_sums = np.empty((N + 1, nb, len(pairs)))
    stored: dict[str, NDArray] = {}
    if st:
        stored = {"x": np.empty((st, N * s + 1, n)), "u": np.empty((st, N, m)),
                  "y": np.empty((st, N, p)), "xhat": np.empty((st, N + 1, n))}
    def node(j: int, x: NDArray) -> NDArray:
        """Cost, largest deviation and statistics at design node j; returns dx (Rp, n), surplus zeroed."""
        d = np.subtract(x.reshape(nb, B * n), np.tile(xn[j], B), out=dbuf[0])
        if plan.q_diag is not None:
            np.multiply(d, np.tile(plan.q_diag * plan.sqrt_w[j], B), out=tmp)
        else:
            maps.q_map(d.reshape(Rp, n), out=tmp.reshape(Rp, n))
            np.multiply(tmp, plan.sqrt_w[j], out=tmp)
        np.multiply(tmp, tmp, out=tmp)
        np.add(acc, tmp, out=acc)
        np.abs(d, out=tmp)
        np.maximum(mdev, tmp, out=mdev)
        if st:
            stored["x"][:, j] = x[:st]
        if real < Rp:
            d.reshape(Rp, n)[real:] = 0.0  # surplus runs: out of the statistics
        if exclude is not None:
            d.reshape(Rp, n)[:real][exclude] = 0.0  # diverged runs: out of the statistics
        np.multiply(d, d, out=dbuf[1])
        sums = tree_sum(dbuf, n)  # (2, nb, n)
        node_sums[j, :, :n] = sums[0]
        node_sums[j, :, n:] = sums[1]
        return d.reshape(Rp, n)

    def sample_products(d: NDArray) -> NDArray:
        d3 = d.reshape(nb, B, n)
        V = np.empty((len(pairs), nb, B))
        for c, (i, j) in enumerate(pairs):
            np.multiply(d3[:, :, i], d3[:, :, j], out=V[c])
        return tree_sum(V, 1).T

    diverged = np.full(real, -1, dtype=np.int64)

    def check(d: NDArray, k: int) -> None:
        """Runs first found not finite at sample k (their later samples stay so: NaN persists)."""
        ok = np.isfinite(d[:real]).all(axis=1)
        if not ok.all():
            diverged[~ok & (diverged < 0)] = k

    tau = comp.delay
    u_prev = np.tile(comp.u_nominal[0], (Rp, 1))  # what the plant holds on [t_0, t_0 + tau)
    for k in range(N):
        tk = t[k]
        d = node(k * s, x)
        check(d, k)
        if k * s == plan.shift_node:
            _shift_cost(plan, maps, d, acc.reshape(Rp, n))
        sample_sums[k] = sample_products(d)
        for i, g in enumerate(gens):  # this interval's random numbers, in the documented order
            g.standard_normal(out=zth[i * B : (i + 1) * B])
            g.standard_normal(out=zbuf[i])
        _scale_noise(plan, maps, k, zbuf, incr)
        y = np.asarray(g_out(x, tk), dtype=float) + maps.th[k](zth)
        u0k = comp.u_nominal[k]
        if measure is not None and not plan.open_loop:
            state = measure(k, state, y)
        u = np.tile(u0k, (Rp, 1)) if plan.open_loop else np.array(ctrl.input(k, state), dtype=float)
        if plan.lim is not None:
            np.clip(u, -plan.lim, plan.lim, out=u)
        du = u - u0k
        if tau > 0.0:  # u_{k-1} on [t_k, t_k + tau), u_k on the rest
            dup = u_prev - comp.u_nominal[max(k - 1, 0)]
            ucost += tau * rowdot(maps.r_map(dup), dup) + (T[k] - tau) * rowdot(maps.r_map(du), du)
        else:
            ucost += T[k] * rowdot(maps.r_map(du), du)
        np.maximum(pk, np.abs(u), out=pk)
        if st:
            stored["xhat"][:, k] = ctrl.estimate(k, state)[:st]
            stored["u"][:, k] = u[:st]
            stored["y"][:, k] = y[:st]
        state = ctrl.update(k, state, y, u)
        x = _interval(plan, x, u, k, incr, incr_w, node, u_prev)
        u_prev = u
    d = node(N * s, x)
    check(d, N)
    sample_sums[N] = sample_products(d)
    if st:
        stored["xhat"][:, N] = ctrl.estimate(N, state)[:st]

    acc_r = acc.reshape(Rp, n)
    c = acc_r[:, 0].copy()
    for i in range(1, n):
        c += acc_r[:, i]
    c += ucost
    c += rowdot(maps.f_map(d), d)
    return BlockResults(
        meta=plan_meta(plan, "numpy"), first_block=b0, blocks=nb, cost=c[:real].copy(),
        final_error=d[:real].copy(), max_deviation=mdev.reshape(Rp, n)[:real].copy(), peak_input=pk[:real],
        node_sums=np.ascontiguousarray(node_sums.transpose(1, 0, 2)),
        sample_sums=np.ascontiguousarray(sample_sums.transpose(1, 0, 2)), stored=stored, diverged=diverged,
    )


def _shift_cost(plan: Plan, maps: _Maps, d: NDArray, acc: NDArray) -> None:
    """Interval k0's half of the shift node's trapezoid weight, about the new nominal (dx + estimate_shift)."""
    dd = d + plan.estimate_shift
    v = dd * plan.q_diag if plan.q_diag is not None else maps.q_map(dd)
    v *= plan.shift_sqrt_w
    acc += v * v


def make_maps(plan: Plan) -> _Maps:
    return _Maps(plan)


def _scale_noise(plan: Plan, maps: _Maps, k: int, zbuf: NDArray, incr: NDArray) -> None:
    """Normals -> noise of interval k: per design step j its factor (shared by its q plant steps)."""
    if maps.noise_diag:
        np.multiply(zbuf, maps.noise_scale, out=incr)
        return
    s, per = plan.s, plan.noise_draws // plan.s
    for j in range(s):
        sl = slice(j * per, (j + 1) * per)
        maps.noise[k * s + j](zbuf[:, sl], out=incr[:, sl])


def _interval(plan: Plan, x: NDArray, u: NDArray, k: int, incr: NDArray, incr_w: NDArray, node,
              u_prev: NDArray) -> NDArray:
    """Hold u over interval k: s design steps of q plant RK4 steps each, with the noise.

    With a computation delay the plant holds ``u_prev`` until ``t_k + delay``: the plant step
    holding that instant is two RK4 steps (:func:`~dlqg_cli.integrate.switch_step`)."""
    f = plan.plant.f
    s, q = plan.s, plan.q
    nb, B, n = incr.shape[0], BLOCK_SIZE, plan.n
    tk = plan.comp.t_samples[k]
    hk = (plan.comp.t_samples[k + 1] - tk) / (s * q)
    if plan.comp.delay > 0.0:
        js, a = switch_step(plan.comp.t_samples[k + 1] - tk, s * q, plan.comp.delay)

        def step(f, x, t, i):  # plant step i of the interval, the input switching within
            return delayed_step(f, x, u_prev, u, t, hk, i, js, a)
    else:
        def step(f, x, t, i):
            return rk4_step(f, x, u, t, hk)
    i = 0
    for j in range(s):
        if plan.held:
            xi = incr[:, j].reshape(nb * B, n)  # one draw of N(0, Xi) held over the design step

            def fx(x, u, t, xi=xi):
                return f(x, u, t) + xi
        for _ in range(q):
            if plan.held:
                x = np.ascontiguousarray(step(fx, x, tk + i * hk, i))
            else:
                x = np.ascontiguousarray(step(f, x, tk + i * hk, i))
                xw = x.reshape(nb, B * n)
                xw += incr_w[:, i]
            i += 1
        if j < s - 1:
            node(k * s + j + 1, x)
    return x


def plan_meta(plan: Plan, engine: str) -> dict:
    """What identifies the simulation for :func:`~.result.merge_blocks`."""
    return {"runs": plan.runs, "seed": plan.seed, "max_diverged_fraction": plan.max_diverged_fraction, "N": plan.N, "substeps": plan.s, "n": plan.n, "m": plan.m,
            "p": plan.p, "noise_substeps": plan.q, "open_loop": plan.open_loop, "engine": engine,
            "store_runs": plan.R_store, "t_samples": tuple(float(v) for v in plan.comp.t_samples)}
