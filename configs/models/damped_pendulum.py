"""An example user model: a damped pendulum driven by a torque (docs/models.md explains each part).

``configs/models/pendulum.toml`` loads it with ``kind = "damped_pendulum:pendulum"``:
the loader finds the module on ``sys.path`` or next to the config file. Every
other key of ``[model]`` is passed to the factory as a keyword argument::

    [model]
    kind = "damped_pendulum:pendulum"
    mass = 1.0       # kg, point mass at the end of the rod
    length = 0.5     # m
    damping = 0.05   # N m s/rad, viscous friction at the pivot
    gravity = 9.81   # m/s^2

State ``x = (theta, omega)`` (angle from the downward vertical, angular
rate), input ``u = (torque,)``, output ``y = (theta,)``. Only ``f`` and ``g``
are written; :class:`~dlqg_cli.models.PlantModel` supplies the Jacobians by
the complex step, so ``f`` uses only analytic numpy operations.
"""

from __future__ import annotations

import math

import numpy as np

from dlqg_cli.models import PlantModel

__all__ = ["DampedPendulum", "pendulum"]


def _number(name: str, value: object, *, positive: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if positive and not value > 0:
        raise ValueError(f"{name} must be positive, got {value!r}")
    if not positive and value < 0:
        raise ValueError(f"{name} must be non-negative, got {value!r}")
    return float(value)


class DampedPendulum(PlantModel):
    """``ml^2 dw/dt = -m g l sin(theta) - d w + u``.

    Parameters
    ----------
    mass : float
        Point mass, kg (> 0).
    length : float
        Rod length, m (> 0).
    damping : float
        Viscous friction coefficient at the pivot, N m s/rad (>= 0).
    gravity : float
        Acceleration of gravity, m/s^2 (>= 0).
    """

    n, m, p = 2, 1, 1
    state_names = ("theta", "omega")
    state_units = ("rad", "rad/s")
    input_names = ("torque",)
    input_units = ("N m",)
    output_names = ("theta",)
    output_units = ("rad",)

    def __init__(self, mass: float = 1.0, length: float = 1.0, damping: float = 0.1, gravity: float = 9.81):
        self.mass = _number("mass", mass, positive=True)
        self.length = _number("length", length, positive=True)
        self.damping = _number("damping", damping, positive=False)
        self.gravity = _number("gravity", gravity, positive=False)
        # dw/dt = -k sin(theta) - d w + b u; checked here so that f never overflows at sane states
        inertia = self.mass * self.length**2
        self._k, self._d, self._b = self.gravity / self.length, self.damping / inertia, 1.0 / inertia
        if not (inertia > 0 and all(map(math.isfinite, (inertia, self._k, self._d, self._b)))):
            raise ValueError(
                f"mass {mass!r}, length {length!r}, damping {damping!r} and gravity {gravity!r} "
                "give a model outside the float range"
            )

    def f(self, x, u, t):
        x, u = np.asarray(x), np.asarray(u)
        theta, omega = x[..., 0], x[..., 1]
        domega = -self._k * np.sin(theta) - self._d * omega + self._b * u[..., 0]
        # x and u may carry different (broadcastable) batch shapes, e.g. in the Jacobians
        return np.stack(np.broadcast_arrays(omega, domega), axis=-1)

    def g(self, x, t):
        return np.asarray(x)[..., :1]


def pendulum(**params: float) -> DampedPendulum:
    """The factory named in the config: keyword arguments are the ``[model]`` keys."""
    return DampedPendulum(**params)
