"""Compiled dynamics of a fixed-base kinematic tree of 1-DoF joints, over a batch of rows.

The state of a tree with ``nb`` joints is ``x = (q, v)`` (positions, then
velocities), the input ``u`` the joint efforts. The forward dynamics are

    M(q) dv/dt = tau(v, u) - b(q, v),   tau = u - viscous v - coulomb tanh(v / width)

with ``b`` (Coriolis, centrifugal and gravity efforts) from the recursive
Newton-Euler algorithm (RNEA) at zero acceleration and the joint-space
inertia ``M`` (armature on its diagonal) from the composite-rigid-body
algorithm (CRBA), solved by Cholesky. The Jacobians follow from the identity
``ID(q, v, dv/dt) = tau``: ``d(dv/dt)/dx = M^-1 (dtau/dx - dID/dx)`` with
``dID/dx`` by the complex step through the RNEA (exact to round-off; the
RNEA uses only analytic operations), ``d(dv/dt)/du = M^-1``.

The tree is described by one float vector (:func:`tree_params`), so the
kernels are compiled once for every robot and satisfy the
:class:`~dlqg_cli.models.compiled.ModelKernels` protocol. Body ``i`` has
parent ``parent[i] < i`` (-1: the fixed base); its joint frame sits at the
placement ``(R0, p0)`` in the parent's joint frame and moves by a rotation
about (revolute) or a translation along (prismatic) the unit ``axis``;
its inertia is given about its joint-frame origin: mass ``m``, first moment
``h = m c`` and rotational inertia ``I_o = I_c + m (|c|^2 E - c c^T)``.
Spatial quantities are split into 3-vectors (linear, angular) in the body
frame (Featherstone's algorithms, Pinocchio's conventions).

Work space lives on the stack (:func:`stack_array`): the kernels allocate
nothing on the heap, are thread-safe and take no reference counts.
"""

from __future__ import annotations

import numpy as np
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic
from numba.np.arrayobj import make_array, populate_array
from numpy.typing import NDArray

from .compiled import F_SIG, JAC_SIG, _KERNEL

__all__ = ["HEADER", "BODY", "tree_params", "tree_f", "tree_dfdx", "tree_dfdu"]

# -- the parameter vector -------------------------------------------------------
HEADER = 5
"""``(nb, coulomb_width, gx, gy, gz)``; then ``nb`` blocks of :data:`BODY` floats."""
BODY = 33
"""Per body: parent, kind (0 revolute, 1 prismatic), axis (3), R0 (9, row-major),
p0 (3), m, h (3), I_o (9, row-major), viscous, coulomb, armature."""
_PARENT, _KIND, _AXIS, _R0, _P0, _M, _H, _IO, _VISC, _COUL, _ARM = 0, 1, 2, 5, 14, 17, 18, 21, 30, 31, 32

# -- the work space of one row -----------------------------------------------------
_WB = 30  # per body: R (9), p (3), omega (3), nu (3), alpha (3), a (3), f_lin (3), f_ang (3)
_W_R, _W_P, _W_OM, _W_NU, _W_AL, _W_A, _W_FL, _W_FA = 0, 9, 12, 15, 18, 21, 24, 27
_CB = 13  # composite inertia per body: m, h (3), I_o (9)

_COMPLEX_STEP = 1e-30  # Im f(x + i h) / h has no cancellation: h can be tiny, the result exact


def tree_params(parents, kinds, axes, rotations, translations, masses, first_moments, inertias,
                viscous, coulomb, armature, gravity, coulomb_width) -> NDArray:
    """The float vector the kernels read.

    Parameters
    ----------
    parents : sequence of int, length nb
        Parent body of each body (-1: the base), ``parents[i] < i``.
    kinds : sequence of int, length nb
        0 revolute, 1 prismatic.
    axes : array_like, shape (nb, 3)
        Unit joint axes in the joint frame.
    rotations, translations : array_like, shapes (nb, 3, 3), (nb, 3)
        Placement of each joint frame in its parent's joint frame.
    masses : array_like, shape (nb,)
    first_moments : array_like, shape (nb, 3)
        ``m c`` in the joint frame, kg m.
    inertias : array_like, shape (nb, 3, 3)
        Rotational inertia about the joint-frame origin, kg m^2.
    viscous, coulomb, armature : array_like, shape (nb,)
    gravity : array_like, shape (3,)
        In the base frame, m/s^2.
    coulomb_width : float
        Velocity scale of the smooth sign.

    Returns
    -------
    params : ndarray, shape (HEADER + BODY nb,)
    """
    nb = len(parents)
    out = np.zeros(HEADER + BODY * nb)
    out[0], out[1] = nb, coulomb_width
    out[2:5] = gravity
    for i in range(nb):
        if not -1 <= parents[i] < i:
            raise ValueError(f"body {i} has parent {parents[i]}: parents must come first")
        b = out[HEADER + BODY * i: HEADER + BODY * (i + 1)]
        b[_PARENT], b[_KIND] = parents[i], kinds[i]
        b[_AXIS:_AXIS + 3] = axes[i]
        b[_R0:_R0 + 9] = np.asarray(rotations[i], dtype=float).ravel()
        b[_P0:_P0 + 3] = translations[i]
        b[_M] = masses[i]
        b[_H:_H + 3] = first_moments[i]
        b[_IO:_IO + 9] = np.asarray(inertias[i], dtype=float).ravel()
        b[_VISC], b[_COUL], b[_ARM] = viscous[i], coulomb[i], armature[i]
    return out


@intrinsic
def stack_array(typingctx, n, dtype):
    """A 1-d C array of ``n`` elements of ``dtype`` on the stack of the calling function.

    Valid until that function returns; call it outside loops (each call grows
    the frame). Needs no reference counting (the kernels run without NRT).
    """
    dt = dtype.dtype
    arrty = types.Array(dt, 1, "C")

    def codegen(context, builder, signature, args):
        ll = context.get_data_type(dt)
        ptr = builder.alloca(ll, size=args[0])
        ary = make_array(arrty)(context, builder)
        itemsize = context.get_constant(types.intp, context.get_abi_sizeof(ll))
        populate_array(ary, data=ptr, shape=cgutils.pack_array(builder, [args[0]]),
                       strides=cgutils.pack_array(builder, [itemsize]), itemsize=itemsize, meminfo=None)
        return ary._getvalue()

    return arrty(types.intp, dtype), codegen


_inline = {"inline": "always", **_KERNEL}


@njit(**_inline)
def _body_kinematics(P, i, qi, W):
    """Placement ``(R, p)`` of joint frame ``i`` in its parent's at position ``qi``, into ``W``."""
    b = HEADER + BODY * i
    w = _WB * i
    ax, ay, az = P[b + _AXIS], P[b + _AXIS + 1], P[b + _AXIS + 2]
    if P[b + _KIND] == 0.0:
        # R0 rot(axis, q) with Rodrigues' rot = c E + s [a]x + (1 - c) a a^T
        c, s = np.cos(qi), np.sin(qi)
        k = 1.0 - c
        J00, J01, J02 = c + k * ax * ax, k * ax * ay - s * az, k * ax * az + s * ay
        J10, J11, J12 = k * ay * ax + s * az, c + k * ay * ay, k * ay * az - s * ax
        J20, J21, J22 = k * az * ax - s * ay, k * az * ay + s * ax, c + k * az * az
        for r in range(3):
            a0, a1, a2 = P[b + _R0 + 3 * r], P[b + _R0 + 3 * r + 1], P[b + _R0 + 3 * r + 2]
            W[w + _W_R + 3 * r] = a0 * J00 + a1 * J10 + a2 * J20
            W[w + _W_R + 3 * r + 1] = a0 * J01 + a1 * J11 + a2 * J21
            W[w + _W_R + 3 * r + 2] = a0 * J02 + a1 * J12 + a2 * J22
            W[w + _W_P + r] = P[b + _P0 + r]
    else:
        for r in range(3):
            a0, a1, a2 = P[b + _R0 + 3 * r], P[b + _R0 + 3 * r + 1], P[b + _R0 + 3 * r + 2]
            for col in range(3):
                W[w + _W_R + 3 * r + col] = P[b + _R0 + 3 * r + col]
            W[w + _W_P + r] = P[b + _P0 + r] + (a0 * ax + a1 * ay + a2 * az) * qi


@njit(**_inline)
def _kinematics(P, nb, q, W):
    """Placement ``(R, p)`` of every joint frame in its parent's at positions ``q``, into ``W``."""
    for i in range(nb):
        _body_kinematics(P, i, q[i], W)


@njit(**_inline)
def _rnea(P, nb, v, a, W, tau):
    """Joint efforts ``tau = M(q) a + b(q, v)`` (armature included); placements already in ``W``."""
    g0, g1, g2 = P[2], P[3], P[4]
    for i in range(nb):
        b = HEADER + BODY * i
        w = _WB * i
        lam = int(P[b + _PARENT])
        ax, ay, az = P[b + _AXIS], P[b + _AXIS + 1], P[b + _AXIS + 2]
        R = W[w + _W_R: w + _W_R + 9]
        px, py, pz = W[w + _W_P], W[w + _W_P + 1], W[w + _W_P + 2]
        if lam < 0:  # the base: at rest, accelerating at -g (gravity by the base's acceleration)
            wx = wy = wz = 0.0 * R[0]
            nx = ny = nz = 0.0 * R[0]
            bx = by = bz = 0.0 * R[0]
            cx, cy, cz = -g0 + 0.0 * R[0], -g1 + 0.0 * R[0], -g2 + 0.0 * R[0]
        else:
            wl = _WB * lam
            wx, wy, wz = W[wl + _W_OM], W[wl + _W_OM + 1], W[wl + _W_OM + 2]
            nx, ny, nz = W[wl + _W_NU], W[wl + _W_NU + 1], W[wl + _W_NU + 2]
            bx, by, bz = W[wl + _W_AL], W[wl + _W_AL + 1], W[wl + _W_AL + 2]
            cx, cy, cz = W[wl + _W_A], W[wl + _W_A + 1], W[wl + _W_A + 2]
        # parent's motion seen at this joint's origin: nu + omega x p, a + alpha x p
        nx, ny, nz = nx + (wy * pz - wz * py), ny + (wz * px - wx * pz), nz + (wx * py - wy * px)
        cx, cy, cz = cx + (by * pz - bz * py), cy + (bz * px - bx * pz), cz + (bx * py - by * px)
        # ... in this joint's frame (R^T)
        Wx = R[0] * wx + R[3] * wy + R[6] * wz
        Wy = R[1] * wx + R[4] * wy + R[7] * wz
        Wz = R[2] * wx + R[5] * wy + R[8] * wz
        Nx = R[0] * nx + R[3] * ny + R[6] * nz
        Ny = R[1] * nx + R[4] * ny + R[7] * nz
        Nz = R[2] * nx + R[5] * ny + R[8] * nz
        Bx = R[0] * bx + R[3] * by + R[6] * bz
        By = R[1] * bx + R[4] * by + R[7] * bz
        Bz = R[2] * bx + R[5] * by + R[8] * bz
        Cx = R[0] * cx + R[3] * cy + R[6] * cz
        Cy = R[1] * cx + R[4] * cy + R[7] * cz
        Cz = R[2] * cx + R[5] * cy + R[8] * cz
        vi, ai = v[i], a[i]
        if P[b + _KIND] == 0.0:  # revolute: S = (0, axis)
            sx, sy, sz = ax * vi, ay * vi, az * vi  # S v (angular)
            Wx, Wy, Wz = Wx + sx, Wy + sy, Wz + sz
            # alpha += axis a + omega x S v; a += nu x S v
            Bx = Bx + ax * ai + (Wy * sz - Wz * sy)
            By = By + ay * ai + (Wz * sx - Wx * sz)
            Bz = Bz + az * ai + (Wx * sy - Wy * sx)
            Cx = Cx + (Ny * sz - Nz * sy)
            Cy = Cy + (Nz * sx - Nx * sz)
            Cz = Cz + (Nx * sy - Ny * sx)
        else:  # prismatic: S = (axis, 0)
            sx, sy, sz = ax * vi, ay * vi, az * vi  # S v (linear)
            Nx, Ny, Nz = Nx + sx, Ny + sy, Nz + sz
            Cx = Cx + ax * ai + (Wy * sz - Wz * sy)
            Cy = Cy + ay * ai + (Wz * sx - Wx * sz)
            Cz = Cz + az * ai + (Wx * sy - Wy * sx)
        W[w + _W_OM], W[w + _W_OM + 1], W[w + _W_OM + 2] = Wx, Wy, Wz
        W[w + _W_NU], W[w + _W_NU + 1], W[w + _W_NU + 2] = Nx, Ny, Nz
        W[w + _W_AL], W[w + _W_AL + 1], W[w + _W_AL + 2] = Bx, By, Bz
        W[w + _W_A], W[w + _W_A + 1], W[w + _W_A + 2] = Cx, Cy, Cz
        # f = I (a, alpha) + v x* I v, with I (lin, ang) = (m lin + ang x h, I_o ang + h x lin)
        m = P[b + _M]
        hx, hy, hz = P[b + _H], P[b + _H + 1], P[b + _H + 2]
        Io = P[b + _IO: b + _IO + 9]
        fl0 = m * Cx + (By * hz - Bz * hy)
        fl1 = m * Cy + (Bz * hx - Bx * hz)
        fl2 = m * Cz + (Bx * hy - By * hx)
        fa0 = Io[0] * Bx + Io[1] * By + Io[2] * Bz + (hy * Cz - hz * Cy)
        fa1 = Io[3] * Bx + Io[4] * By + Io[5] * Bz + (hz * Cx - hx * Cz)
        fa2 = Io[6] * Bx + Io[7] * By + Io[8] * Bz + (hx * Cy - hy * Cx)
        ml0 = m * Nx + (Wy * hz - Wz * hy)
        ml1 = m * Ny + (Wz * hx - Wx * hz)
        ml2 = m * Nz + (Wx * hy - Wy * hx)
        ma0 = Io[0] * Wx + Io[1] * Wy + Io[2] * Wz + (hy * Nz - hz * Ny)
        ma1 = Io[3] * Wx + Io[4] * Wy + Io[5] * Wz + (hz * Nx - hx * Nz)
        ma2 = Io[6] * Wx + Io[7] * Wy + Io[8] * Wz + (hx * Ny - hy * Nx)
        # v x* (ml, ma) = (omega x ml, omega x ma + nu x ml)
        W[w + _W_FL] = fl0 + (Wy * ml2 - Wz * ml1)
        W[w + _W_FL + 1] = fl1 + (Wz * ml0 - Wx * ml2)
        W[w + _W_FL + 2] = fl2 + (Wx * ml1 - Wy * ml0)
        W[w + _W_FA] = fa0 + (Wy * ma2 - Wz * ma1) + (Ny * ml2 - Nz * ml1)
        W[w + _W_FA + 1] = fa1 + (Wz * ma0 - Wx * ma2) + (Nz * ml0 - Nx * ml2)
        W[w + _W_FA + 2] = fa2 + (Wx * ma1 - Wy * ma0) + (Nx * ml1 - Ny * ml0)
    for i in range(nb - 1, -1, -1):
        b = HEADER + BODY * i
        w = _WB * i
        ax, ay, az = P[b + _AXIS], P[b + _AXIS + 1], P[b + _AXIS + 2]
        fl0, fl1, fl2 = W[w + _W_FL], W[w + _W_FL + 1], W[w + _W_FL + 2]
        fa0, fa1, fa2 = W[w + _W_FA], W[w + _W_FA + 1], W[w + _W_FA + 2]
        if P[b + _KIND] == 0.0:
            tau[i] = ax * fa0 + ay * fa1 + az * fa2 + P[b + _ARM] * a[i]
        else:
            tau[i] = ax * fl0 + ay * fl1 + az * fl2 + P[b + _ARM] * a[i]
        lam = int(P[b + _PARENT])
        if lam >= 0:
            # the force on the parent, in its frame: (R f_lin, R f_ang + p x R f_lin)
            R = W[w + _W_R: w + _W_R + 9]
            px, py, pz = W[w + _W_P], W[w + _W_P + 1], W[w + _W_P + 2]
            gl0 = R[0] * fl0 + R[1] * fl1 + R[2] * fl2
            gl1 = R[3] * fl0 + R[4] * fl1 + R[5] * fl2
            gl2 = R[6] * fl0 + R[7] * fl1 + R[8] * fl2
            wl = _WB * lam
            W[wl + _W_FL] += gl0
            W[wl + _W_FL + 1] += gl1
            W[wl + _W_FL + 2] += gl2
            W[wl + _W_FA] += R[0] * fa0 + R[1] * fa1 + R[2] * fa2 + (py * gl2 - pz * gl1)
            W[wl + _W_FA + 1] += R[3] * fa0 + R[4] * fa1 + R[5] * fa2 + (pz * gl0 - px * gl2)
            W[wl + _W_FA + 2] += R[6] * fa0 + R[7] * fa1 + R[8] * fa2 + (px * gl1 - py * gl0)


@njit(**_inline)
def _crba_cholesky(P, nb, W, Cc, M):
    """The joint-space inertia at the placements in ``W``, factored in place: ``M = L L^T``
    (``L`` in the lower triangle). Returns False if it is not positive definite."""
    for i in range(nb):
        b = HEADER + BODY * i
        for k in range(_CB):
            Cc[_CB * i + k] = P[b + _M + k]
        for j in range(nb):
            M[i * nb + j] = 0.0  # bodies on different branches do not couple
    for i in range(nb - 1, -1, -1):
        lam = int(P[HEADER + BODY * i + _PARENT])
        if lam < 0:
            continue
        w, c, cl = _WB * i, _CB * i, _CB * lam
        R = W[w + _W_R: w + _W_R + 9]
        px, py, pz = W[w + _W_P], W[w + _W_P + 1], W[w + _W_P + 2]
        m = Cc[c]
        h0, h1, h2 = Cc[c + 1], Cc[c + 2], Cc[c + 3]
        r0 = R[0] * h0 + R[1] * h1 + R[2] * h2  # R h
        r1 = R[3] * h0 + R[4] * h1 + R[5] * h2
        r2 = R[6] * h0 + R[7] * h1 + R[8] * h2
        Cc[cl] += m
        Cc[cl + 1] += r0 + m * px
        Cc[cl + 2] += r1 + m * py
        Cc[cl + 3] += r2 + m * pz
        # I' = R I R^T + (2 p.Rh + m |p|^2) E - (Rh p^T + p Rh^T) - m p p^T
        d = 2.0 * (px * r0 + py * r1 + pz * r2) + m * (px * px + py * py + pz * pz)
        pv0, pv1, pv2 = px, py, pz
        rv0, rv1, rv2 = r0, r1, r2
        for r in range(3):
            pr = pv0 if r == 0 else (pv1 if r == 1 else pv2)
            rr = rv0 if r == 0 else (rv1 if r == 1 else rv2)
            for s in range(3):
                ps = pv0 if s == 0 else (pv1 if s == 1 else pv2)
                rs = rv0 if s == 0 else (rv1 if s == 1 else rv2)
                acc = 0.0
                for k in range(3):
                    t = R[3 * r] * Cc[c + 4 + k] + R[3 * r + 1] * Cc[c + 7 + k] + R[3 * r + 2] * Cc[c + 10 + k]
                    acc += t * R[3 * s + k]
                acc -= rr * ps + pr * rs + m * pr * ps
                if r == s:
                    acc += d
                Cc[cl + 4 + 3 * r + s] += acc
    for i in range(nb):
        b = HEADER + BODY * i
        c = _CB * i
        ax, ay, az = P[b + _AXIS], P[b + _AXIS + 1], P[b + _AXIS + 2]
        m = Cc[c]
        h0, h1, h2 = Cc[c + 1], Cc[c + 2], Cc[c + 3]
        if P[b + _KIND] == 0.0:  # F = I (0, axis) = (axis x h, I_o axis)
            fl0, fl1, fl2 = ay * h2 - az * h1, az * h0 - ax * h2, ax * h1 - ay * h0
            fa0 = Cc[c + 4] * ax + Cc[c + 5] * ay + Cc[c + 6] * az
            fa1 = Cc[c + 7] * ax + Cc[c + 8] * ay + Cc[c + 9] * az
            fa2 = Cc[c + 10] * ax + Cc[c + 11] * ay + Cc[c + 12] * az
            M[i * nb + i] = ax * fa0 + ay * fa1 + az * fa2 + P[b + _ARM]
        else:  # F = I (axis, 0) = (m axis, h x axis)
            fl0, fl1, fl2 = m * ax, m * ay, m * az
            fa0, fa1, fa2 = h1 * az - h2 * ay, h2 * ax - h0 * az, h0 * ay - h1 * ax
            M[i * nb + i] = ax * fl0 + ay * fl1 + az * fl2 + P[b + _ARM]
        j = i
        lam = int(P[HEADER + BODY * j + _PARENT])
        while lam >= 0:
            w = _WB * j
            R = W[w + _W_R: w + _W_R + 9]
            px, py, pz = W[w + _W_P], W[w + _W_P + 1], W[w + _W_P + 2]
            gl0 = R[0] * fl0 + R[1] * fl1 + R[2] * fl2
            gl1 = R[3] * fl0 + R[4] * fl1 + R[5] * fl2
            gl2 = R[6] * fl0 + R[7] * fl1 + R[8] * fl2
            ga0 = R[0] * fa0 + R[1] * fa1 + R[2] * fa2 + (py * gl2 - pz * gl1)
            ga1 = R[3] * fa0 + R[4] * fa1 + R[5] * fa2 + (pz * gl0 - px * gl2)
            ga2 = R[6] * fa0 + R[7] * fa1 + R[8] * fa2 + (px * gl1 - py * gl0)
            fl0, fl1, fl2, fa0, fa1, fa2 = gl0, gl1, gl2, ga0, ga1, ga2
            j = lam
            bj = HEADER + BODY * j
            ax, ay, az = P[bj + _AXIS], P[bj + _AXIS + 1], P[bj + _AXIS + 2]
            if P[bj + _KIND] == 0.0:
                Mij = ax * fa0 + ay * fa1 + az * fa2
            else:
                Mij = ax * fl0 + ay * fl1 + az * fl2
            M[i * nb + j] = Mij
            M[j * nb + i] = Mij
            lam = int(P[bj + _PARENT])
    for j in range(nb):  # Cholesky, column by column
        d = M[j * nb + j]
        for k in range(j):
            d -= M[j * nb + k] * M[j * nb + k]
        if not d > 0.0:
            return False
        d = np.sqrt(d)
        M[j * nb + j] = d
        for i in range(j + 1, nb):
            s = M[i * nb + j]
            for k in range(j):
                s -= M[i * nb + k] * M[j * nb + k]
            M[i * nb + j] = s / d
    return True


@njit(**_inline)
def _solve(L, nb, y):
    """``y <- (L L^T)^-1 y`` in place."""
    for i in range(nb):
        s = y[i]
        for k in range(i):
            s -= L[i * nb + k] * y[k]
        y[i] = s / L[i * nb + i]
    for i in range(nb - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, nb):
            s -= L[k * nb + i] * y[k]
        y[i] = s / L[i * nb + i]


@njit(**_inline)
def _friction(P, nb, v, u, tau, slope):
    """``tau = u - viscous v - coulomb tanh(v / width)``; ``slope = -dtau/dv`` (diagonal)."""
    width = P[1]
    for i in range(nb):
        b = HEADER + BODY * i
        vis, cou = P[b + _VISC], P[b + _COUL]
        t = u[i] - vis * v[i]
        sl = vis
        if cou != 0.0:
            s = np.tanh(v[i] / width)
            t -= cou * s
            sl += cou / width * (1.0 - s * s)
        tau[i] = t
        slope[i] = sl


@njit(**_inline)
def _accelerations(P, nb, x, u, r, W, Cc, L, q, v, a, tau, slope):
    """Accelerations of row ``r`` into ``a``, the factor of ``M`` into ``L``; False if ``M`` is singular."""
    for i in range(nb):
        q[i] = x[r, i]
        v[i] = x[r, nb + i]
        a[i] = 0.0
    _kinematics(P, nb, q, W)
    _rnea(P, nb, v, a, W, tau)  # the bias b(q, v)
    for i in range(nb):
        a[i] = -tau[i]
    _friction(P, nb, v, u[r], tau, slope)
    for i in range(nb):
        a[i] += tau[i]
    ok = _crba_cholesky(P, nb, W, Cc, L)
    if ok:
        _solve(L, nb, a)
    else:
        for i in range(nb):
            a[i] = np.nan
    return ok


@njit(F_SIG, **_KERNEL)
def tree_f(x, u, t, P, out):
    """``dx/dt = (v, M^-1 (tau - b))`` for every row."""
    nb = int(P[0])
    W = stack_array(_WB * nb, np.float64)
    Cc = stack_array(_CB * nb, np.float64)
    L = stack_array(nb * nb, np.float64)
    q = stack_array(nb, np.float64)
    v = stack_array(nb, np.float64)
    a = stack_array(nb, np.float64)
    tau = stack_array(nb, np.float64)
    slope = stack_array(nb, np.float64)
    for r in range(x.shape[0]):
        _accelerations(P, nb, x, u, r, W, Cc, L, q, v, a, tau, slope)
        for i in range(nb):
            out[r, i] = x[r, nb + i]
            out[r, nb + i] = a[i]


@njit(JAC_SIG, **_KERNEL)
def tree_dfdu(x, u, t, P, out):
    """``d(dx/dt)/du = (0, M^-1)`` for every row."""
    nb = int(P[0])
    W = stack_array(_WB * nb, np.float64)
    Cc = stack_array(_CB * nb, np.float64)
    L = stack_array(nb * nb, np.float64)
    q = stack_array(nb, np.float64)
    y = stack_array(nb, np.float64)
    for r in range(x.shape[0]):
        for i in range(nb):
            q[i] = x[r, i]
        _kinematics(P, nb, q, W)
        ok = _crba_cholesky(P, nb, W, Cc, L)
        for j in range(nb):
            for i in range(nb):
                out[r, i, j] = 0.0
                y[i] = 1.0 if i == j else 0.0
            if ok:
                _solve(L, nb, y)
            for i in range(nb):
                out[r, nb + i, j] = y[i] if ok else np.nan


@njit(JAC_SIG, **_KERNEL)
def tree_dfdx(x, u, t, P, out):
    """``d(dx/dt)/dx = ((0, E), M^-1 (dtau/dx - dID/dx))`` for every row, ``dID/dx`` by the complex step."""
    nb = int(P[0])
    W = stack_array(_WB * nb, np.float64)
    Cc = stack_array(_CB * nb, np.float64)
    L = stack_array(nb * nb, np.float64)
    q = stack_array(nb, np.float64)
    v = stack_array(nb, np.float64)
    a = stack_array(nb, np.float64)
    tau = stack_array(nb, np.float64)
    slope = stack_array(nb, np.float64)
    y = stack_array(nb, np.float64)
    Wc = stack_array(_WB * nb, np.complex128)
    qc = stack_array(nb, np.complex128)
    vc = stack_array(nb, np.complex128)
    ac = stack_array(nb, np.complex128)
    tc = stack_array(nb, np.complex128)
    for r in range(x.shape[0]):
        ok = _accelerations(P, nb, x, u, r, W, Cc, L, q, v, a, tau, slope)
        for i in range(nb):
            for j in range(2 * nb):
                out[r, i, j] = 1.0 if j == nb + i else 0.0
            qc[i] = q[i]
            vc[i] = v[i]
            ac[i] = a[i]
        _kinematics(P, nb, qc, Wc)
        for j in range(2 * nb):
            if j < nb:  # only joint j's own placement depends on q_j
                _body_kinematics(P, j, q[j] + 1j * _COMPLEX_STEP, Wc)
            else:
                vc[j - nb] = v[j - nb] + 1j * _COMPLEX_STEP
            _rnea(P, nb, vc, ac, Wc, tc)
            for i in range(nb):
                y[i] = -tc[i].imag / _COMPLEX_STEP
            if j >= nb:
                y[j - nb] -= slope[j - nb]
                vc[j - nb] = v[j - nb]
            else:
                _body_kinematics(P, j, qc[j], Wc)
            if ok:
                _solve(L, nb, y)
            for i in range(nb):
                out[r, nb + i, j] = y[i] if ok else np.nan
