"""The on-line compensator as a controller computer runs it: derived once, shared by every format.

The compensator of a design artifact (the paper's eq. 28), as ``dlqg simulate`` runs it
(:mod:`dlqg_cli.simulate`), is, for ``k = 0 .. N-1``::

    u_k         = sat(u0_k - L_k xhat_k)            xhat_0 = dxhat_0
    du_k        = u_k - u0_k
    xhat_{k+1}  = (Phi_k - H_k C_k) xhat_k + Gamma_k du_k + H_k (y_k - y0_k)

where ``xhat_k`` is the predicted *deviation* ``dxhat_k`` from the nominal
and ``sat`` clips to ``simulation.u_limit`` (if the design's config sets it).
Without saturation ``du_k = -L_k xhat_k`` and the update folds into one
matrix, ``F_k = Phi_k - Gamma_k L_k - H_k C_k``::

    xhat_{k+1}  = F_k xhat_k + H_k (y_k - y0_k)

which costs ``n (n + p) + m n`` multiply-adds per sample (input and update
together). With saturation the applied ``du_k`` must feed the predictor, so
the update recomputes the unsaturated input (``m n``) and applies
``Phi_minus_HC_k = Phi_k - H_k C_k`` and ``Gamma_k`` separately: ``n (n + m + p) + 2 m n``.
(The exported name says what the matrix is: ``A`` is the plant's Jacobian in
the linearize artifact.)

A design for a computation delay or the current estimator (``design.delay``,
``design.estimator``, docs/mathematics.md 5.8) runs the augmented law instead,
in two calls per sample: at ``t_k`` with ``y_k``, then after the input is written::

    dy_k        = y_k - y0_k
    xu_k        = xhat_k + K_k (dy_k - C_k xhat_k)      (current; predictor: xu_k = xhat_k)
    u_k         = sat(u0_k - (L_k xu_k + Lu_k du_{k-1}))   written at t_k + delay;  du_{-1} = 0
    du_k        = u_k - u0_k
    xhat_{k+1}  = (Phi_k - H_k C_k) xhat_k + Gamma1_k du_{k-1} + Gamma2_k du_k + H_k dy_k

After ``k = N`` a design made with ``design.hold = true`` continues with the
stationary law about ``x_final`` (the ``hold/`` group of the artifact, see
:mod:`dlqg_cli.hold`): the same update with constant matrices and the
nominal ``u_eq``, ``y_eq``.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .. import __version__
from ..artifacts import Artifact, read_artifact
from ..checks import frozen
from ..errors import ArtifactError, ConfigError
from ..methods import TimedLaw
from ..stages.design import COMPENSATOR

__all__ = [
    "HoldTables",
    "ControllerTables",
    "read_controller",
    "controller_tables",
    "check_c_name",
    "readme_text",
    "TIME_FIRST",
    "LABELS",
    "C_KEYWORDS",
]

#: Datasets a design artifact must have for an export: the compensator's
#: (:data:`dlqg_cli.stages.design.COMPENSATOR`), its nominal state at the samples only.
REQUIRED = tuple(k for k in COMPENSATOR if k != "x_nodes")

#: Arrays indexed by time along their first axis in :meth:`ControllerTables.arrays`.
TIME_FIRST = ("t_samples", "u_nominal", "y_nominal", "x_nominal", "Phi", "Gamma", "C", "L", "H", "Phi_minus_HC",
              "F", "Lu", "Gamma1", "Gamma2", "K")

#: The names, units and their keys in :attr:`ControllerTables.names` (and in the .mat and JSON files).
LABELS = ("state_names", "input_names", "output_names", "state_units", "input_units", "output_units")

C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if inline int "
    "long register restrict return short signed sizeof static struct switch typedef union unsigned void "
    "volatile while _Bool _Complex _Imaginary".split()
)
_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def check_c_name(name: str) -> str:
    """``name`` if it can prefix every C identifier of the export, else a ConfigError naming ``--name``.

    It must be a C identifier, not a keyword, not reserved (``_`` followed
    by a capital or a second ``_``) and at most 40 characters (the longest
    derived name then stays within the 63 significant characters C99
    guarantees for internal identifiers).
    """
    if not isinstance(name, str) or not _IDENT.match(name):
        raise ConfigError(f"{name!r} is not a C identifier (letters, digits and _, not starting with a digit)",
                          key="--name")
    if name in C_KEYWORDS:
        raise ConfigError(f"{name!r} is a C keyword", key="--name")
    if re.match(r"_[A-Z_]", name):
        raise ConfigError(f"{name!r} is reserved in C (starts with _ and a capital or a second _)", key="--name")
    if len(name) > 40:
        raise ConfigError(f"{name!r} is longer than 40 characters", key="--name")
    return name


@dataclass(frozen=True, eq=False)
class HoldTables:
    """The stationary digital LQG about ``x_final`` that continues after ``t_N``.

    Attributes
    ----------
    x_eq : ndarray, shape (n,)
    u_eq : ndarray, shape (m,)
        ``f(x_eq, u_eq) = 0``.
    y_eq : ndarray, shape (p,)
        ``g(x_eq)``.
    Phi : ndarray, shape (n, n)
    Gamma : ndarray, shape (n, m)
    C : ndarray, shape (p, n)
    L : ndarray, shape (m, n)
    H : ndarray, shape (n, p)
    A : ndarray, shape (n, n)
        ``Phi - H C`` (exported as ``hold_Phi_minus_HC``).
    F : ndarray, shape (n, n)
        ``Phi - Gamma L - H C``.
    estimate_shift : ndarray, shape (n,)
        ``x0(t_N) - x_eq``: added to ``xhat`` by the update of sample
        ``N - 1``, so that from ``k = N`` on ``xhat`` is the deviation from
        ``x_eq`` (the estimated state carries over).
    """

    x_eq: NDArray
    u_eq: NDArray
    y_eq: NDArray
    Phi: NDArray
    Gamma: NDArray
    C: NDArray
    L: NDArray
    H: NDArray
    A: NDArray
    F: NDArray
    estimate_shift: NDArray


@dataclass(frozen=True, eq=False)
class ControllerTables(TimedLaw):
    """Everything the on-line compensator needs, time along the FIRST axis (as in the artifact).

    Attributes
    ----------
    t_samples : ndarray, shape (N+1,)
    sample_time : float
        ``T`` where the sampling instants are equidistant, else their mean interval
        ``(t_N - t_0) / N`` (see :attr:`equidistant`, :attr:`sample_intervals`).
    u_nominal : ndarray, shape (N, m)
    y_nominal : ndarray, shape (N, p)
    x_nominal : ndarray, shape (N+1, n)
        Nominal state at the samples (not needed on-line; for plots and
        for ``x_hat = x0 + xhat``).
    dxhat0 : ndarray, shape (n,)
    Phi, Gamma, C, L, H : ndarray
        Shapes (N, n, n), (N, n, m), (N, p, n), (N, m, n), (N, n, p).
    A : ndarray, shape (N, n, n)
        ``Phi_k - H_k C_k``, computed exactly as :mod:`dlqg_cli.simulate` does (exported as
        ``Phi_minus_HC``).
    F : ndarray, shape (N, n, n)
        ``Phi_k - Gamma_k L_k - H_k C_k``.
    u_limit : ndarray, shape (m,), or None
        Saturation ``|u_i| <= u_limit_i`` (``simulation.u_limit`` of the design's config).
    hold : HoldTables or None
    names : dict
        ``state_names``, ``input_names``, ``output_names`` and their units, if the artifact has them.
    source : Path
        The design artifact.
    sha256 : str
        Of the design artifact.
    method : str
    estimator, delay, Lu, Gamma1, Gamma2, K
        The timed law (:class:`~dlqg_cli.methods.TimedLaw`, the module docstring's two-call law).
    """

    t_samples: NDArray
    sample_time: float
    u_nominal: NDArray
    y_nominal: NDArray
    x_nominal: NDArray
    dxhat0: NDArray
    Phi: NDArray
    Gamma: NDArray
    C: NDArray
    L: NDArray
    H: NDArray
    A: NDArray
    F: NDArray
    u_limit: NDArray | None
    hold: HoldTables | None
    names: dict
    source: Path
    sha256: str
    method: str

    @property
    def sample_intervals(self) -> NDArray:
        """``T_k = t_{k+1} - t_k``, shape (N,)."""
        return np.diff(self.t_samples)

    @property
    def equidistant(self) -> bool:
        """Whether one sample time describes the instants (1e-9: ``t_0 + k T`` is off by a few ulp only)."""
        T = self.sample_intervals
        return bool(np.max(np.abs(T - T[0])) <= 1e-9 * T[0])

    def sampling_text(self) -> str:
        """``N = .. samples of T = .. s``, or the aperiodic instants' description (the readme's first line)."""
        if self.equidistant:
            return f"N = {self.N} samples of T = {self.sample_time!r} s"
        T = self.sample_intervals
        return (f"N = {self.N} aperiodic samples at the instants t_samples (intervals sample_intervals, "
                f"{float(T.min())!r} to {float(T.max())!r} s; the target must sample at exactly those instants)")

    @property
    def current(self) -> bool:
        return self.estimator == "current"

    @property
    def N(self) -> int:
        return self.u_nominal.shape[0]

    @property
    def n(self) -> int:
        return self.Phi.shape[1]

    @property
    def m(self) -> int:
        return self.u_nominal.shape[1]

    @property
    def p(self) -> int:
        return self.y_nominal.shape[1]

    @property
    def saturated(self) -> bool:
        """Whether the inputs are clipped (then the update needs ``Phi - H C`` and ``Gamma``)."""
        return self.u_limit is not None

    @property
    def multiply_adds(self) -> int:
        """Multiply-adds per sample, input and update together (see the module docstring)."""
        n, m, p = self.n, self.m, self.p
        if self.timed:  # input (the filter, L, Lu) and update (Phi - H C, Gamma1, Gamma2, H)
            return (2 * n * p if self.current else 0) + m * n + m * m + n * (n + 2 * m + p)
        if self.saturated:
            return n * (n + m + p) + 2 * m * n
        return n * (n + p) + m * n

    def online_tables(self) -> dict[str, NDArray]:
        """The tables the C code stores, by their suffix (``NAME_<key>``)."""
        tabs: dict[str, NDArray] = {"u0": self.u_nominal, "y0": self.y_nominal, "L": self.L, "H": self.H,
                                    "dxhat0": self.dxhat0}
        if self.timed:
            tabs |= {"Lu": self.Lu, "Phi_minus_HC": self.A, "Gamma1": self.Gamma1, "Gamma2": self.Gamma2}
            if self.current:
                tabs |= {"K": self.K, "C": self.C}
            if self.saturated:
                tabs["u_limit"] = self.u_limit
            return tabs
        if self.saturated:
            tabs |= {"Phi_minus_HC": self.A, "Gamma": self.Gamma, "u_limit": self.u_limit}
        else:
            tabs["F"] = self.F
        if self.hold is not None:
            h = self.hold
            tabs |= {"hold_u0": h.u_eq, "hold_y0": h.y_eq, "hold_L": h.L, "hold_H": h.H,
                     "hold_shift": h.estimate_shift}
            tabs |= {"hold_Phi_minus_HC": h.A, "hold_Gamma": h.Gamma} if self.saturated else {"hold_F": h.F}
        return tabs

    def table_bytes(self, precision: str = "double") -> int:
        """Bytes of the C tables (``static const``) for ``precision`` ``double`` (8) or ``float`` (4)."""
        size = {"double": 8, "float": 4}[precision]
        return size * sum(int(a.size) for a in self.online_tables().values())

    def arrays(self) -> dict[str, NDArray]:
        """Every compensator array by its export name, time first (the .mat and JSON content)."""
        out = {
            "t_samples": self.t_samples, "u_nominal": self.u_nominal, "y_nominal": self.y_nominal,
            "x_nominal": self.x_nominal, "dxhat0": self.dxhat0, "Phi": self.Phi, "Gamma": self.Gamma,
            "C": self.C, "L": self.L, "H": self.H, "Phi_minus_HC": self.A, "F": self.F,
        }
        if not self.equidistant:
            out["sample_intervals"] = self.sample_intervals
        if self.u_limit is not None:
            out["u_limit"] = self.u_limit
        if self.timed:
            out |= {"Lu": self.Lu, "Gamma1": self.Gamma1, "Gamma2": self.Gamma2, "delay": np.array(self.delay)}
            if self.current:
                out["K"] = self.K
        if self.hold is not None:
            for name in ("x_eq", "u_eq", "y_eq", "Phi", "Gamma", "C", "L", "H", "F", "estimate_shift"):
                out[f"hold_{name}"] = getattr(self.hold, name)
            out["hold_Phi_minus_HC"] = self.hold.A
        return out


def _u_limit(art: Artifact, m: int) -> NDArray | None:
    try:
        doc = tomllib.loads(art.config_toml) if art.config_toml else {}
    except tomllib.TOMLDecodeError as exc:
        raise ArtifactError(art.path, f"its config_toml is not valid TOML ({exc})") from None
    lim = doc.get("simulation", {}).get("u_limit")
    if lim is None:
        return None
    lim = np.atleast_1d(np.asarray(lim, dtype=float))
    if lim.shape != (m,) or not np.all(lim > 0):
        raise ArtifactError(art.path, f"simulation.u_limit in its config_toml is {lim.tolist()}, "
                                      f"expected {m} positive numbers")
    return frozen(lim)


def _hold(art: Artifact, n: int, m: int, p: int) -> HoldTables | None:
    from ..hold import HOLD_DATASETS, hold_from_artifact

    need = [k for k in HOLD_DATASETS if k != "hold/estimate_shift"]  # optional (hold_from_artifact)
    present = [k for k in need if k in art]
    if not present:
        return None
    if len(present) < len(need):
        missing = sorted(set(need) - set(present))
        raise ArtifactError(art.path, f"incomplete hold group: missing {', '.join(missing)}")
    h = hold_from_artifact(art)
    shapes = {"x_eq": (n,), "u_eq": (m,), "y_eq": (p,), "Phi": (n, n), "Gamma": (n, m), "C": (p, n),
              "L": (m, n), "H": (n, p), "estimate_shift": (n,)}
    for k, shape in shapes.items():
        a = getattr(h, k)
        if a.shape != shape:
            raise ArtifactError(art.path, f"hold/{k} has shape {a.shape}, expected {shape}")
        if not np.all(np.isfinite(a)):
            raise ArtifactError(art.path, f"hold/{k} has non-finite entries")
    A = h.Phi - h.H @ h.C
    return HoldTables(**{k: frozen(getattr(h, k)) for k in shapes}, A=frozen(A), F=frozen(A - h.Gamma @ h.L))


def controller_tables(art: Artifact) -> ControllerTables:
    """The on-line tables of a design artifact (see the module docstring).

    Raises
    ------
    ArtifactError
        Inconsistent shapes, non-finite entries or sampling instants that are
        not equidistant (the C API has one ``SAMPLE_TIME``).
    """
    d = {k: np.asarray(art[k], dtype=float) for k in REQUIRED}
    t = d["t_samples"]
    if t.ndim != 1 or t.size < 2:
        raise ArtifactError(art.path, f"t_samples has shape {t.shape}, expected (N+1,) with N >= 1")
    N = t.size - 1
    if d["u_nominal"].ndim != 2 or d["y_nominal"].ndim != 2 or d["Phi"].ndim != 3:
        raise ArtifactError(art.path, "u_nominal, y_nominal and Phi must be stacked in time (2-D, 2-D, 3-D)")
    n, m, p = d["Phi"].shape[1], d["u_nominal"].shape[1], d["y_nominal"].shape[1]
    shapes = {"u_nominal": (N, m), "y_nominal": (N, p), "x_nominal": (N + 1, n), "dxhat0": (n,),
              "Phi": (N, n, n), "Gamma": (N, n, m), "C": (N, p, n), "L": (N, m, n), "H": (N, n, p)}
    for k, shape in shapes.items():
        if d[k].shape != shape:
            raise ArtifactError(art.path, f"{k} has shape {d[k].shape}, expected {shape} (N={N}, n={n}, m={m}, "
                                          f"p={p})")
    for k, v in d.items():
        if not np.all(np.isfinite(v)):
            raise ArtifactError(art.path, f"{k} has non-finite entries")
    if not np.all(np.diff(t) > 0):
        raise ArtifactError(art.path, "its sampling instants are not strictly increasing")
    # exactly the products dlqg simulate forms (per k, the same BLAS call), so the tables agree to the bit
    A = np.stack([d["Phi"][k] - d["H"][k] @ d["C"][k] for k in range(N)])
    F = np.stack([A[k] - d["Gamma"][k] @ d["L"][k] for k in range(N)])
    names = {k: list(art.attrs[k]) for k in LABELS if k in art.attrs}
    from .timing import timing_tables

    timing = timing_tables(art)
    if timing and "hold/L" in art:
        raise ArtifactError(art.path, "a hold law with a computation delay or the current estimator: the hold "
                                      "law is the predictor without delay")
    return ControllerTables(
        t_samples=frozen(t), sample_time=float((t[-1] - t[0]) / N),
        **{k: frozen(d[k]) for k in shapes}, A=frozen(A), F=frozen(F),
        u_limit=_u_limit(art, m), hold=_hold(art, n, m, p), names=names, source=art.path, sha256=art.sha256,
        method=str(art.attrs.get("method", "")), **timing,
    )


def read_controller(path: str | Path) -> ControllerTables:
    """Read a design artifact (``dlqg design``) into :class:`ControllerTables`."""
    return controller_tables(read_artifact(path, "design", REQUIRED))


def readme_text(tables: ControllerTables, layout: str) -> str:
    """The update law and the layout, for the ``readme`` of the .mat and JSON files.

    ``layout`` is ``"matlab"`` (time last, 1-based) or ``"time-first"`` (0-based).
    """
    if tables.timed:
        from .timing import timed_readme

        return timed_readme(tables, layout)
    sat = tables.saturated
    if layout == "matlab":
        ix, xh0 = (lambda a, dims: f"{a}({dims}k)"), "xhat = dxhat0"
        loop = "for k = 1:N  (MATLAB index k is sample k-1 at time t_samples(k))"
        idx = "Time is the LAST index: L(:,:,k) is the gain of sample k-1; u_nominal(:,k), y_nominal(:,k)."
    else:
        ix, xh0 = (lambda a, dims: f"{a}[k]"), "xhat = dxhat0"
        loop = "for k = 0 .. N-1  (sample k at time t_samples[k])"
        idx = "Time is the FIRST index: L[k] is the m x n gain of sample k; u_nominal[k], y_nominal[k]."
    u0, y0 = ix("u_nominal", ":,"), ix("y_nominal", ":,")
    L, H, F, A, G = (ix(a, ":,:,") for a in ("L", "H", "F", "Phi_minus_HC", "Gamma"))
    lines = [
        f"Digital LQG compensator exported by dlqg {__version__} from {tables.source.name} "
        f"(method {tables.method or '?'}): {tables.sampling_text()}, "
        f"n = {tables.n} states, m = {tables.m} inputs, p = {tables.p} outputs.",
        idx,
        "xhat is the predicted deviation dxhat_k of the state from its nominal x0(t_k).",
        "state_names, state_units, input_names, ... (where the design has them): one entry per state, input "
        "or output, in the order of the rows; an empty unit is none.",
        f"Start: {xh0}.  {loop}:",
        f"  u    = {u0} - {L} * xhat;      apply u at t_k (zero-order hold): it needs no y of sample k",
    ]
    if sat:
        lines += ["  u    = min(max(u, -u_limit), u_limit);   saturation as configured (simulation.u_limit)",
                  "  y    = the measurement at t_k",
                  f"  xhat = {A} * xhat + {G} * (u - {u0}) + {H} * (y - {y0});"]
    else:
        lines += ["  y    = the measurement at t_k",
                  f"  xhat = {F} * xhat + {H} * (y - {y0});"]
    lines += [
        "F = Phi - Gamma L - H C and Phi_minus_HC = Phi - H C; the general update (also under saturation) is "
        "xhat = Phi_minus_HC xhat + Gamma (u - u_nominal) + H (y - y_nominal).",
    ]
    if tables.hold is not None:
        lines += ["After the N samples the same law continues for ever with the stationary tables hold_L, hold_H, "
                  "hold_F (hold_Phi_minus_HC, hold_Gamma), nominal input hold_u_eq and output hold_y_eq: it holds "
                  "x_final = hold_x_eq (f(hold_x_eq, hold_u_eq) = 0). The update of the last sample N-1 adds "
                  "hold_estimate_shift = x0(t_N) - hold_x_eq to xhat, which from then on is the deviation from "
                  "hold_x_eq (the estimated state carries over; zero when the nominal reaches x_final)."]
    else:
        lines += ["After the N samples the compensator ends (no hold law: design.hold = false)."]
    return "\n".join(lines)

