"""Bang-bang switching structures: how a coarse solution seeds a finer grid.

``_Switching`` holds per input the bound levels and continuous switch times of a scaled
bang-bang input and maps them to an input on any grid; ``_SwitchNLP`` is the time-optimal
program in those few variables.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .engine import _Eval
from .transcription import _NLP


class _Switching:
    """A bang-bang structure: per input, the bound levels and the switch times.

    ``v_k = L_0 + sum_j (L_j - L_{j-1}) clip(k + 1 - sigma_j, 0, 1)`` on
    interval k (times in units of the interval, in [0, N]): between switches
    the input sits on a bound, and the interval holding a switch takes the
    mean of the two levels, weighted by the time spent on each."""

    def __init__(self, N: int, levels: list[list[float]], sigma: list[list[float]]):
        self.N = N
        self.levels = levels
        self.sigma0 = sigma
        self.sizes = [len(sg) for sg in sigma]
        self.J = int(sum(self.sizes))

    @staticmethod
    def extract(v: NDArray, N: int, fractions: NDArray | None = None) -> "_Switching | None":
        """The structure of a scaled input v (Nv, m) on Nv equal intervals, mapped to N intervals
        (at the instants ``fractions`` of t_f, if given: a switch keeps its time); None unless
        every input is bang-bang with at most one interior interval per switch."""
        Nv, m = v.shape
        on = 1.0 - 1e-7
        levels: list[list[float]] = []
        sigma: list[list[float]] = []
        for i in range(m):
            x = v[:, i]
            sat = np.abs(x) >= on
            if not sat.any():
                return None
            sign = np.sign(x)
            lv: list[float] = []
            sg: list[float] = []
            k = 0
            while k < Nv:
                if sat[k]:
                    level = float(sign[k])
                    if not lv:
                        lv.append(level)
                    elif level != lv[-1]:
                        lv.append(level)
                        sg.append(float(k))  # a switch exactly at an interval boundary
                    k += 1
                    continue
                # an interior interval: a switch between the neighbouring levels
                j = k
                while j < Nv and not sat[j]:
                    j += 1
                if j - k > 1:
                    return None  # a singular arc or an unresolved structure
                before = lv[-1] if lv else (-float(sign[j]) if j < Nv else None)
                after = float(sign[j]) if j < Nv else (-before if before is not None else None)
                if before is None or after is None or before == after:
                    return None
                theta = (x[k] - after) / (before - after)  # fraction of the interval at 'before'
                if not lv:
                    lv.append(before)
                lv.append(after)
                sg.append(k + float(np.clip(theta, 0.0, 1.0)))
                k = j
            levels.append(lv)
            sigma.append([s_ * N / Nv if fractions is None else float(np.interp(s_ / Nv, fractions, np.arange(N + 1)))
                          for s_ in sg])
        return _Switching(N, levels, sigma)

    # A sharp switch makes v(sigma) piecewise linear, with kinks where a switch crosses an
    # interval boundary, which stall a quasi-Newton SQP: the switch is smoothed into a ramp of
    # ``width`` intervals (same time-integral), which makes v(sigma) C^1. ``sharp=True`` gives
    # the unsmoothed input, whose only interior intervals hold a switch (Newton's start).
    width = 0.1  # 0.1 - 0.25 measured best on the IBM robot (N = 20, 100); 1.0 stalls later

    @classmethod
    def _G(cls, x: NDArray, w: float | None = None) -> NDArray:
        w = cls.width if w is None else w
        if w == 0.0:  # the sharp switch: its interval takes the time-weighted mean of the two levels
            return np.maximum(x, 0.0)
        return np.where(x <= -0.5 * w, 0.0, np.where(x >= 0.5 * w, x, (x + 0.5 * w) ** 2 / (2 * w)))

    @classmethod
    def _H(cls, x: NDArray) -> NDArray:
        w = cls.width
        return np.clip((x + 0.5 * w) / w, 0.0, 1.0)

    def inputs(self, sig: NDArray, sharp: bool = False) -> NDArray:
        """Scaled input (N, m) for the switch times ``sig`` (J,): smoothed (a ramp of
        ``width`` intervals per switch), or with ``sharp`` the exact bang-bang input, in
        which only the interval holding a switch leaves the bounds."""
        w = 0.0 if sharp else None
        N = self.N
        k = np.arange(N, dtype=float)
        v = np.empty((N, len(self.levels)))
        pos = 0
        for i, lv in enumerate(self.levels):
            col = np.full(N, lv[0])
            for j in range(1, len(lv)):
                col += (lv[j] - lv[j - 1]) * (self._G(k + 1.0 - sig[pos], w) - self._G(k - sig[pos], w))
                pos += 1
            v[:, i] = np.clip(col, -1.0, 1.0)
        return v

    def jacobian(self, sig: NDArray) -> NDArray:
        """d v.ravel() / d sig, shape (N m, J)."""
        N, m = self.N, len(self.levels)
        k = np.arange(N, dtype=float)
        D = np.zeros((N, m, self.J))
        pos = 0
        for i, lv in enumerate(self.levels):
            for j in range(1, len(lv)):
                D[:, i, pos] = -(lv[j] - lv[j - 1]) * (self._H(k + 1.0 - sig[pos]) - self._H(k - sig[pos]))
                pos += 1
        return D.reshape(N * m, self.J)


class _SwitchNLP:
    """Time-optimal program in switch times: z = (sigma / r (J,), tau).

    ``r`` (fine intervals per unit of z) keeps the switch times of order one on every grid:
    in fine intervals they grow like N, and a quasi-Newton SQP, whose first step treats every
    variable alike (B = I), stops early far above the optimal t_f (IBM robot, N = 1600: 3e-4
    above it after 5 iterations)."""

    def __init__(self, base: _NLP, structure: _Switching, r: float = 1.0):
        self.base = base
        self.ctx = base.ctx
        self.N = base.N
        self.st = structure
        self.t_ref = base.t_ref
        self.r = float(r)
        J = structure.J
        self.nz = J + 1
        self.lo = np.concatenate([np.zeros(J), [1e-6]])
        self.hi = np.concatenate([np.full(J, float(base.N) / self.r), [np.inf]])
        # ordering of the switches of each input: sigma_{j+1} - sigma_j >= 0
        rows = []
        pos = 0
        for size in structure.sizes:
            for j in range(size - 1):
                r_ = np.zeros(self.nz)
                r_[pos + j], r_[pos + j + 1] = -1.0, 1.0
                rows.append(r_)
            pos += size
        self.order = np.array(rows).reshape(-1, self.nz)
        self.brows = bool(base.brows) or self.order.shape[0] > 0

    objective, gradient = _NLP.objective, _NLP.gradient  # the scaled final time, also its last unknown

    def pack(self, sig: NDArray, tau: float) -> NDArray:
        return np.concatenate([np.asarray(sig, float) / self.r, [tau]])

    def to_time_z(self, z: NDArray, sharp: bool = False) -> NDArray:
        """The point of the time-optimal transcription on all inputs (see :meth:`_Switching.inputs`)."""
        return np.concatenate([self.st.inputs(z[:-1] * self.r, sharp).ravel(), z[-1:]])

    def unpack(self, z: NDArray) -> tuple[NDArray, float]:
        return self.base.unpack(self.to_time_z(z))

    def t_f(self, z: NDArray) -> float:
        return float(z[-1] * self.t_ref)

    def _chain(self, Jw: NDArray, z: NDArray) -> NDArray:
        D = self.st.jacobian(z[:-1] * self.r) * self.r
        nv = self.base.nv
        return np.concatenate([Jw[:, :nv] @ D, Jw[:, nv:]], axis=1)

    def ceq(self, ev: _Eval) -> NDArray:
        return self.base.ceq(ev)

    def jeq(self, ev: _Eval, z: NDArray | None = None) -> NDArray:
        return self._chain(self.base.jeq(ev), z)

    def cin(self, ev: _Eval, z: NDArray | None = None) -> NDArray:
        parts = [self.order @ z] if self.order.shape[0] else []
        if self.base.brows:
            parts.append(self.base.cin(ev))
        return np.concatenate(parts) if parts else np.zeros(0)

    def jin(self, ev: _Eval, z: NDArray | None = None) -> NDArray:
        parts = [self.order] if self.order.shape[0] else []
        if self.base.brows:
            parts.append(self._chain(self.base.jin(ev), z))
        return np.concatenate(parts) if parts else np.zeros((0, self.nz))
