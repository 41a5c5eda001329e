"""The design stage: the compensator and its predicted cost, its dataset table and the stage function."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from .base import Data, StageResult, as_input
from .linearization import Linearization
from .trajectory import NOMINAL, TIME, Y_NOMINAL

if TYPE_CHECKING:
    from ..config import Config
    from ..simulate import Compensator

__all__ = ["Design", "DATASETS", "COMPENSATOR", "TIMING", "timing_fields", "design", "structure_analysis",
           "analysis_group"]

_SQ = ("N", "n", "n")

#: The on-line compensator of a design artifact (the paper's eq. 28), the one table design writes,
#: simulate runs (:meth:`Design.compensator`) and export turns into code: dataset -> the
#: :class:`~dlqg_cli.simulate.Compensator` field it fills (its ``x_nominal`` is at the nodes).
COMPENSATOR = {"t_samples": "t_samples", "u_nominal": "u_nominal", "x_nominal": None, "x_nodes": "x_nominal",
               "y_nominal": "y_nominal", "Phi": "Phi", "Gamma": "Gamma", "C": "C", "L": "L", "H": "H",
               "dxhat0": "dxhat0"}

#: The timed law of a delayed or current-estimator design (attributes ``estimator`` and ``delay``,
#: docs/mathematics.md 5.8), beside :data:`COMPENSATOR`: the held input's gain
#: du_k = -L_k dxhat - Lu_k du_{k-1}, the two parts of Gamma = Gamma1 + Gamma2, the current
#: estimator's filter gain K (its only). Each is the field of its name of the
#: :class:`~dlqg_cli.simulate.Compensator` simulate runs and of the tables export writes
#: (:func:`timing_fields`).
TIMING: dict[str, Data] = {
    "Lu": Data(("N", "m", "m"), optional=True), "Gamma1": Data(("N", "n", "m"), optional=True),
    "Gamma2": Data(("N", "n", "m"), optional=True), "K": Data(("N", "n", "p"), optional=True),
}

#: What the expected-cost moment propagation needs beside the gains: the interval integrals.
INTEGRALS = ("Phi", "Gamma", "Qk", "Mk", "Rk", "Wk", "Vk")


def _analysis_tables() -> dict[str, Data]:
    from ..analysis import FIELDS, KINDS, WINDOWS

    # controllability and reconstructibility over W windows (dlqg_cli.analysis; cond is inf where singular)
    return {**{f"analysis/{name}": Data(("W",), optional=True, increasing=True, description=what)
               for name, what in WINDOWS.items()},
            **{f"analysis/{kind}/{name}": Data(shape, optional=True, finite=not name.startswith("cond"),
                                                description=f"{what} ({kind})")
               for kind in KINDS for name, (shape, what) in FIELDS.items()}}


DATASETS: dict[str, Data] = {
    **TIME, **NOMINAL, **Y_NOMINAL, "C": Data(("N", "p", "n"), description="output Jacobian dg/dx at t_0 .. t_N-1"),
    "Phi": Data(_SQ), "Gamma": Data(("N", "n", "m")), "Qk": Data(_SQ), "Mk": Data(("N", "n", "m")),
    "Rk": Data(("N", "m", "m")), "Wk": Data(_SQ), "Vk": Data(("N",)), "L": Data(("N", "m", "n")),
    "S": Data(("N+1", "n", "n")), "H": Data(("N", "n", "p")), "P": Data(("N+1", "n", "n")),
    "cost_to_go": Data(("N+1", "n", "n")),
    "dxhat0": Data(("n",), units="state", description="initial deviation estimate xbar_0 - x0(t_0)"),
    "dx_mean_predicted": Data(("N+1", "n"), units="state", description="predicted mean deviation at the samples"),
    "dx_second_moment_predicted": Data(("N+1", "n", "n"),
                                       description="predicted second moment of the deviation at the samples"),
    "Lambda": Data(("N", "m", "m"), optional=True),
    **TIMING,
    "P_filtered": Data(("N", "n", "n"), optional=True),
    # the interval's cost form in (dx_k, du_k-1, du_k), the Riccati solution and true cost-to-go of (dx_k, du_k-1)
    "Omega": Data(("N", "w", "w"), optional=True), "S_aug": Data(("N+1", "a", "a"), optional=True),
    "cost_to_go_aug": Data(("N+1", "a", "a"), optional=True),
    # the integrals' error estimate per interval (0 where exact); an estimate may be inf
    "integral_error": Data(("N",), optional=True, finite=False),
    **_analysis_tables(),
}


# the hold law (design.hold): one sample time about the held state
HOLD_SHAPES = {"x_eq": ("n",), "u_eq": ("m",), "y_eq": ("p",), "Phi": ("n", "n"), "Gamma": ("n", "m"),
                "Qk": ("n", "n"), "Mk": ("n", "m"), "Rk": ("m", "m"), "Wk": ("n", "n"), "C": ("p", "n"),
                "Theta": ("p", "p"), "S": ("n", "n"), "L": ("m", "n"), "Lambda": ("m", "m"), "P": ("n", "n"),
                "H": ("n", "p"), "dx_covariance": ("n", "n"), "estimate_shift": ("n",)}

#: Datasets a design writes beside :data:`DATASETS`, not validated on reading: their shapes name
#: their dimensions (the discrete method's own weights, the hold law's ``hold/`` group).
OTHER_SHAPES = {"Qd": ("N", "n", "n"), "Md": ("N", "n", "m"), "Rd": ("N", "m", "m"),
                **{f"hold/{k}": v for k, v in HOLD_SHAPES.items()}}


def timing_fields(design: Any) -> dict[str, Any]:
    """The timed law's compensator fields of a design (its artifact or its result): ``estimator``,
    ``delay`` and the :data:`TIMING` arrays the law needs; empty for the predictor at zero delay.

    Raises
    ------
    ArtifactError
        An estimator other than ``predictor`` or ``current``, or a dataset the law needs is missing.
    """
    from ..errors import ArtifactError
    from ..methods import ESTIMATORS

    if "estimator" not in design.attrs:
        return {}
    where = design.label if isinstance(design, StageResult) else design.path
    estimator, delay = str(design.attrs["estimator"]), float(design.attrs.get("delay", 0.0))
    if estimator not in ESTIMATORS:
        raise ArtifactError(where, f"attribute 'estimator' is {estimator!r}, expected 'predictor' or 'current'")
    out: dict[str, Any] = {"estimator": estimator, "delay": delay}
    for k in TIMING:
        if k == "K" and estimator != "current":
            continue
        if k not in design:
            raise ArtifactError(where, f"a {estimator} design with delay {delay:g} s needs dataset {k!r}")
        out[k] = design[k]
    return out


class Design(StageResult):
    """The design stage's result: the digital compensator and its predicted cost.

    Datasets: the nominal of the :class:`~dlqg_cli.stages.linearization.Linearization`,
    the interval integrals ``Phi`` (N, n, n), ``Gamma`` (N, n, m), ``Qk``, ``Mk``,
    ``Rk``, ``Wk``, ``Vk``; the gains ``L`` (N, m, n) and ``H`` (N, n, p); the
    Riccati solutions ``S``, ``P``, ``cost_to_go`` (N+1, n, n); ``dxhat0`` (n,);
    the predicted moments; the ``analysis/`` group; with ``design.hold`` the
    stationary law after t_f in ``hold/``; for a computation delay or the current
    estimator (attributes ``estimator``, ``delay``) the held input's gain ``Lu``
    (N, m, m), Gamma's parts ``Gamma1``, ``Gamma2`` (N, n, m) and, current,
    the filter gain ``K`` (N, n, p) and ``P_filtered`` (N, n, n) (:meth:`timing`).
    Attributes: ``method``, ``expected_cost``, ``expected_cost_open_loop``, ...
    """

    STAGE = "design"
    DATASETS = DATASETS

    def compensator(self) -> "Compensator":
        """The :class:`~dlqg_cli.simulate.Compensator` simulate runs (from :data:`COMPENSATOR`)."""
        from ..simulate import Compensator

        return Compensator(substeps=int(self.attr("substeps")),
                           **{field: self[k] for k, field in COMPENSATOR.items() if field is not None},
                           **self.timing())

    def timing(self) -> dict[str, Any]:
        """The compensator's timing fields of a delayed or current-estimator design (:func:`timing_fields`)."""
        return timing_fields(self)

    def hold_law(self) -> Any:
        """The stationary law after t_f (:class:`~dlqg_cli.hold.HoldDesign`), or None without ``design.hold``."""
        from ..hold import hold_from_artifact

        return hold_from_artifact(self)

    def predicted_cost(self, Theta: Any, Sigma0: Any, F0: Any, *, open_loop: bool = False, hold: Any = None,
                       hold_samples: int = 0) -> float:
        """The linear prediction of the expected cost (moment propagation), as simulate compares it.

        Parameters
        ----------
        Theta : ndarray, shape (p, p)
        Sigma0, F0 : ndarray, shape (n, n)
            ``noise.Theta``, ``noise.Sigma0``, ``cost.F0`` (those of the design).
        open_loop : bool
            With zero gains (the nominal input alone).
        hold, hold_samples : HoldDesign, int
            Run ``hold_samples`` samples of the hold law after t_f.
        """
        if not hold_samples:
            if not open_loop:
                return float(self.attr("expected_cost"))
            if "expected_cost_open_loop" in self.attrs:
                return float(self.attrs["expected_cost_open_loop"])
        return _prediction(self, Theta, Sigma0, F0, open_loop, hold, hold_samples)


def _prediction(des: Any, Theta: Any, Sigma0: Any, F0: Any, open_loop: bool, hold: Any = None,
                samples: int = 0) -> float:
    """The moment propagation of ``des`` (an artifact or result): closed or open loop, with a hold after t_f."""
    from ..design import IntervalIntegrals, expected_cost_moments

    ii = IntervalIntegrals(**{k: des[k] for k in INTEGRALS})
    if not samples:
        moments = expected_cost_moments(ii, np.zeros_like(des["L"]), des["H"], des["C"], Theta, Sigma0,
                                        des["dxhat0"], F0)
        return float(moments.cost)
    from ..hold import extend_integrals

    ii = extend_integrals(ii, hold, samples)
    cat = lambda a, h: np.concatenate([a, np.broadcast_to(h, (samples,) + h.shape)])  # noqa: E731
    L = cat(des["L"], hold.L)
    moments = expected_cost_moments(ii, np.zeros_like(L) if open_loop else L, cat(des["H"], hold.H),
                                    cat(des["C"], hold.C), Theta, Sigma0, des["dxhat0"], F0,
                                    estimate_shift=(des["L"].shape[0], hold.estimate_shift))
    return float(moments.cost)


#: What the design stage needs of a linearization.
NEEDS = ("t_samples", "t_grid", "A", "B", "C", "x_nominal", "x_nodes", "u_nominal", "y_nominal")


def design(cfg: "Config", lin: Linearization, *, method: str | None = None, command: str = "") -> Design:
    """The design stage in memory: the sampled-data LQG compensator of ``lin``.

    Parameters
    ----------
    cfg : Config
        Its ``[noise]``, ``[cost]``, ``[design]`` and ``[analysis]`` are used;
        the rest must agree with the config ``lin`` was made with.
    lin : Linearization
    method : {"digital", "discrete", "emulated"}, optional
        Overrides ``design.method``.

    Returns
    -------
    Design
        With the open-loop prediction (attribute ``expected_cost_open_loop``),
        with ``design.hold`` the hold law (group ``hold/``), with
        ``design.delay`` or ``design.estimator = "current"`` the timing datasets.

    Raises
    ------
    ArtifactError
        ``lin`` does not fit ``cfg``, or was linearized for another ``design.delay``.
    """
    import dataclasses

    from ..budget import check_budget
    from ..config import check_delay
    from ..errors import ArtifactError
    from ..design import dataset_descriptions
    from ..design import design as solve
    from ..design.footprint import estimate_design
    from ..noise import design_intensity
    from .inputs import agree, provenance_attrs

    method = method or cfg.design.method
    cfg.require("noise", "design")
    cfg.require("cost", "design")
    cfg = agree(lin, "linearize", cfg, NEEDS)
    noise, cost = cfg.noise, cfg.cost
    s = int(lin.attr("substeps"))  # the trajectory's: the simulation integrates the plant with it
    t_grid = lin["t_grid"]
    s_grid = (t_grid.shape[1] - 1) // 2  # the Jacobian grid's (linearize.substeps)
    check_budget(estimate_design(t_grid.shape[0], s_grid, cfg.n, cfg.m, cfg.p), cfg.budget)  # (2N rows: a delay)
    dx0_mean = np.asarray(noise.x0_mean) - lin["x_nominal"][0]
    # white-noise intensity; a held draw is held over the simulation's RK4 step T/s (not the Jacobian grid's)
    Xi = design_intensity(noise.Xi, noise.Xi_convention, lin["t_samples"], s)
    estimator, tau = cfg.design.estimator, cfg.design.delay
    check_delay(tau, lin["t_samples"], method)
    lin_tau = float(lin.attrs.get("delay", 0.0))
    if lin_tau != tau:  # the Jacobian grid and the nominal are the delay's
        raise ArtifactError(lin.label, f"was linearized for design.delay = {lin_tau:g} s, but {cfg.source} has "
                                       f"{tau:g} s: re-run `dlqg linearize` with it"
                                       + ("" if lin.path is not None else " (dlqg.linearize(cfg, traj, delay=...))"))
    d = solve(lin["t_samples"], t_grid, lin["A"], lin["B"], lin["C"], cost.Q0, cost.R0, cost.F0,
              Xi, noise.Sigma0, noise.Theta, dx0_mean, s_grid, method, estimator=estimator, delay=tau)
    ii = d.integrals
    data = {
        "t_samples": lin["t_samples"], "u_nominal": lin["u_nominal"], "x_nominal": lin["x_nominal"],
        "x_nodes": lin["x_nodes"], "y_nominal": lin["y_nominal"], "C": lin["C"],
        "Phi": ii.Phi, "Gamma": ii.Gamma, "Qk": ii.Qk, "Mk": ii.Mk, "Rk": ii.Rk, "Wk": ii.Wk, "Vk": ii.Vk,
        "L": d.L, "S": d.S, "H": d.H, "P": d.P, "cost_to_go": d.cost_to_go, "dxhat0": d.dx0_mean,
        "dx_mean_predicted": d.moments.dx_mean, "dx_second_moment_predicted": d.moments.dx_second_moment,
    }
    if d.Lambda is not None:
        data["Lambda"] = d.Lambda
    data |= d.timing_datasets()  # delay or current estimator only (docs/mathematics.md 5.8)
    if ii.error is not None:
        data["integral_error"] = ii.error
    if d.regulator_weights is not None:
        data["Qd"], data["Md"], data["Rd"] = d.regulator_weights
    descriptions = Design.table_descriptions() | dataset_descriptions(method)
    an = structure_analysis(cfg, lin, d.integrals)
    d = dataclasses.replace(d, analysis=an)
    group, group_text = analysis_group(an)
    data |= group
    descriptions |= group_text
    names = {k: lin.attrs[k] for k in ("state_names", "input_names", "output_names", "state_units",
                                       "input_units", "output_units") if k in lin.attrs}
    units = Design.table_units(names, data)
    if cfg.design.hold:  # the stationary law after t_f (dlqg_cli.hold), an optional group
        from ..hold import hold_design

        t, traj = lin["t_samples"], cfg.trajectory
        rest = traj.objective == "hold"  # its nominal rests at x_initial: the hold keeps it there
        hd = hold_design(cfg.design_model(), traj.x_initial if rest else traj.x_final, hold_period(t), cost.Q0,
                         cost.R0, Xi, noise.Theta, float(t[-1]),
                         x_end=lin["x_nominal"][-1], key="trajectory.x_initial" if rest else "trajectory.x_final")
        data |= hd.datasets()
        descriptions |= hd.descriptions()
        units |= {"hold/x_eq": units.get("x_nominal", ""), "hold/u_eq": units.get("u_nominal", ""),
                  "hold/y_eq": units.get("y_nominal", ""), "hold/sample_time": "s",
                  "hold/estimate_shift": units.get("x_nominal", "")}
    unc = d.uncertainty
    warning = d.accuracy_warning(cfg.design.rtol)
    attrs = names | {
        "method": method, "substeps": s, "jacobian_substeps": s_grid, "expected_cost": d.expected_cost,
        "expected_cost_closed": d.expected_cost_closed,
        "expected_cost_open_loop": _prediction(data, noise.Theta, noise.Sigma0, cost.F0, open_loop=True),
        "integral_error_max": float(np.max(ii.error)) if ii.error is not None and ii.error.size else None,
        "exact_intervals": int(np.sum(ii.exact)) if ii.exact is not None else None,
        "expected_cost_uncertainty": unc.get("expected_cost"), "L_uncertainty": unc.get("L"),
        "H_uncertainty": unc.get("H"), "rtol": cfg.design.rtol, "accuracy_warning": warning or "",
        "analysis_window": an.reachability.window, "analysis_rtol": an.rtol, "analysis_warnings": an.messages(),
    } | ({"estimator": estimator, "delay": tau} if d.timing is not None else {}) | provenance_attrs(cfg)
    out = Design(data=data, attrs=attrs, units=units, config_toml=cfg.to_toml(), dims=(cfg.n, cfg.m, cfg.p),
                 descriptions=descriptions, inputs=(as_input(lin),), command=command, core=d)
    out.check_finite()
    return out


def hold_period(t: Any) -> float:
    """The hold law's sample time: T of equidistant instants, else the last interval t_N - t_{N-1}
    (the aperiodic grid's pace at t_f continues; 1e-9: ``t_0 + k T`` is off by a few ulp only)."""
    t = np.asarray(t, dtype=float)
    T = np.diff(t)
    if np.max(np.abs(T - T[0])) <= 1e-9 * T[0]:
        return float((t[-1] - t[0]) / (t.size - 1))
    return float(T[-1])


def structure_analysis(cfg: "Config", lin: Any, integrals: Any) -> Any:
    """Controllability and reconstructibility of a linearization's sampled system (``[analysis]``).

    ``integrals``: the design's :class:`~dlqg_cli.design.IntervalIntegrals`
    of ``lin`` (its ``Phi`` and ``Gamma``). Scaled by ``cost.R0`` and
    ``noise.Theta`` (:mod:`dlqg_cli.analysis`).

    Raises
    ------
    ConfigError
        ``analysis.window`` is longer than the horizon.
    """
    from ..analysis import analyse

    t = lin["t_samples"]
    N = t.size - 1
    window = cfg.analysis.window if cfg.analysis.window is not None else min(2 * cfg.n, N)
    if window > N:
        from ..errors import ConfigError

        where = getattr(lin, "label", None) or lin.path
        raise ConfigError(f"{window} intervals is longer than the horizon of {where} (N = {N} intervals)",
                          key="analysis.window", source=cfg.source)
    s_grid = (lin["t_grid"].shape[1] - 1) // 2
    return analyse(t, lin["t_grid"], lin["A"], lin["B"], lin["C"], integrals.Phi, integrals.Gamma,
                   cfg.require("cost", "design").R0, cfg.require("noise", "design").Theta, s_grid,
                   window=window, rtol=cfg.analysis.rtol)


def analysis_group(an: Any) -> tuple[dict[str, Any], dict[str, str]]:
    """The ``analysis/`` group of a design artifact: its datasets and their descriptions.

    One dataset per window time and per :data:`dlqg_cli.analysis.FIELDS` entry and kind.
    """
    from ..analysis import FIELDS, KINDS, WINDOWS

    data = {f"analysis/{name}": getattr(an.reachability, name) for name in WINDOWS}
    text = {f"analysis/{name}": what for name, what in WINDOWS.items()}
    for kind in KINDS:
        data |= {f"analysis/{kind}/{name}": getattr(getattr(an, kind), name) for name in FIELDS}
        text |= {f"analysis/{kind}/{name}": f"{what} ({kind})" for name, (_, what) in FIELDS.items()}
    return data, text
