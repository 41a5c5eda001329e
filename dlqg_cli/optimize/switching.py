"""Bang-bang switching structures (:class:`_Switching`) and the time-optimal program in their
switch times (:class:`_SwitchNLP`): how a coarse solution seeds a finer grid.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .engine import _Eval
from .transcription import _NLP


class _Switching:
    """A bang-bang structure: per input, the bound levels and the switch times.

    ``v_k = L_0 + sum_j (L_j - L_{j-1}) clip(k + 1 - sigma_j, 0, 1)`` on interval k (times in
    units of the interval, in [0, N]): between switches the input sits on a bound, and the
    interval holding a switch takes the mean of the two levels, weighted by the time spent on each."""

    def __init__(self, N: int, levels: list[list[float]], sigma: list[list[float]]):
        self.N = N
        self.levels = levels
        self.sigma0 = sigma
        self.J = sum(len(sg) for sg in sigma)
        # per switch, in the order of sigma: its input and the change of level
        self.input = np.array([i for i, lv in enumerate(levels) for _ in lv[1:]], dtype=int)
        self.step = np.array([b - a for lv in levels for a, b in zip(lv, lv[1:])])

    @staticmethod
    def extract(v: NDArray, N: int, fractions: NDArray | None = None) -> "_Switching | None":
        """The structure of a scaled input v (Nv, m) on Nv >= 2 equal intervals, mapped to N intervals
        (at the instants ``fractions`` of t_f, if given: a switch keeps its time); None unless
        every input is bang-bang with at most one interior interval per switch."""
        Nv, m = v.shape
        sat = np.abs(v) >= 1.0 - 1e-7
        sign = np.sign(v)
        levels: list[list[float]] = []
        sigma: list[list[float]] = []
        for i in range(m):  # (an input never on a bound gives None at k = 0: two interior intervals)
            # the first level: the first interval's, or (a switch inside it) the opposite of the second's
            lv = [float(sign[0, i]) if sat[0, i] else -float(sign[1, i])]
            sg: list[float] = []
            for k in range(Nv):
                if sat[k, i]:
                    if sign[k, i] != lv[-1]:
                        lv.append(float(sign[k, i]))
                        sg.append(float(k))  # a switch exactly at an interval boundary
                    continue
                # an interior interval: a switch between the neighbouring levels (the next interval
                # is then on the later level and adds nothing)
                if k + 1 < Nv and not sat[k + 1, i]:
                    return None  # a singular arc or an unresolved structure
                after = float(sign[k + 1, i]) if k + 1 < Nv else -lv[-1]
                if lv[-1] == after:
                    return None
                theta = (v[k, i] - after) / (lv[-1] - after)  # fraction of the interval at the level before
                lv.append(after)
                sg.append(k + float(np.clip(theta, 0.0, 1.0)))
            levels.append(lv)
            sigma.append([s_ * N / Nv if fractions is None else float(np.interp(s_ / Nv, fractions, np.arange(N + 1)))
                          for s_ in sg])
        return _Switching(N, levels, sigma)

    # A sharp switch makes v(sigma) piecewise linear, with kinks where a switch crosses an
    # interval boundary, which stall a quasi-Newton SQP: the switch is smoothed into a ramp of
    # ``width`` intervals (same time-integral), which makes v(sigma) C^1. ``sharp=True`` gives
    # the unsmoothed input, whose only interior intervals hold a switch (Newton's start).
    width = 0.1  # 0.1 - 0.25 measured best on the IBM robot (N = 20, 100); 1.0 stalls later

    @staticmethod
    def _G(x: NDArray, w: float) -> NDArray:
        """Time on the new level x intervals after a switch: the integral of its step, ramped over w intervals."""
        if w == 0.0:  # the sharp switch: its interval takes the time-weighted mean of the two levels
            return np.maximum(x, 0.0)
        return np.where(x <= -0.5 * w, 0.0, np.where(x >= 0.5 * w, x, (x + 0.5 * w) ** 2 / (2 * w)))

    @staticmethod
    def _H(x: NDArray, w: float) -> NDArray:
        """d _G / dx."""
        return np.clip((x + 0.5 * w) / w, 0.0, 1.0)

    def inputs(self, sig: NDArray, sharp: bool = False) -> NDArray:
        """Scaled input (N, m) for the switch times ``sig`` (J,): smoothed, or with ``sharp`` exactly bang-bang."""
        w = 0.0 if sharp else self.width
        k = np.arange(self.N, dtype=float)[:, None]  # intervals (rows) by switches (columns)
        v = np.tile([lv[0] for lv in self.levels], (self.N, 1))
        np.add.at(v, (slice(None), self.input), self.step * (self._G(k + 1.0 - sig, w) - self._G(k - sig, w)))
        return np.clip(v, -1.0, 1.0)  # (np.add.at: the switches of one input added in their order)

    def jacobian(self, sig: NDArray) -> NDArray:
        """d v.ravel() / d sig of the smoothed input, shape (N m, J)."""
        k, w = np.arange(self.N, dtype=float)[:, None], self.width
        D = np.zeros((self.N, len(self.levels), self.J))
        D[:, self.input, np.arange(self.J)] = -self.step * (self._H(k + 1.0 - sig, w) - self._H(k - sig, w))
        return D.reshape(self.N * len(self.levels), self.J)


class _SwitchNLP:
    """Time-optimal program in switch times: z = (sigma / r (J,), tau).

    ``r`` (fine intervals per unit of z) keeps the switch times of order one on every grid:
    in fine intervals they grow like N, and a quasi-Newton SQP, whose first step treats every
    variable alike (B = I), stops early far above the optimal t_f (IBM robot, N = 1600: 3e-4
    above it after 5 iterations). Only :func:`~.sqp._sqp` solves it, which passes ``z`` to
    ``jeq``, ``cin`` and ``jin``."""

    def __init__(self, base: _NLP, structure: _Switching, r: float = 1.0):
        self.base = base
        self.ctx = base.ctx
        self.st = structure
        self.r = float(r)
        J = structure.J
        self.lo, self.hi = np.append(np.zeros(J), 1e-6), np.append(np.full(J, base.N / self.r), np.inf)
        # ordering of the switches of each input: row p says sigma_{p+1} - sigma_p >= 0
        pairs = np.flatnonzero(np.diff(structure.input) == 0)
        self.order = (np.eye(J + 1, k=1) - np.eye(J + 1))[pairs]
        self.brows = bool(base.brows) or pairs.size > 0
        self.ceq, self.t_f = base.ceq, base.t_f  # the terminal equality and t_f = tau t_ref alike

    objective, gradient = _NLP.objective, _NLP.gradient  # the scaled final time, also its last unknown

    def to_time_z(self, z: NDArray, sharp: bool = False) -> NDArray:
        """The point of the time-optimal transcription on all inputs (see :meth:`_Switching.inputs`)."""
        return np.concatenate([self.st.inputs(z[:-1] * self.r, sharp).ravel(), z[-1:]])

    def unpack(self, z: NDArray) -> tuple[NDArray, float]:
        return self.base.unpack(self.to_time_z(z))

    def _chain(self, Jw: NDArray, z: NDArray) -> NDArray:
        """The chain rule through :meth:`_Switching.jacobian`: rows over the base's z, to rows over z."""
        nv = self.base.nv
        return np.concatenate([Jw[:, :nv] @ (self.st.jacobian(z[:-1] * self.r) * self.r), Jw[:, nv:]], axis=1)

    def jeq(self, ev: _Eval, z: NDArray) -> NDArray:
        return self._chain(self.base.jeq(ev), z)

    # without state bounds the base's rows are empty: (0,) and (0, nz)
    def cin(self, ev: _Eval, z: NDArray) -> NDArray:
        return np.concatenate([self.order @ z, self.base.cin(ev)])

    def jin(self, ev: _Eval, z: NDArray) -> NDArray:
        return np.concatenate([self.order, self._chain(self.base.jin(ev), z)])
