"""The stages as file-to-file functions: where artifacts meet the numerical core.

Each function takes a validated :class:`~dlqg_cli.config.Config`, reads its
input artifacts, checks that they fit the config, calls the pure numerical
function of its stage and writes one artifact atomically. None of them
prints; progress goes through an optional callback.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from .artifacts import Artifact, check_output, read_artifact, write_artifact
from .config import Config
from .errors import ArtifactError, ConfigError

__all__ = [
    "optimize_file",
    "linearize_file",
    "design_file",
    "analyze_file",
    "simulate_file",
    "simulation_problem",
    "SimulationProblem",
    "read_input",
    "column_units",
    "DESIGN_DATASETS",
]

#: What a design artifact carries: the on-line compensator (docs/mathematics.md 5.4), the
#: nominal it regulates about, and everything behind the predicted cost.
DESIGN_DATASETS = ("t_samples", "u_nominal", "x_nominal", "x_nodes", "y_nominal", "Phi", "Gamma", "C", "L",
                   "H", "dxhat0")

Progress = Callable[..., None] | None


def column_units(units: Sequence[str]) -> list[str]:
    """The ``units`` of a stacked vector: one per column (``""`` for none), whatever text a unit holds."""
    return [str(u) for u in units]


#: Config sections an input artifact must agree with, by the stage that made it:
#: what the artifact's numbers depend on. (A design may use other noise or
#: weights than the trajectory was made with; a simulation may not use other
#: noise or weights than its design predicted its cost for.)
_MUST_AGREE = {
    "optimize": ("model", "trajectory"),
    "linearize": ("model", "output", "trajectory", "linearize"),
    "design": ("model", "output", "trajectory", "linearize", "noise", "cost"),
}


#: Keys that cannot change the numbers of a later stage: how optimize searches,
#: not the problem it solves. An artifact stays valid when they change. (Names
#: and units are copied from artifact to artifact, so they must agree.)
NEUTRAL_KEYS = frozenset({"trajectory.starts", "trajectory.max_segments"})

_FIRST_READER = {"model": "optimize", "trajectory": "optimize", "output": "linearize", "linearize": "linearize",
                 "noise": "design", "cost": "design"}


def _flatten(table: Any, prefix: str) -> dict[str, Any]:
    if not isinstance(table, dict):
        return {prefix: table}
    out: dict[str, Any] = {}
    for key, value in table.items():
        out |= _flatten(value, f"{prefix}.{key}")
    return out


#: Where a user who changed a section on purpose should look instead.
_HINTS = {("design", "model"): " (to simulate another plant, use [simulation.plant])",
          ("design", "output"): " (to simulate another plant, use [simulation.plant])"}

#: The root attribute listing the config keys given by ``--set`` to the stage that wrote an
#: artifact (or taken over from its input): a list of dotted keys.
OVERRIDES_ATTR = "config_overrides"

#: The root attribute holding the sha256 of each file the model was read from (a URDF),
#: by its config key: a table ``{"model.urdf": "<hex>"}``, absent when the model reads none.
FILES_ATTR = "model_files"


def provenance_attrs(cfg: Config) -> dict[str, Any]:
    """What an artifact records beside its ``config_toml``: the keys its config got by ``--set``
    and the digests of the model's files."""
    attrs: dict[str, Any] = {OVERRIDES_ATTR: sorted(cfg.overridden)}
    if cfg.model.files:
        attrs[FILES_ATTR] = dict(cfg.model.files)
    return attrs


def _check_files(art: Artifact, cfg: Config, sections: Sequence[str]) -> None:
    """An ArtifactError if a file behind a key of ``sections`` (a URDF) is not the one the
    artifact was made from; an artifact that records no digests is not checked."""
    made = art.attrs.get(FILES_ATTR)
    if made is None:
        return
    if not (isinstance(made, dict) and all(isinstance(v, str) for v in made.values())):
        raise ArtifactError(art.path, f"its {FILES_ATTR} attribute is not a table of file digests")
    here, current = cfg.model.files, _flatten(cfg.to_dict(), "")
    for key in sorted(made.keys() | here.keys()):
        section = key.split(".")[0]
        if section not in sections or made.get(key) == here.get(key):
            continue
        digest = lambda d: "none" if d is None else d[:12]  # noqa: E731
        raise ArtifactError(art.path, f"was made from {key} = {_show(current.get('.' + key))} with sha256 "
                                      f"{digest(made.get(key))}, but that file now has sha256 {digest(here.get(key))} "
                                      f"(it changed since): re-run from `dlqg {_FIRST_READER[section]}`")


def _recorded_overrides(art: Artifact) -> tuple[str, ...]:
    """The keys an artifact's stage was given by ``--set`` (none if it does not say: older files)."""
    keys = art.attrs.get(OVERRIDES_ATTR, [])
    if not (isinstance(keys, list) and all(isinstance(k, str) for k in keys)):
        raise ArtifactError(art.path, f"its {OVERRIDES_ATTR} attribute is not a list of config keys")
    return tuple(keys)


def _covered(key: str, by: Sequence[str]) -> bool:
    """Whether dotted ``key`` is one of ``by``, inside one (a table set whole) or holds one."""
    return any(key == k or key.startswith(k + ".") or k.startswith(key + ".") for k in by)


def _set_text(key: str, value: Any) -> str:
    """The ``--set`` giving ``key`` its ``value`` (``none``: remove it); JSON scalars and arrays are TOML."""
    import json

    return f"--set {key}={'none' if value is None else json.dumps(value)}"


def _adopt_upstream(art: Artifact, cfg: Config, sections: Sequence[str]) -> Config:
    """``cfg`` with the input artifact's values where its stage was given them by ``--set``.

    The rule, for every key of ``sections`` (what the input's numbers depend on) whose value in
    the artifact differs from ``cfg``'s:

    - the artifact's value came from a ``--set`` (recorded in :data:`OVERRIDES_ATTR`) and this
      stage has no ``--set`` of the key: the artifact's value is taken (a pipeline need not
      repeat an override at every stage; the file's value was what that ``--set`` replaced);
    - else (the file was changed since, or this stage's ``--set`` says otherwise): refused,
      naming the key, both values and the ``--set`` that would agree.
    """
    import copy
    import tomllib

    from .config import parse_config

    # config_toml is a resolved Config written by to_toml(): its TOML document
    # compares directly with cfg.to_dict(), no need to validate it again
    try:
        made_with = tomllib.loads(art.config_toml)
    except (tomllib.TOMLDecodeError, ValueError) as exc:
        raise ArtifactError(art.path, f"its config_toml is not valid TOML ({exc})") from None
    upstream = _recorded_overrides(art)
    current = cfg.to_dict()
    taken: dict[str, Any] = {}
    for section in sections:
        a, b = _flatten(made_with.get(section, {}), section), _flatten(current.get(section, {}), section)
        for key in sorted((a.keys() | b.keys()) - NEUTRAL_KEYS):
            if a.get(key) == b.get(key):
                continue
            if _covered(key, upstream) and not _covered(key, cfg.overridden):
                taken[key] = a.get(key)
                continue
            made, here, hint = _show(a.get(key)), _show(b.get(key)), _HINTS.get((art.stage, section), "")
            first, artifacts = _FIRST_READER[section], _set_text(key, a.get(key))
            if _covered(key, cfg.overridden):  # this stage's --set says otherwise
                same = (f"pass the same {artifacts} as `dlqg {art.stage}` was given" if _covered(key, upstream)
                        else f"pass {artifacts} (the artifact's)")
                raise ArtifactError(art.path, f"was made with {key} = {made}, but {cfg.source} with --set has "
                                              f"{here}: re-run from `dlqg {first}` with {_set_text(key, b.get(key))}, "
                                              f"or {same}{hint}")
            raise ArtifactError(art.path, f"was made with {key} = {made}, but {cfg.source} has {here}: re-run from "
                                          f"`dlqg {first}`, or pass {artifacts} to use the artifact's{hint}")
    if not taken:
        return cfg
    doc = copy.deepcopy(current)
    for key, value in taken.items():
        *tables, name = key.split(".")
        table = doc
        for part in tables:
            table = table.setdefault(part, {})
        if value is None:
            table.pop(name, None)
        else:
            table[name] = copy.deepcopy(value)
    return parse_config(doc, source=cfg.source, base_dir=cfg.base_dir,
                        overridden=(*cfg.overridden, *sorted(taken)))


def _show(value: Any) -> str:
    return "(unset)" if value is None else repr(value)


def read_input(
    path: str | Path,
    stage: str,
    cfg: Config,
    require: Sequence[str],
    dims: str = "nmp",
    output: str | Path | None = None,
) -> tuple[Artifact, Config]:
    """Read an input artifact, and the config to go on with: ``cfg`` made to agree with it.

    ``output``, the file the stage will write, must not be the input.

    Every config key the artifact's numbers depend on (:data:`_MUST_AGREE`) must agree with
    ``cfg``, but where the artifact's stage was given the key by ``--set`` and this stage is
    not: its value is taken over (see :func:`_adopt_upstream`). The model dimensions listed
    in ``dims`` (a trajectory has no outputs) must then agree. A stage never silently mixes
    two configs.

    Returns
    -------
    (Artifact, Config)
        The artifact, and the config the stage must use (``cfg`` itself when nothing is taken).
    """
    if output is not None:
        check_output(output, [path])
    art = read_artifact(path, stage, require)
    have = {k: int(art.attr(k)) for k in dims}

    def check_dims(c: Config) -> None:
        want = {k: getattr(c, k) for k in dims}
        if have != want:  # said first: another model altogether is the likelier mistake
            fmt = lambda d: ", ".join(f"{k}={v}" for k, v in d.items())  # noqa: E731
            raise ArtifactError(art.path, f"was made for a model with {fmt(have)}, but {c.source} has {fmt(want)}")

    try:
        adopted = _adopt_upstream(art, cfg, _MUST_AGREE[stage])
    except ArtifactError:
        check_dims(cfg)
        raise
    check_dims(adopted)
    _check_files(art, adopted, _MUST_AGREE[stage])
    return art, adopted


def check_stage_output(cfg: Config, output: str | Path, stage: str, *inputs: str | Path) -> Path:
    """Check a stage's ``-o`` before any work (see :func:`~dlqg_cli.artifacts.check_output`).

    Its inputs are the config file (``cfg.source``, when it is a file) and
    the input artifacts; ``-o DIR/`` is refused with the file name
    ``dlqg run`` would use as the suggestion.
    """
    return check_output(output, [cfg.source, *inputs], suggest=RUN_FILES.get(stage, f"{stage}.h5"))


def hold_period(t: Any) -> float:
    """The hold law's sample time: T of equidistant instants, else the last interval t_N - t_{N-1}
    (the aperiodic grid's pace at t_f continues; 1e-9: ``t_0 + k T`` is off by a few ulp only)."""
    t = np.asarray(t, dtype=float)
    T = np.diff(t)
    if np.max(np.abs(T - T[0])) <= 1e-9 * T[0]:
        return float((t[-1] - t[0]) / (t.size - 1))
    return float(T[-1])


def optimize_problem(cfg: Config):
    """The :class:`~dlqg_cli.optimize.OptimizeProblem` of the config's ``[trajectory]``."""
    from dataclasses import fields

    from .optimize import OptimizeProblem

    traj = cfg.require("trajectory", "optimize")
    names = {f.name for f in fields(OptimizeProblem)}
    values = {f.name: getattr(traj, f.name) for f in fields(traj) if f.name in names}
    if traj.sample_instants is not None:  # fixed final time t_N: the instants as fractions of it
        values["sample_fractions"] = np.asarray(traj.sample_instants) / traj.sample_instants[-1]
        values["sample_fractions"][-1] = 1.0
    if traj.objective == "quadratic" and traj.final_time is None:
        # segments samples of sample_time: the optimiser wants the horizon and N
        values["final_time"], values["sample_time"] = traj.segments * traj.sample_time, None
    return OptimizeProblem(**values)


def optimize_file(
    cfg: Config, output: str | Path, *, command: str = "", progress: Progress = None, coarse: Any = None
) -> tuple[Path, Any]:
    """``dlqg optimize``: the ideal piecewise-constant input and its state.

    Returns the path written and the :class:`~dlqg_cli.optimize.OptimizeResult`.
    ``coarse``: a :class:`~dlqg_cli.optimize.CoarseSolution` shared by a sweep
    over sample times (the same result, computed once).

    Raises
    ------
    NumericalError
        The target is unreachable, or the solver did not converge (then no
        artifact is written: later stages must never take it as converged).
    """
    from .errors import NumericalError
    from .optimize import optimize

    check_stage_output(cfg, output, "optimize")
    traj_cfg = cfg.require("trajectory", "optimize")
    from .budget import check_budget, estimate_optimize

    # N is known up front only with segments; else N >= 1 still bounds the starts' cost
    check_budget(estimate_optimize(traj_cfg.segments or 1, traj_cfg.substeps, traj_cfg.starts, cfg.n, cfg.m,
                                   traj_cfg.x_min is not None or traj_cfg.x_max is not None), cfg.budget)
    model = cfg.design_model()
    traj = cfg.require("trajectory", "optimize")
    if traj.objective == "hold":
        from .optimize.hold import hold

        res = hold(model, traj.x_initial, traj.segments, traj.sample_time, traj.substeps, u_max=traj.u_max)
    else:
        res = optimize(model, optimize_problem(cfg), progress=progress, coarse=coarse)
    if not res.converged:
        raise NumericalError(f"optimize did not converge: {res.message} (no artifact written)")
    s = res.substeps
    x_samples = res.x_nodes[::s]
    N = res.t_samples.size - 1
    su, iu, ou = model.state_units, model.input_units, model.output_units
    data = {
        "t_samples": res.t_samples, "u_nominal": res.u, "x_nominal": x_samples,
        "y_nominal": model.g(x_samples[:N], res.t_samples[:N]), "t_nodes": res.t_nodes, "x_nodes": res.x_nodes,
    }
    units = {"diverged/t": "s", "t_samples": "s", "t_nodes": "s", "u_nominal": column_units(iu), "x_nominal": column_units(su),
             "x_nodes": column_units(su), "y_nominal": column_units(ou)}
    attrs = _names(model) | {
        "objective": cfg.trajectory.objective, "final_time": res.final_time, "sample_time": res.sample_time,
        "segments": res.segments, "substeps": s, "converged": res.converged, "iterations": res.iterations,
        "max_terminal_error": res.max_terminal_error, "solve_seconds": res.solve_seconds,
        "objective_value": res.objective, "control_energy": res.energy, "bound_fraction": res.bound_fraction,
        "message": res.message, "starts": [r.as_dict() for r in res.starts],
    }
    path = write_artifact(output, "optimize", data, attrs=attrs | provenance_attrs(cfg), units=units,
                          config_toml=cfg.to_toml(),
                          command=command, dims=(cfg.n, cfg.m, cfg.p))
    return path, res


def linearize_file(cfg: Config, trajectory: str | Path, output: str | Path, *, command: str = "") -> Path:
    """``dlqg linearize``: A0, B0 on the design grid and C0 at the samples, along a trajectory.

    Parameters
    ----------
    cfg : Config
    trajectory : path
        An ``optimize`` artifact.
    output : path
        The ``linearize`` artifact to write.
    """
    from .linearize import linearize

    check_stage_output(cfg, output, "linearize", trajectory)
    traj, cfg = read_input(trajectory, "optimize", cfg, ("t_samples", "u_nominal", "x_nodes"), dims="nm",
                           output=output)
    model = cfg.design_model()
    s = int(traj.attr("substeps"))
    t, u, xn = traj["t_samples"], traj["u_nominal"], traj["x_nodes"]
    N = t.size - 1
    from .budget import check_budget, estimate_linearize

    # a delay doubles the Jacobian grid (two parts per interval)
    check_budget(estimate_linearize(N * (2 if cfg.design.delay else 1), cfg.linearize.substeps, cfg.n, cfg.m, cfg.p),
                 cfg.budget)
    if u.shape != (N, cfg.m) or xn.shape != (N * s + 1, cfg.n):
        raise ArtifactError(traj.path, f"inconsistent shapes: t_samples {t.shape}, u_nominal {u.shape}, "
                                       f"x_nodes {xn.shape} with substeps={s}")
    from .config import check_delay

    tau = cfg.design.delay
    check_delay(tau, t, cfg.design.method)  # a time-optimal T is known only now
    lin = linearize(model, t, u, xn, s, cfg.linearize.substeps, delay=tau)
    if lin.x_nodes is not None:  # the response to the delayed input (docs/mathematics.md 5.8)
        xn = lin.x_nodes
    su, iu, ou = model.state_units, model.input_units, model.output_units
    data = {
        "t_samples": t, "t_nodes": traj["t_nodes"] if "t_nodes" in traj else None,
        "u_nominal": u, "x_nominal": xn[::s], "x_nodes": xn, "y_nominal": lin.y_nominal,
        "t_grid": lin.t_grid, "x_grid": lin.x_grid, "A": lin.A, "B": lin.B, "C": lin.C,
    }
    units = {
        "t_samples": "s", "t_nodes": "s", "t_grid": "s", "u_nominal": column_units(iu),
        "x_nominal": column_units(su), "x_nodes": column_units(su), "x_grid": column_units(su),
        "y_nominal": column_units(ou),
    }
    return write_artifact(
        output, "linearize", {k: v for k, v in data.items() if v is not None},
        attrs=_names(model) | {"substeps": s, "jacobian_substeps": lin.substeps, "nominal_change": lin.nominal_change,
                               "sample_times_equidistant": bool(np.allclose(np.diff(t), np.diff(t)[0]))}
        | ({"delay": tau} if tau else {}) | provenance_attrs(cfg),
        units=units, config_toml=cfg.to_toml(), inputs=[traj], command=command,
        dims=(cfg.n, cfg.m, cfg.p),
    )


def design_file(
    cfg: Config, linear: str | Path, output: str | Path, *, method: str | None = None, command: str = ""
) -> tuple[Path, Any]:
    """``dlqg design``: the sampled-data LQG compensator and its predicted cost.

    Parameters
    ----------
    method : {"digital", "discrete", "emulated"}, optional
        Overrides ``[design] method``.

    Returns the path written and the :class:`~dlqg_cli.design.Design`.
    """
    from .design import dataset_descriptions, design
    from .noise import design_intensity

    check_stage_output(cfg, output, "design", linear)
    method = method or cfg.design.method
    cfg.require("noise", "design")
    cfg.require("cost", "design")
    lin, cfg = read_input(linear, "linearize", cfg, ("t_samples", "t_grid", "A", "B", "C", "x_nominal", "x_nodes",
                                                    "u_nominal", "y_nominal"), output=output)
    noise, cost = cfg.noise, cfg.cost
    s = int(lin.attr("substeps"))  # the trajectory's: the simulation integrates the plant with it
    t_grid = lin["t_grid"]
    s_grid = (t_grid.shape[1] - 1) // 2  # the Jacobian grid's (linearize.substeps)
    from .budget import check_budget, estimate_design

    check_budget(estimate_design(t_grid.shape[0], s_grid, cfg.n, cfg.m, cfg.p), cfg.budget)  # (2N rows: a delay)
    dx0_mean = np.asarray(noise.x0_mean) - lin["x_nominal"][0]
    # white-noise intensity; a held draw is held over the simulation's RK4 step T/s (not the Jacobian grid's)
    Xi = design_intensity(noise.Xi, noise.Xi_convention, lin["t_samples"], s)
    from .config import check_delay

    estimator, tau = cfg.design.estimator, cfg.design.delay
    check_delay(tau, lin["t_samples"], method)
    lin_tau = float(lin.attrs.get("delay", 0.0))
    if lin_tau != tau:  # the Jacobian grid and the nominal are the delay's
        raise ArtifactError(lin.path, f"was linearized for design.delay = {lin_tau:g} s, but {cfg.source} has "
                                      f"{tau:g} s: re-run `dlqg linearize` with it")
    d = design(lin["t_samples"], t_grid, lin["A"], lin["B"], lin["C"], cost.Q0, cost.R0, cost.F0,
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
    descriptions = dataset_descriptions(method)
    an = structure_analysis(cfg, lin, d.integrals)
    d = dataclasses.replace(d, analysis=an)
    group, group_text = analysis_group(an)
    data |= group
    descriptions |= group_text
    if cfg.design.hold:  # the stationary law after t_f (dlqg_cli.hold), an optional group
        from .hold import hold_design

        t, traj = lin["t_samples"], cfg.trajectory
        rest = traj.objective == "hold"  # its nominal rests at x_initial: the hold keeps it there
        hd = hold_design(cfg.design_model(), traj.x_initial if rest else traj.x_final, hold_period(t), cost.Q0, cost.R0, Xi, noise.Theta, float(t[-1]),
                         x_end=lin["x_nominal"][-1], key="trajectory.x_initial" if rest else "trajectory.x_final")
        data |= hd.datasets()
        descriptions |= hd.descriptions()
    units = {k: lin.units[k] for k in ("t_samples", "u_nominal", "x_nominal", "x_nodes", "y_nominal")
             if k in lin.units}
    units |= {"dxhat0": units.get("x_nominal", ""), "dx_mean_predicted": units.get("x_nominal", "")}
    if cfg.design.hold:
        units |= {"hold/x_eq": units.get("x_nominal", ""), "hold/u_eq": units.get("u_nominal", ""),
                  "hold/y_eq": units.get("y_nominal", ""), "hold/sample_time": "s",
                  "hold/estimate_shift": units.get("x_nominal", "")}
    attrs = {k: lin.attrs[k] for k in ("state_names", "input_names", "output_names", "state_units",
                                       "input_units", "output_units") if k in lin.attrs}
    unc = d.uncertainty
    warning = d.accuracy_warning(cfg.design.rtol)
    attrs |= {"method": method, "substeps": s, "jacobian_substeps": s_grid, "expected_cost": d.expected_cost,
              "expected_cost_closed": d.expected_cost_closed,
              "integral_error_max": float(np.max(ii.error)) if ii.error is not None and ii.error.size else None,
              "exact_intervals": int(np.sum(ii.exact)) if ii.exact is not None else None,
              "expected_cost_uncertainty": unc.get("expected_cost"), "L_uncertainty": unc.get("L"),
              "H_uncertainty": unc.get("H"), "rtol": cfg.design.rtol, "accuracy_warning": warning or "",
              "analysis_window": an.reachability.window, "analysis_rtol": an.rtol,
              "analysis_warnings": an.messages()}
    if d.timing is not None:
        attrs |= {"estimator": estimator, "delay": tau}
    path = write_artifact(output, "design", data, attrs=attrs | provenance_attrs(cfg), units=units,
                          config_toml=cfg.to_toml(),
                          inputs=[lin], command=command, dims=(cfg.n, cfg.m, cfg.p),
                          descriptions=descriptions)
    return path, d


def structure_analysis(cfg: Config, lin: Artifact, integrals: Any) -> Any:
    """Controllability and reconstructibility of a linearization's sampled system (``[analysis]``).

    ``integrals``: the design's :class:`~dlqg_cli.design.IntervalIntegrals`
    of ``lin`` (its ``Phi`` and ``Gamma``). Scaled by ``cost.R0`` and
    ``noise.Theta`` (:mod:`dlqg_cli.analysis`).

    Raises
    ------
    ConfigError
        ``analysis.window`` is longer than the horizon.
    """
    from .analysis import analyse

    t = lin["t_samples"]
    N = t.size - 1
    window = cfg.analysis.window if cfg.analysis.window is not None else min(2 * cfg.n, N)
    if window > N:
        raise ConfigError(f"{window} intervals is longer than the horizon of {lin.path} (N = {N} intervals)",
                          key="analysis.window", source=cfg.source)
    s_grid = (lin["t_grid"].shape[1] - 1) // 2
    return analyse(t, lin["t_grid"], lin["A"], lin["B"], lin["C"], integrals.Phi, integrals.Gamma,
                   cfg.require("cost", "design").R0, cfg.require("noise", "design").Theta, s_grid,
                   window=window, rtol=cfg.analysis.rtol)


def analyze_file(cfg: Config, linear: str | Path) -> Any:
    """``dlqg analyze``: the structure analysis of a linearization, without designing.

    The sampled system's ``Phi`` and ``Gamma`` are the design's interval
    integrals of ``linear`` (exact where time-invariant), so the figures equal
    those ``dlqg design`` stores. Returns the
    :class:`~dlqg_cli.analysis.StructureAnalysis`.
    """
    from .design import interval_integrals

    cfg.require("cost", "analyze")
    cfg.require("noise", "analyze")
    lin, cfg = read_input(linear, "linearize", cfg, ("t_samples", "t_grid", "A", "B", "C"))
    cost = cfg.cost
    t_grid = lin["t_grid"]
    n = cfg.n
    tau = float(lin.attrs.get("delay", 0.0))
    if tau:  # the switching grid's two parts per interval, composed (as the design's integrals are)
        from .design import timing_integrals

        ii = timing_integrals(lin["t_samples"], tau, t_grid, lin["A"], lin["B"], np.zeros((n, n)), cost.R0,
                              np.zeros((n, n)), (t_grid.shape[1] - 1) // 2).whole()
    else:
        ii = interval_integrals(lin["t_samples"], t_grid, lin["A"], lin["B"], np.zeros((n, n)), cost.R0,
                                np.zeros((n, n)), (t_grid.shape[1] - 1) // 2)
    return structure_analysis(cfg, lin, ii)


def analysis_group(an: Any) -> tuple[dict[str, Any], dict[str, str]]:
    """The ``analysis/`` group of a design artifact: its datasets and their descriptions.

    One dataset per window time and per :data:`dlqg_cli.analysis.FIELDS` entry and kind.
    """
    from .analysis import FIELDS, KINDS, WINDOWS

    data = {f"analysis/{name}": getattr(an.reachability, name) for name in WINDOWS}
    text = {f"analysis/{name}": what for name, what in WINDOWS.items()}
    for kind in KINDS:
        data |= {f"analysis/{kind}/{name}": getattr(getattr(an, kind), name) for name in FIELDS}
        text |= {f"analysis/{kind}/{name}": f"{what} ({kind})" for name, (_, what) in FIELDS.items()}
    return data, text


@dataclass(frozen=True)
class SimulationProblem:
    """What ``dlqg simulate`` simulates, read from a config and a controller artifact.

    ``simulate(*args, runs=runs, seed=seed, **options)`` runs it, and
    ``simulate_blocks(*args, blocks=..., runs=runs, seed=seed, **options)``
    any range of its 64-run blocks, anywhere (the sweep's Dask engine).
    """

    ctrl: Artifact
    args: tuple  # plant, compensator, uncertainty, Q0, R0, F0
    options: dict[str, Any]  # simulate's keyword options but workers and progress
    runs: int
    seed: int
    hold: Any  # (hold law, samples) of --hold-time, or None
    noise_differs: bool
    cfg: Config | None = None  # the config the problem was made with: the one given, agreeing with ctrl


def _timing_fields(ctrl: Artifact) -> dict[str, Any]:
    """The :class:`~dlqg_cli.simulate.Compensator` fields of a delayed or current-estimator design."""
    if "estimator" not in ctrl.attrs:
        return {}
    out = {"estimator": str(ctrl.attrs["estimator"]), "delay": float(ctrl.attrs["delay"])}
    for name in ("Lu", "Gamma1", "Gamma2", "K"):
        if name in ctrl:
            out[name] = ctrl[name]
    return out


def simulation_problem(cfg: Config, controller: str | Path, *, runs: int | None = None, seed: int | None = None,
                       open_loop: bool = False, hold_time: float | None = None, controller_object: Any = None,
                       output: str | Path | None = None) -> SimulationProblem:
    """Read and check the inputs of :func:`simulate_file` (``output`` only names the stage in messages)."""
    from .checks import as_int
    from .noise import plant_noise
    from .simulate import Compensator, Uncertainty

    sim = cfg.simulation
    runs = sim.runs if runs is None else as_int(runs, "--runs", minimum=1)
    seed = sim.seed if seed is None else as_int(seed, "--seed", minimum=0)
    cfg.require("noise", "simulate")
    cfg.require("cost", "simulate")
    ctrl, cfg = read_input(controller, "design", cfg, DESIGN_DATASETS, output=output)
    noise, cost = cfg.noise, cfg.cost
    s = int(ctrl.attr("substeps"))
    from .budget import check_budget, estimate_simulate, may_run_compiled

    hold = None
    if hold_time is not None:  # known before the budget: the hold lengthens the horizon
        from .hold import hold_from_artifact, hold_samples

        hold = hold_from_artifact(ctrl)
        if hold is None:
            raise ConfigError(f"{ctrl.path} has no hold law: design it with design.hold = true", key="--hold-time")
        hold = (hold, hold_samples(hold_time, hold.sample_time))
    check_budget(estimate_simulate(ctrl["t_samples"].size - 1, s, cfg.n, cfg.m, cfg.p, runs=runs,
                                   noise_substeps=sim.noise_substeps, chunk_size=sim.chunk_size,
                                   store_runs=sim.store_runs, workers=sim.workers,
                                   compiled=may_run_compiled(cfg, cfg.simulation_plant()),
                                   hold_samples=0 if hold is None else hold[1], hold_time=hold_time), cfg.budget)
    comp = Compensator(t_samples=ctrl["t_samples"], substeps=s, u_nominal=ctrl["u_nominal"],
                       x_nominal=ctrl["x_nodes"], y_nominal=ctrl["y_nominal"], Phi=ctrl["Phi"],
                       Gamma=ctrl["Gamma"], C=ctrl["C"], L=ctrl["L"], H=ctrl["H"], dxhat0=ctrl["dxhat0"],
                       **_timing_fields(ctrl))
    if hold is not None:
        from .hold import extend_compensator

        comp = extend_compensator(comp, *hold)
    truth, noise_differs = plant_noise(noise, sim)  # [noise] with the [simulation] overrides
    unc = Uncertainty(**truth, Xi_convention=noise.Xi_convention)
    options = dict(open_loop=open_loop, u_limit=sim.u_limit, noise_substeps=sim.noise_substeps,
                   chunk_size=sim.chunk_size, store_runs=sim.store_runs, engine=sim.engine,
                   controller=controller_object, max_diverged_fraction=sim.max_diverged_fraction)
    return SimulationProblem(ctrl=ctrl, args=(cfg.simulation_plant(), comp, unc, cost.Q0, cost.R0, cost.F0),
                             options=options, runs=runs, seed=seed, hold=hold, noise_differs=noise_differs, cfg=cfg)


def simulate_file(
    cfg: Config,
    controller: str | Path,
    output: str | Path,
    *,
    runs: int | None = None,
    seed: int | None = None,
    open_loop: bool = False,
    hold_time: float | None = None,
    controller_object: Any = None,
    command: str = "",
    progress: Progress = None,
    result: Any = None,
) -> tuple[Path, Any]:
    """``dlqg simulate``: Monte-Carlo runs of the nonlinear plant under the compensator.

    ``runs`` and ``seed`` override ``[simulation]``; ``hold_time`` (seconds)
    runs the design's hold law (``design.hold``) that long after ``t_f``;
    ``controller_object`` replaces the built-in compensator by any per-sample
    controller (:mod:`dlqg_cli.simulate.controller`), e.g. the exported C.
    ``result``: the :class:`~dlqg_cli.simulate.SimulationResult` of this very
    problem, computed elsewhere (merged from blocks): only the artifact is written.
    Returns the path written and the :class:`~dlqg_cli.simulate.SimulationResult`.
    """
    from .simulate import simulate

    check_stage_output(cfg, output, "simulate", controller)
    prob = simulation_problem(cfg, controller, runs=runs, seed=seed, open_loop=open_loop, hold_time=hold_time,
                              controller_object=controller_object, output=output)
    cfg = prob.cfg
    sim, noise = cfg.simulation, cfg.noise
    ctrl, runs, seed, hold, noise_differs = prob.ctrl, prob.runs, prob.seed, prob.hold, prob.noise_differs
    plant, comp = prob.args[0], prob.args[1]
    s = int(ctrl.attr("substeps"))
    res = result if result is not None else simulate(*prob.args, runs=runs, seed=seed, workers=sim.workers,
                                                     progress=progress, **prob.options)
    if hold is not None:
        predicted = _held_prediction(ctrl, cfg, *hold, open_loop)
    else:
        predicted = float(ctrl.attr("expected_cost")) if not open_loop else _open_loop_prediction(ctrl, cfg)
    se = res.cost_standard_error
    z = (res.mean_cost - predicted) / se if se and np.isfinite(se) and se > 0 else float("nan")
    su, iu, ou = plant.state_units, plant.input_units, plant.output_units
    data = {
        "t_samples": res.t_samples, "t_nodes": res.t_nodes, "x_nominal": comp.x_nominal[::s], "x_nodes": comp.x_nominal,
        "u_nominal": comp.u_nominal, "runs/cost": res.cost, "runs/final_error": res.final_error,
        "runs/max_deviation": res.max_deviation, "runs/peak_input": res.peak_input,
        "dx_mean": res.dx_mean, "dx_second_moment": res.dx_second_moment,
        "stored/x": res.x, "stored/u": res.u, "stored/y": res.y, "stored/xhat": res.xhat,
    }
    if res.diverged_runs.size:  # which runs left the finite range, and when: out of every statistic
        data |= {"diverged/run": res.diverged_runs, "diverged/t": res.diverged_t}
    data |= {"dx_node_mean": res.dx_node_mean, "dx_node_std": res.dx_node_std}
    state, inp, out = column_units(su), column_units(iu), column_units(ou)
    units = {"diverged/t": "s", "t_samples": "s", "t_nodes": "s", "x_nominal": state, "x_nodes": state, "u_nominal": inp,
             "runs/final_error": state, "runs/max_deviation": state, "runs/peak_input": inp, "stored/x": state,
             "stored/u": inp, "stored/y": out, "stored/xhat": state, "dx_mean": state, "dx_node_mean": state,
             "dx_node_std": state}
    attrs = {k: ctrl.attrs[k] for k in ("state_names", "input_names", "output_names", "state_units",
                                        "input_units", "output_units", "method") if k in ctrl.attrs}
    traj = cfg.trajectory
    attrs |= {
        "runs": runs, "seed": seed, "open_loop": open_loop, "substeps": s, "noise_substeps": sim.noise_substeps,
        "mean_cost": res.mean_cost, "cost_standard_error": se, "predicted_cost": predicted, "z_score": z,
        "u_max": None if traj is None else traj.u_max.tolist(),
        "u_limit": None if sim.u_limit is None else sim.u_limit.tolist(),
        "plant_overrides": dict(sim.plant or {}),
        # the plant's truth against what the design assumed (summary.md says so)
        "plant_differs": bool(sim.plant), "noise_differs": noise_differs,
        "Xi_convention": noise.Xi_convention, "engine": res.engine, "diverged_runs": int(res.diverged_runs.size),
    }
    if comp.timed:
        attrs |= {"estimator": comp.estimator, "delay": comp.delay}
    if hold is not None:  # the horizon runs on past t_f: say where and for how long
        N = ctrl["t_samples"].size - 1
        attrs |= {"hold_samples": int(hold[1]), "hold_start": float(res.t_samples[N]),
                  "hold_time": float(res.t_samples[-1] - res.t_samples[N]), "hold_time_units": "s"}
    path = write_artifact(output, "simulate", data, attrs=attrs | provenance_attrs(cfg), units=units,
                          config_toml=cfg.to_toml(),
                          inputs=[ctrl], command=command, dims=(cfg.n, cfg.m, cfg.p))
    return path, res


def _open_loop_prediction(ctrl: Artifact, cfg: Config) -> float:
    """Linear prediction of the open-loop cost: the moment propagation with zero gains."""
    from .design import IntervalIntegrals, expected_cost_moments

    ii = IntervalIntegrals(**{k: ctrl[k] for k in ("Phi", "Gamma", "Qk", "Mk", "Rk", "Wk", "Vk")})
    noise, cost = cfg.noise, cfg.cost
    moments = expected_cost_moments(ii, np.zeros_like(ctrl["L"]), ctrl["H"], ctrl["C"], noise.Theta,
                                    noise.Sigma0, ctrl["dxhat0"], cost.F0)
    return float(moments.cost)


def _held_prediction(ctrl: Artifact, cfg: Config, hold: Any, samples: int, open_loop: bool) -> float:
    """Linear prediction of the cost with ``samples`` samples of the hold law after t_f (moment propagation)."""
    from .design import IntervalIntegrals, expected_cost_moments
    from .hold import extend_integrals

    ii = extend_integrals(IntervalIntegrals(**{k: ctrl[k] for k in ("Phi", "Gamma", "Qk", "Mk", "Rk", "Wk", "Vk")}),
                          hold, samples)
    cat = lambda a, h: np.concatenate([a, np.broadcast_to(h, (samples,) + h.shape)])  # noqa: E731
    L = cat(ctrl["L"], hold.L)
    moments = expected_cost_moments(ii, np.zeros_like(L) if open_loop else L, cat(ctrl["H"], hold.H),
                                    cat(ctrl["C"], hold.C), cfg.noise.Theta, cfg.noise.Sigma0, ctrl["dxhat0"],
                                    cfg.cost.F0, estimate_shift=(ctrl["L"].shape[0], hold.estimate_shift))
    return float(moments.cost)


def _names(model: Any) -> dict[str, list[str]]:
    return {
        "state_names": list(model.state_names), "input_names": list(model.input_names),
        "output_names": list(model.output_names), "state_units": list(model.state_units),
        "input_units": list(model.input_units), "output_units": list(model.output_units),
    }


#: File names of the artifacts `dlqg run` writes into its directory, by stage.
RUN_FILES = {
    "optimize": "trajectory.h5",
    "linearize": "linear.h5",
    "design": "controller.h5",
    "simulate": "simulation.h5",
    "simulate_open_loop": "open_loop.h5",
}


def run_pipeline(
    cfg: Config,
    outdir: str | Path,
    *,
    runs: int | None = None,
    seed: int | None = None,
    command: str = "",
    stage_started: Callable[[str], None] | None = None,
    progress: Progress = None,
    report_worker: Any = None,
) -> dict[str, Any]:
    """``dlqg run``: optimize, linearize, design, simulate (closed and open loop) and report.

    Parameters
    ----------
    cfg : Config
    outdir : path
        Every artifact and the report go here (names in :data:`RUN_FILES`).
    runs, seed : int, optional
        Override ``[simulation]``.
    stage_started : callable, optional
        Called with the stage name as each stage begins.
    progress : callable, optional
        Passed to the optimize and simulate stages.
    report_worker : dlqg_cli.report.processes.FigureWorker, optional
        A figure process for the report to draw in (``dlqg run`` forks it
        before any thread starts); the report closes it, the caller too if
        an earlier stage fails (closing is idempotent).

    Returns
    -------
    dict
        ``"paths"``: what was written, by stage; ``"report"``: the
        :class:`~dlqg_cli.report.Report`; ``"trajectory"``, ``"design"``,
        ``"simulation"``, ``"open_loop"``: the in-memory results.
    """
    from .artifacts import recorded_as
    from .checks import as_int
    from .report import write_report
    from .rundir import staged_directory

    from .budget import check_run_budget

    out = Path(outdir)
    note = stage_started or (lambda stage: None)
    runs = None if runs is None else as_int(runs, "--runs", minimum=1)
    check_run_budget(cfg, runs)
    with staged_directory(out, run_file_names(), inputs=[cfg.source]) as tmp, recorded_as(tmp, out):
        paths: dict[str, Path] = {}
        note("optimize")
        paths["optimize"], traj = optimize_file(cfg, tmp / RUN_FILES["optimize"], command=command, progress=progress)
        note("linearize")
        paths["linearize"] = linearize_file(cfg, paths["optimize"], tmp / RUN_FILES["linearize"], command=command)
        note("design")
        paths["design"], des = design_file(cfg, paths["linearize"], tmp / RUN_FILES["design"], command=command)
        note("simulate")
        paths["simulate"], sim = simulate_file(cfg, paths["design"], tmp / RUN_FILES["simulate"], runs=runs,
                                               seed=seed, command=command, progress=progress)
        note("simulate (open loop)")
        paths["simulate_open_loop"], open_sim = simulate_file(
            cfg, paths["design"], tmp / RUN_FILES["simulate_open_loop"], runs=runs, seed=seed, open_loop=True,
            command=command, progress=progress)
        note("report")
        report = write_report([paths["simulate"], paths["simulate_open_loop"], paths["design"], paths["optimize"]],
                              tmp, worker=report_worker)
        paths |= {"report": report.index, "summary": report.summary} | {f.path.stem: f.path for f in report.figures}
    # what was built in tmp now lives in out
    paths = {k: out / Path(v).relative_to(tmp) for k, v in paths.items()}
    report = _moved_report(report, tmp, out)
    return {"paths": paths, "report": report, "trajectory": traj, "design": des, "simulation": sim,
            "open_loop": open_sim}


def run_file_names() -> set[str]:
    """Every file name `dlqg run` writes into its directory (artifacts and report).

    The report's figure names come from the report itself
    (``report.figures.FIGURE_NAMES``), so a new figure is known here too.
    """
    try:
        from .report.figures import FIGURE_NAMES as figures
    except ImportError:  # a report module without the figures split
        from . import report

        figures = getattr(report, "FIGURE_NAMES", None) or getattr(report, "_FIGURE_NAMES", ())
    return set(RUN_FILES.values()) | {"summary.md", "index.md"} | set(figures)


def _moved_report(report: Any, old: Path, new: Path) -> Any:
    import dataclasses

    move = lambda p: new / Path(p).relative_to(old)  # noqa: E731
    figures = [dataclasses.replace(f, path=move(f.path)) for f in report.figures]
    return dataclasses.replace(report, directory=new, figures=figures, summary=move(report.summary),
                               index=move(report.index))
