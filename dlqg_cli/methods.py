"""The compensator design methods and estimators (docs/mathematics.md 5.6, 5.8), and the fields of
a timed law, in a module light enough for the CLI to import."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from numpy.typing import NDArray

METHODS: tuple[str, ...] = ("digital", "discrete", "emulated")
"""``digital``: the paper's sampled-data LQG; ``discrete``: the discrete LQR of the
samples only; ``emulated``: Athans' continuous LQR applied at the samples."""

DELAYED_FORM: tuple[str, ...] = ("digital", "discrete")
"""The methods with a design for a computation delay ``design.delay > 0``: the continuous-time
law of ``emulated`` has no state for the input still being held."""

ESTIMATORS: tuple[str, ...] = ("predictor", "current")
"""The estimate the input uses (docs/mathematics.md 5.8): ``predictor``, the paper's one-step
prediction from ``y_0 .. y_{k-1}``; ``current``, the filtered estimate from ``y_0 .. y_k``."""


@dataclass(frozen=True, eq=False, kw_only=True)
class TimedLaw:
    """The fields of a compensator's timing (docs/mathematics.md 5.8), shared by the simulated
    compensator and the exported tables so that both read one law the same way.

    Attributes
    ----------
    estimator : {"predictor", "current"}
        The estimate the input uses (see :data:`ESTIMATORS`).
    delay : float
        Computation delay ``tau``, s: ``u_k`` reaches the plant at ``t_k + tau``
        (``u0_0`` before ``t_0 + tau``), ``0 <= tau < min T_k``.
    Lu : ndarray, shape (N, m, m), or None
        Gain on the input still being held: ``du_k = -L_k dxhat - Lu_k du_{k-1}``.
    Gamma1, Gamma2 : ndarray, shape (N, n, m), or None
        Responses at ``t_{k+1}`` to ``du_{k-1}`` held on ``[t_k, t_k + tau)`` and to
        ``du_k`` held on ``[t_k + tau, t_{k+1})``.
    K : ndarray, shape (N, n, p), or None
        The current estimator's filter gain.

    The arrays are ``None`` for the paper's predictor without delay (``K`` also for a
    timed predictor).
    """

    estimator: str = "predictor"
    delay: float = 0.0
    Lu: NDArray | None = None
    Gamma1: NDArray | None = None
    Gamma2: NDArray | None = None
    K: NDArray | None = None

    @property
    def timed(self) -> bool:
        """A computation delay or the current estimator: the augmented (two-call) law."""
        return self.delay > 0.0 or self.estimator != "predictor"
