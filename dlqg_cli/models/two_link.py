"""The rigid two-link manipulator (SPEC section 2; paper eqs. 29-35, Asada & Slotine).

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

from dataclasses import dataclass, field, fields

import numpy as np
from numpy.typing import NDArray

from .base import PlantModel

__all__ = ["TwoLinkParams", "TwoLink"]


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


class TwoLink(PlantModel):
    """Two-link planar arm, vectorised over leading batch axes.

    The output is the full state (``C = I``) unless wrapped by
    :class:`~dlqg_cli.models.base.LinearOutput`.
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

    # -- pieces of the dynamics -------------------------------------------------
    def mass_matrix(self, theta2: NDArray, cos_theta2: NDArray | None = None) -> tuple[NDArray, NDArray, float]:
        """Entries ``M11, M12, M22`` of the inertia matrix (eq. 32)."""
        P = self.params
        c2 = np.cos(theta2) if cos_theta2 is None else cos_theta2
        M22 = P.m2 * P.lc2**2 + P.I2
        M12 = P.m2 * P.l1 * P.lc2 * c2 + M22
        M11 = P.I1_joint + P.m2 * (P.l1**2 + P.lc2**2 + 2 * P.l1 * P.lc2 * c2) + P.I2
        return M11, M12, M22  # M22 is constant: a float broadcasts where an array is needed

    def kinetic_energy(self, x: NDArray) -> NDArray:
        """``(1/2) dtheta' M dtheta``, J; conserved with u = 0, g = 0, no friction."""
        x = np.asarray(x)
        M11, M12, M22 = self.mass_matrix(x[..., 1])
        d1, d2 = x[..., 2], x[..., 3]
        return 0.5 * (M11 * d1**2 + 2 * M12 * d1 * d2 + M22 * d2**2)

    def _friction(self, v: NDArray, i: int) -> tuple[NDArray, NDArray]:
        """Friction torque on joint i and its derivative in the velocity."""
        P = self.params
        s = np.tanh(v / P.coulomb_width)
        torque = P.coulomb[i] * s + P.viscous[i] * v
        slope = P.coulomb[i] / P.coulomb_width * (1 - s**2) + P.viscous[i]
        return torque, slope

    def _gravity_friction(self, x: NDArray) -> tuple[NDArray | float, NDArray | float]:
        """Gravity plus friction torques (G + F of eq. 33); zero terms are skipped."""
        P = self.params
        T1: NDArray | float = 0.0
        T2: NDArray | float = 0.0
        if P.gravity:
            th1 = x[..., 0]
            G2 = P.m2 * P.lc2 * P.gravity * np.cos(th1 + x[..., 1])
            T1 = (P.m1_lc1 + P.m2 * P.l1) * P.gravity * np.cos(th1) + G2
            T2 = G2
        if any(P.coulomb) or any(P.viscous):
            T1 = T1 + self._friction(x[..., 2], 0)[0]
            T2 = T2 + self._friction(x[..., 3], 1)[0]
        return T1, T2

    def _accelerations(self, x: NDArray, u: NDArray):
        """qdd = M^-1 (u - T) and the pieces dfdx reuses (one trigonometric pass)."""
        P = self.params
        d1, d2 = x[..., 2], x[..., 3]
        c2, s2 = np.cos(x[..., 1]), np.sin(x[..., 1])
        M11, M12, M22 = self.mass_matrix(x[..., 1], c2)
        h = P.m2 * P.l1 * P.lc2 * s2
        G1, G2 = self._gravity_friction(x)
        # u - T with T1 = -h d2^2 - 2 h d1 d2 + G1 + F1, T2 = +h d1^2 + G2 + F2 (SPEC erratum 1)
        r1 = u[..., 0] + h * d2 * (d2 + 2 * d1) - G1
        r2 = u[..., 1] - h * d1 * d1 - G2
        inv_det = 1.0 / (M11 * M22 - M12 * M12)
        a, b, c = M22 * inv_det, -M12 * inv_det, M11 * inv_det  # M^-1 = [[a, b], [b, c]]
        return a * r1 + b * r2, b * r1 + c * r2, (a, b, c, h, c2)

    # -- the protocol -----------------------------------------------------------
    def f(self, x: NDArray, u: NDArray, t: float) -> NDArray:
        # The hot loop of every stage: no temporaries it can avoid (the
        # Monte-Carlo simulation spends most of its time here).
        x = np.asarray(x)
        u = np.asarray(u)
        q1, q2, _ = self._accelerations(x, u)
        out = np.empty(np.broadcast_shapes(x.shape, u.shape[:-1] + (4,)), dtype=np.result_type(x, u, float))
        out[..., 0] = x[..., 2]
        out[..., 1] = x[..., 3]
        out[..., 2] = q1
        out[..., 3] = q2
        return out

    def g(self, x: NDArray, t: float) -> NDArray:
        return np.array(x, copy=True)

    def dgdx(self, x: NDArray, t: float) -> NDArray:
        x = np.asarray(x)
        return np.broadcast_to(np.eye(4), x.shape[:-1] + (4, 4)).copy()

    def _minv(self, x: NDArray):
        M11, M12, M22 = self.mass_matrix(x[..., 1])
        det = M11 * M22 - M12**2
        return M22 / det, -M12 / det, M11 / det  # entries of the symmetric M^-1

    def dfdu(self, x: NDArray, u: NDArray, t: float) -> NDArray:
        x = np.asarray(x, dtype=float)
        a, b, c = self._minv(x)
        out = np.zeros(np.broadcast_shapes(x.shape[:-1], np.shape(u)[:-1]) + (4, 2))
        out[..., 2, 0], out[..., 2, 1] = a, b
        out[..., 3, 0], out[..., 3, 1] = b, c
        return out

    def dfdx(self, x: NDArray, u: NDArray, t: float) -> NDArray:
        # qdd_x = M^-1 (-dT/dx - dM/dx qdd), M depending on th2 only; written
        # out entry by entry (the optimiser calls this on every RK4 stage)
        P = self.params
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        q1, q2, (a, b, c, h, c2) = self._accelerations(x, u)
        d1, d2 = x[..., 2], x[..., 3]
        dh = P.m2 * P.l1 * P.lc2 * c2

        # rows of -dT/dx - dM/dx qdd, columns (th1, th2, d1, d2); dM11 = -2h, dM12 = -h
        r1 = [0.0, dh * d2 * (d2 + 2 * d1) + h * (2 * q1 + q2), 2 * h * d2, 2 * h * (d1 + d2)]
        r2 = [0.0, h * q1 - dh * d1 * d1, -2 * h * d1, 0.0]
        if P.gravity:
            th1 = x[..., 0]
            dG2 = -P.m2 * P.lc2 * P.gravity * np.sin(th1 + x[..., 1])  # = dG2/dth1 = dG2/dth2 = dG1/dth2
            r1[0] = (P.m1_lc1 + P.m2 * P.l1) * P.gravity * np.sin(th1) - dG2
            r1[1] = r1[1] - dG2
            r2[0] = -dG2
            r2[1] = r2[1] - dG2
        if any(P.coulomb) or any(P.viscous):
            r1[2] = r1[2] - self._friction(d1, 0)[1]
            r2[3] = r2[3] - self._friction(d2, 1)[1]
        J = np.zeros(shape + (4, 4))
        J[..., 0, 2] = 1.0
        J[..., 1, 3] = 1.0
        for col in range(4):
            J[..., 2, col] = a * r1[col] + b * r2[col]
            J[..., 3, col] = b * r1[col] + c * r2[col]
        return J
