"""The rigid two-link manipulator (docs/mathematics.md section 2; paper eqs. 29-35, Asada & Slotine).

State ``x = (theta1, theta2, dtheta1, dtheta2)``, input ``u`` = joint torques.

Coulomb friction ``c sgn(v)`` is not differentiable at ``v = 0``, so the model
uses the smooth sign ``tanh(v / coulomb_width)``: it equals ``sgn(v)`` to
within 1e-4 once ``|v| > 5 coulomb_width`` (default width 0.01 rad/s) and
keeps every Jacobian finite. Near zero velocity it acts as a viscous damper
of slope ``c / width``, which makes the ODE stiff: the fixed RK4 step ``h``
must satisfy roughly ``h (c / width) / M_ii < 2.7`` (RK4's stability limit on
the real axis), so a narrower width needs more ``substeps``. The IBM 7535 B 04
has no friction, so its results do not depend on this choice.
"""

from __future__ import annotations

import math
import types
from dataclasses import dataclass, field, fields

import numpy as np
from numpy.typing import NDArray

from .base import PlantModel

__all__ = ["TwoLinkParams", "TwoLink", "param_vector", "accelerations", "jacobian_rows"]


@dataclass(frozen=True)
class TwoLinkParams:
    """Physical parameters; the defaults are the IBM 7535 B 04 (paper eq. 35).

    Attributes
    ----------
    l1 : float
        Length of link 1, m.
    l2 : float
        Length of link 2, m (kinematics only; the dynamics need ``lc2``).
    lc2 : float
        Joint 2 to the centre of mass of link 2, m.
    m2 : float
        Mass of link 2, kg.
    I1_joint : float
        ``m1 lc1^2 + I1``: inertia of link 1 about joint 1, kg m^2.
    I2 : float
        Inertia of link 2 about its centre of mass, kg m^2.
    m1_lc1 : float
        ``m1 lc1``, kg m; enters only the gravity torque.
    gravity : float
        Acceleration of gravity in the plane of motion, m/s^2 (0: horizontal).
    coulomb : tuple of float, length 2
        Coulomb friction torques ``c1, c2``, N m.
    viscous : tuple of float, length 2
        Viscous friction coefficients ``v1, v2``, N m s/rad.
    coulomb_width : float
        Velocity scale of the smooth sign ``tanh(v / width)``, rad/s.
    """

    l1: float = 0.4
    l2: float = 0.25
    lc2: float = 0.161
    m2: float = 21.0
    I1_joint: float = 1.6
    I2: float = 0.273
    m1_lc1: float = 0.0
    gravity: float = 0.0
    coulomb: tuple[float, float] = (0.0, 0.0)
    viscous: tuple[float, float] = (0.0, 0.0)
    coulomb_width: float = 0.01

    # Units of each parameter, for the config reference and error messages.
    units: dict = field(
        default_factory=lambda: {
            "l1": "m", "l2": "m", "lc2": "m", "m2": "kg", "I1_joint": "kg m^2",
            "I2": "kg m^2", "m1_lc1": "kg m", "gravity": "m/s^2", "coulomb": "N m",
            "viscous": "N m s/rad", "coulomb_width": "rad/s",
        },
        init=False, repr=False, compare=False,
    )

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls) if f.init)


# ---------------------------------------------------------------------------
# The dynamics as elementwise functions of scalars or arrays. numpy runs them
# on whole batches (TwoLink below); numba compiles the very same functions for
# the compiled loops (models/compiled.py); _on_floats rebinds accelerations to
# math's functions for one point on Python floats. So they use only arithmetic
# and np.sin/cos/tanh, call only each other, and branch only on parameters.
# ---------------------------------------------------------------------------
PARAM_ORDER = ("l1", "lc2", "m2", "I1_joint", "I2", "m1_lc1", "gravity",
               "coulomb1", "coulomb2", "viscous1", "viscous2", "coulomb_width")
"""Layout of :func:`param_vector` (``l2`` enters kinematics only)."""


def param_vector(P: TwoLinkParams) -> NDArray:
    """The parameters as the float vector the elementwise functions read, shape (12,)."""
    v = np.array([P.l1, P.lc2, P.m2, P.I1_joint, P.I2, P.m1_lc1, P.gravity,
                  P.coulomb[0], P.coulomb[1], P.viscous[0], P.viscous[1], P.coulomb_width], dtype=float)
    v.setflags(write=False)
    return v


def mass_matrix(p, c2):
    """Entries ``M11, M12, M22`` of the inertia matrix (eq. 32) at ``cos(theta2) = c2``."""
    l1, lc2, m2 = p[0], p[1], p[2]
    M22 = m2 * lc2**2 + p[4]
    M12 = m2 * l1 * lc2 * c2 + M22
    M11 = p[3] + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c2) + p[4]
    return M11, M12, M22  # M22 is constant: a float broadcasts where an array is needed


def inverse_mass_matrix(M11, M12, M22):
    """Entries ``a, b, c`` of the symmetric ``M^-1 = [[a, b], [b, c]]``."""
    inv_det = 1.0 / (M11 * M22 - M12 * M12)
    return M22 * inv_det, -M12 * inv_det, M11 * inv_det


def accelerations(p, th1, th2, d1, d2, u1, u2):
    """``qdd = M^-1 (u - T)`` and the pieces :func:`jacobian_rows` reuses.

    Returns ``(qdd1, qdd2, (a, b, c, h, c2, s_1, s_2))``: ``a, b, c`` the
    entries of ``M^-1``, ``h = m2 l1 lc2 sin(theta2)``, ``c2 = cos(theta2)``
    and ``s_i`` the smooth signs of the joint velocities (0 without Coulomb
    friction). Gravity and friction terms are skipped when zero.
    """
    c2, s2 = np.cos(th2), np.sin(th2)
    M11, M12, M22 = mass_matrix(p, c2)
    h = p[2] * p[0] * p[1] * s2
    G1 = 0.0
    G2 = 0.0
    if p[6] != 0.0:
        G2 = p[2] * p[1] * p[6] * np.cos(th1 + th2)
        G1 = (p[5] + p[2] * p[0]) * p[6] * np.cos(th1) + G2
    s_1 = 0.0
    s_2 = 0.0
    if p[7] != 0.0 or p[8] != 0.0 or p[9] != 0.0 or p[10] != 0.0:
        s_1 = np.tanh(d1 / p[11])
        s_2 = np.tanh(d2 / p[11])
        G1 = G1 + p[7] * s_1 + p[9] * d1
        G2 = G2 + p[8] * s_2 + p[10] * d2
    # u - T with T1 = -h d2^2 - 2 h d1 d2 + G1 + F1, T2 = +h d1^2 + G2 + F2 (docs/mathematics.md erratum 1)
    r1 = u1 + h * d2 * (d2 + 2 * d1) - G1
    r2 = u2 - h * d1 * d1 - G2
    a, b, c = inverse_mass_matrix(M11, M12, M22)
    return a * r1 + b * r2, b * r1 + c * r2, (a, b, c, h, c2, s_1, s_2)


def jacobian_rows(p, th1, th2, d1, d2, q1, q2, pieces):
    """Rows 3 and 4 of ``df/dx`` from :func:`accelerations`' output.

    ``qdd_x = M^-1 (-dT/dx - dM/dx qdd)``, ``M`` depending on ``theta2`` only
    (``dM11 = -2h``, ``dM12 = -h``). Returns the 8 entries
    ``J[2, 0..3], J[3, 0..3]`` (rows 1-2 of ``df/dx`` are constant).
    """
    a, b, c, h, c2, s_1, s_2 = pieces
    dh = p[2] * p[0] * p[1] * c2
    # columns (th1, th2, d1, d2) of -dT/dx - dM/dx qdd
    r10 = 0.0
    r11 = dh * d2 * (d2 + 2 * d1) + h * (2 * q1 + q2)
    r12 = 2 * h * d2
    r13 = 2 * h * (d1 + d2)
    r20 = 0.0
    r21 = h * q1 - dh * d1 * d1
    r22 = -2 * h * d1
    r23 = 0.0
    if p[6] != 0.0:
        dG2 = -p[2] * p[1] * p[6] * np.sin(th1 + th2)  # = dG2/dth1 = dG2/dth2 = dG1/dth2
        r10 = (p[5] + p[2] * p[0]) * p[6] * np.sin(th1) - dG2
        r11 = r11 - dG2
        r20 = -dG2
        r21 = r21 - dG2
    if p[7] != 0.0 or p[8] != 0.0 or p[9] != 0.0 or p[10] != 0.0:
        r12 = r12 - (p[7] / p[11] * (1 - s_1 * s_1) + p[9])
        r23 = r23 - (p[8] / p[11] * (1 - s_2 * s_2) + p[10])
    return (a * r10 + b * r20, a * r11 + b * r21, a * r12 + b * r22, a * r13 + b * r23,
            b * r10 + c * r20, b * r11 + c * r21, b * r12 + c * r22, b * r13 + c * r23)


def _on_floats(fn):
    """``fn`` (written with ``np.cos``, ``np.sin``, ``np.tanh``) as the same code bound to math's,
    for Python floats: a scalar ufunc call costs more than the arithmetic. math's round as libm does,
    as in the compiled kernels; numpy's match libm's except its tanh and, on some CPUs, cos and
    sin. The functions ``fn`` calls (:func:`mass_matrix`, :func:`inverse_mass_matrix`) use no
    numpy (tested)."""
    g = types.FunctionType(fn.__code__, {**fn.__globals__, "np": math}, f"{fn.__name__}_of_floats")
    g.__qualname__ = g.__name__
    return g


_accelerations_of_floats = _on_floats(accelerations)


class TwoLink(PlantModel):
    """Two-link planar arm, vectorised over leading batch axes.

    The output is the full state (``C = I``) unless wrapped by
    :class:`~dlqg_cli.models.base.LinearOutput`. The dynamics are the
    elementwise functions :func:`accelerations` and :func:`jacobian_rows`,
    which numpy evaluates on arrays here, numba compiles for the compiled
    loops (:func:`~dlqg_cli.models.compiled.kernels_of`) and ``_f_floats``
    runs on Python floats: one implementation for all three.
    """

    n, m, p = 4, 2, 4
    state_names = ("theta1", "theta2", "dtheta1", "dtheta2")
    state_units = ("rad", "rad", "rad/s", "rad/s")
    input_names = ("u1", "u2")
    input_units = ("N m", "N m")
    output_names = state_names
    output_units = state_units

    def __init__(self, params: TwoLinkParams | None = None):
        self.params = params or TwoLinkParams()
        self.param_vector = param_vector(self.params)
        self._param_floats = self.param_vector.tolist()  # for _f_floats

    # -- pieces of the dynamics -------------------------------------------------
    def mass_matrix(self, theta2: NDArray, cos_theta2: NDArray | None = None) -> tuple[NDArray, NDArray, float]:
        """Entries ``M11, M12, M22`` of the inertia matrix (eq. 32)."""
        c2 = np.cos(theta2) if cos_theta2 is None else cos_theta2
        return mass_matrix(self.param_vector, c2)

    def kinetic_energy(self, x: NDArray) -> NDArray:
        """``(1/2) dtheta' M dtheta``, J; conserved with u = 0, g = 0, no friction."""
        x = np.asarray(x)
        M11, M12, M22 = self.mass_matrix(x[..., 1])
        d1, d2 = x[..., 2], x[..., 3]
        return 0.5 * (M11 * d1**2 + 2 * M12 * d1 * d2 + M22 * d2**2)

    def _accelerations(self, x: NDArray, u: NDArray):
        return accelerations(self.param_vector, x[..., 0], x[..., 1], x[..., 2], x[..., 3],
                             u[..., 0], u[..., 1])

    # -- the protocol -----------------------------------------------------------
    def f(self, x: NDArray, u: NDArray, t: float) -> NDArray:
        # The hot loop of the numpy stages: no temporaries it can avoid.
        x = np.asarray(x)
        u = np.asarray(u)
        q1, q2, _ = self._accelerations(x, u)
        out = np.empty(np.broadcast_shapes(x.shape, u.shape[:-1] + (4,)), dtype=np.result_type(x, u, float))
        out[..., 0] = x[..., 2]
        out[..., 1] = x[..., 3]
        out[..., 2] = q1
        out[..., 3] = q2
        return out

    def _f_floats(self, x: list, u: list) -> tuple:
        """``f`` at one point on Python floats, with the compiled kernels' bits."""
        th1, th2, d1, d2 = x
        try:
            q1, q2, _ = _accelerations_of_floats(self._param_floats, th1, th2, d1, d2, *u)
        except (ValueError, ZeroDivisionError):  # math refuses cos(inf), floats 1 / 0: numpy's NaN, inf
            return tuple(self.f(np.array(x), np.array(u), 0.0).tolist())
        return d1, d2, q1, q2

    def g(self, x: NDArray, t: float) -> NDArray:
        return np.array(x, copy=True)

    def dgdx(self, x: NDArray, t: float) -> NDArray:
        x = np.asarray(x)
        return np.broadcast_to(np.eye(4), x.shape[:-1] + (4, 4)).copy()

    def dfdu(self, x: NDArray, u: NDArray, t: float) -> NDArray:
        x = np.asarray(x, dtype=float)
        M11, M12, M22 = self.mass_matrix(x[..., 1])
        a, b, c = inverse_mass_matrix(M11, M12, M22)
        out = np.zeros(np.broadcast_shapes(x.shape[:-1], np.shape(u)[:-1]) + (4, 2))
        out[..., 2, 0], out[..., 2, 1] = a, b
        out[..., 3, 0], out[..., 3, 1] = b, c
        return out

    def dfdx(self, x: NDArray, u: NDArray, t: float) -> NDArray:
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        q1, q2, pieces = self._accelerations(x, u)
        rows = jacobian_rows(self.param_vector, x[..., 0], x[..., 1], x[..., 2], x[..., 3], q1, q2, pieces)
        J = np.zeros(shape + (4, 4))
        J[..., 0, 2] = 1.0
        J[..., 1, 3] = 1.0
        for col in range(4):
            J[..., 2, col] = rows[col]
            J[..., 3, col] = rows[4 + col]
        return J
