"""The run configuration: one TOML file, validated into frozen dataclasses.

Every stage reads the sections it needs from one file::

    [model]       kind and parameters of the plant
    [output]      which states are measured (or a C matrix)
    [trajectory]  the optimisation problem for the ideal response
    [noise]       Sigma0, Xi, Theta and the mean initial state
    [cost]        Q0, R0, F0 of the continuous-time cost (paper eq. 9)
    [linearize]   the grid the Jacobians (and the design's integrals) use
    [design]      the compensator design method
    [simulation]  Monte-Carlo settings, plant overrides, saturation
    [budget]      the memory and time a stage may need (checked before it starts)

Matrices are nested arrays; a flat array is a diagonal. ``--set
section.key=VALUE`` overrides any key before validation. The resolved config
(defaults filled in, matrices written out in full) writes back to TOML with
:meth:`Config.to_toml`, and loading that text gives an equal config.

The key tables below (:data:`KEYS`) are the single source of truth: the
loader, the writer and the README's key reference all follow them.
"""

from __future__ import annotations

import difflib
import re
import tomllib
import unicodedata
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from .checks import (unknown_key, as_float, as_int, as_matrix, as_vector, check_grid, check_objective_keys, check_pd,
                     check_psd, describe)
from .errors import ConfigError
from .methods import DELAYED_FORM, ESTIMATORS, METHODS

__all__ = [
    "KEYS",
    "Config",
    "Key",
    "load_config",
    "read_config_document",
    "parse_config",
    "apply_overrides",
    "parse_override",
]


_REQUIRED = object()


@dataclass(frozen=True)
class Key:
    """One config key: its type, shape, default and meaning.

    ``kind`` is one of ``float``, ``float+`` (positive), ``int``, ``str``,
    ``bool``, ``names``, ``vec:D``, ``bound:D`` (vector, inf allowed),
    ``vec+:D`` (positive), ``mat:D`` or ``mat:R,C``, where D, R, C are the
    model dimensions n, m, p. ``check`` is ``psd`` or ``pd`` for matrices.
    """

    kind: str
    default: Any = None
    doc: str = ""
    check: str | None = None
    choices: tuple[str, ...] = ()
    units: str = ""


def _k(kind: str, default: Any = None, doc: str = "", **kw: Any) -> Key:
    return Key(kind, default, doc, **kw)


KEYS: dict[str, dict[str, Key]] = {
    "model": {
        "kind": _k("str", "two_link", "'two_link', 'lti', 'urdf' (a robot from its URDF; needs the robots extra) "
                                       "or 'package.module:factory' for a user model"),
        # model parameters are validated by the model kind (see models.registry)
    },
    "output": {
        "measured": _k("names", None, "names of the measured states (y = those states)"),
        "C": _k("mat:p,n", None, "output matrix y = C x (instead of measured)"),
    },
    "trajectory": {
        "objective": _k("str", "time", "'time' (minimum final time), 'quadratic' (fixed final time) or 'hold' "
                        "(the plant at rest at x_initial, no optimisation)", choices=("time", "quadratic", "hold")),
        "x_initial": _k("vec:n", _REQUIRED, "initial state x(t_0)"),
        "x_final": _k("vec:n", None, "target final state x(t_f) (required for objective='time')"),
        "u_max": _k("vec+:m", _REQUIRED, "input bounds |u_i| <= u_max_i"),
        "segments": _k("int", None, "number N of sampling intervals (time-optimal: T = t_f / N)"),
        "sample_time": _k("float+", None, "sample time T, s (time-optimal: least N with N T reachable)", units="s"),
        "final_time": _k("float+", None, "final time t_f, s (objective='quadratic'; or give segments and "
                                         "sample_time)", units="s"),
        "sample_instants": _k("times", None, "aperiodic sampling instants [t_0, ..., t_N], s, strictly increasing "
                              "from 0 (objective='quadratic'; gives segments = N and final_time = t_N)", units="s"),
        "sample_fractions": _k("times", None, "aperiodic sampling instants as fractions [0, ..., 1] of the "
                               "optimised t_f, strictly increasing (objective='time'; gives segments = N)"),
        "substeps": _k("int", 10, "RK4 steps per sampling interval of the trajectory and the simulated plant"),
        "x_min": _k("bound:n", None, "lower state bounds at every integration node (-inf: none)"),
        "x_max": _k("bound:n", None, "upper state bounds at every integration node (inf: none)"),
        "max_segments": _k("int", 200, "largest N tried in fixed-sample-time mode"),
        "starts": _k("int", 3, "starting guesses of the time-optimal search, tried in order until one converges"),
        "Qx": _k("mat:n", None, "quadratic objective: state weight about x_ref", check="psd"),
        "Ru": _k("mat:m", None, "quadratic objective: input weight about u_ref", check="psd"),
        "Fx": _k("mat:n", None, "quadratic objective: terminal weight about x_final", check="psd"),
        "x_ref": _k("vec:n", None, "quadratic objective: state reference (default x_final or 0)"),
        "u_ref": _k("vec:m", None, "quadratic objective: input reference (default 0)"),
        "terminal_constraint": _k("bool", False, "quadratic objective: also require x(t_f) = x_final"),
    },
    "noise": {
        "x0_mean": _k("vec:n", None, "mean initial state xbar_0 (default trajectory.x_initial)"),
        "Sigma0": _k("mat:n", _REQUIRED, "covariance of the initial state", check="psd"),
        "Xi": _k("mat:n", _REQUIRED, "process noise: white-noise intensity (eq. 5) or held-step variance "
                 "(see Xi_convention)", check="psd"),
        "Theta": _k("mat:p", _REQUIRED, "covariance of each sampled measurement error", check="pd"),
        "Xi_convention": _k("str", "intensity", "'intensity' (eq. 5) or 'held_step_variance': a draw of "
                            "N(0, Xi) held over each RK4 step (section 5; the design uses Xi T/substeps)",
                            choices=("intensity", "held_step_variance")),
    },
    "cost": {
        "Q0": _k("mat:n", _REQUIRED, "state weight of the continuous cost (eq. 9)", check="psd"),
        "R0": _k("mat:m", _REQUIRED, "input weight of the continuous cost", check="pd"),
        "F0": _k("mat:n", _REQUIRED, "terminal weight", check="psd"),
    },
    "linearize": {
        "substeps": _k("int", 80, "RK4 steps per sampling interval of the Jacobian grid the design integrates on "
                                  "(the nominal is re-integrated on it; exact integrals where time-invariant)"),
    },
    "design": {
        "method": _k("str", "digital", "'digital' (the paper), 'discrete' or 'emulated'", choices=METHODS),
        "rtol": _k("float+", 1e-6, "warn when the predicted cost or a gain is uncertain beyond this (relative)"),
        "estimator": _k("str", "predictor", "the estimate the input uses: 'predictor' (from y_0 .. y_{k-1}, "
                        "the paper) or 'current' (from y_0 .. y_k: read y_k at t_k, write u_k at t_k + delay)",
                        choices=ESTIMATORS),
        "delay": _k("float", 0.0, "computation delay tau, s: the input computed at t_k reaches the plant at "
                    "t_k + tau and is held until t_{k+1} + tau; 0 <= tau < the shortest sampling interval", units="s"),
        "hold": _k("bool", False, "append the stationary digital LQG that holds trajectory.x_final after t_f "
                                  "(x_initial for objective='hold'; it must be an equilibrium)"),
    },
    "analysis": {
        "window": _k("int", None, "samples per window of the controllability and reconstructibility analysis "
                                  "(default 2 n)"),
        "rtol": _k("float+", 1e-8, "a window is lost where its smallest scaled singular value is below this"),
    },
    "simulation": {
        "runs": _k("int", 1000, "number of Monte-Carlo runs"),
        "seed": _k("int", 0, "seed of the random number generator"),
        "store_runs": _k("int", 10, "number of runs whose full trajectories are stored"),
        "chunk_size": _k("int", None, "runs simulated at once (default: chosen for memory)"),
        "noise_substeps": _k("int", 1, "plant RK4 steps (each with its noise increment) per design RK4 step"),
        "workers": _k("int", 1, "threads simulating chunks in parallel (results do not change)"),
        "u_limit": _k("vec+:m", None, "actuator saturation |u_i| <= u_limit_i"),
        "plant": _k("table", None, "model parameters of the simulated plant that differ from [model]"),
        "x0_mean": _k("vec:n", None, "the plant's true mean initial state (default noise.x0_mean)"),
        "Sigma0": _k("mat:n", None, "the plant's true initial covariance (default noise.Sigma0)", check="psd"),
        "Xi": _k("mat:n", None, "the plant's true process noise, read as noise.Xi_convention says (default noise.Xi)",
                 check="psd"),
        "Theta": _k("mat:p", None, "the plant's true measurement noise (default noise.Theta)", check="psd"),
        "engine": _k("str", "auto", "'auto' (compiled when the model has kernels), 'compiled' or 'numpy'",
                     choices=("auto", "compiled", "numpy")),
        "max_diverged_fraction": _k("float", 0.01, "runs that diverge (leave the finite range) are left out of "
                                                   "the statistics with a warning up to this fraction of the "
                                                   "runs, in [0, 1); beyond it the simulation fails"),
    },
    "budget": {
        "max_memory_gib": _k("float+", None, "memory a stage may need, GiB (default: what is available); a stage "
                                             "whose estimated peak exceeds it is refused before it starts"),
        "max_seconds": _k("float+", 3600.0, "time a stage may need, s; a stage whose lower-bound estimate exceeds "
                                           "it is refused before it starts", units="s"),
    },
}

# Floats in a half-open range [low, high).
_FLOAT_RANGE = {"simulation.max_diverged_fraction": (0.0, 1.0)}

# Integers with a lower bound (the rest are checked by the kinds above).
_INT_MIN = {
    "trajectory.segments": 1, "trajectory.substeps": 1, "trajectory.max_segments": 1,
    "trajectory.starts": 1, "simulation.runs": 1, "simulation.seed": 0,
    "linearize.substeps": 1, "analysis.window": 1, "simulation.store_runs": 0, "simulation.chunk_size": 1, "simulation.noise_substeps": 1,
    "simulation.workers": 1,
}


# -- sections as dataclasses ---------------------------------------------------


class _Section:
    """Frozen config section; equality compares arrays by value."""

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        for name in self.__dataclass_fields__:  # type: ignore[attr-defined]
            a, b = getattr(self, name), getattr(other, name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                if a is None or b is None or not np.array_equal(a, b):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True, eq=False)
class ModelConfig(_Section):
    kind: str
    params: Mapping[str, Any]
    #: The sha256 of each file the model was read from, by its config key (``model.urdf``):
    #: artifacts record it, so that a file changed between stages is caught like a changed key.
    files: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class OutputConfig(_Section):
    measured: tuple[str, ...] | None = None
    C: NDArray | None = None


@dataclass(frozen=True, eq=False)
class TrajectoryConfig(_Section):
    objective: str
    x_initial: NDArray
    x_final: NDArray | None
    u_max: NDArray
    segments: int | None
    sample_time: float | None
    final_time: float | None
    sample_instants: NDArray | None
    sample_fractions: NDArray | None
    substeps: int
    x_min: NDArray | None
    x_max: NDArray | None
    max_segments: int
    starts: int
    Qx: NDArray | None
    Ru: NDArray | None
    Fx: NDArray | None
    x_ref: NDArray | None
    u_ref: NDArray | None
    terminal_constraint: bool


@dataclass(frozen=True, eq=False)
class NoiseConfig(_Section):
    x0_mean: NDArray
    Sigma0: NDArray
    Xi: NDArray
    Theta: NDArray
    Xi_convention: str = "intensity"


@dataclass(frozen=True, eq=False)
class CostConfig(_Section):
    Q0: NDArray
    R0: NDArray
    F0: NDArray


@dataclass(frozen=True, eq=False)
class LinearizeConfig(_Section):
    substeps: int = 80


@dataclass(frozen=True, eq=False)
class DesignConfig(_Section):
    method: str = "digital"
    rtol: float = 1e-6
    estimator: str = "predictor"
    delay: float = 0.0
    hold: bool = False


@dataclass(frozen=True, eq=False)
class AnalysisConfig(_Section):
    window: int | None = None
    rtol: float = 1e-8


@dataclass(frozen=True, eq=False)
class SimulationConfig(_Section):
    runs: int = 1000
    seed: int = 0
    store_runs: int = 10
    chunk_size: int | None = None
    noise_substeps: int = 1
    workers: int = 1
    u_limit: NDArray | None = None
    plant: Mapping[str, Any] | None = None
    x0_mean: NDArray | None = None
    Sigma0: NDArray | None = None
    Xi: NDArray | None = None
    Theta: NDArray | None = None
    engine: str = "auto"
    max_diverged_fraction: float = 0.01


@dataclass(frozen=True, eq=False)
class BudgetConfig(_Section):
    max_memory_gib: float | None = None
    max_seconds: float = 3600.0


_SECTION_TYPES = {
    "model": ModelConfig, "output": OutputConfig, "trajectory": TrajectoryConfig,
    "noise": NoiseConfig, "cost": CostConfig, "linearize": LinearizeConfig, "design": DesignConfig,
    "analysis": AnalysisConfig, "simulation": SimulationConfig,
    "budget": BudgetConfig,
}


#: The sections without defaults, and the stages that need them (pipeline's ``cfg.require``).
NEEDED_BY: dict[str, tuple[str, ...]] = {"trajectory": ("optimize",), "noise": ("design", "simulate"),
                                         "cost": ("design", "simulate")}
_STAGE_ORDER = ["optimize", "linearize", "design", "simulate", "report"]


def _and(words: list[str]) -> str:
    return words[0] if len(words) == 1 else ", ".join(words[:-1]) + " and " + words[-1]


@dataclass(frozen=True, eq=False)
class Config(_Section):
    """A validated run configuration.

    Sections that the file does not have are ``None``; a stage that needs one
    asks for it with :meth:`require`, which names the file and section.
    """

    model: ModelConfig
    output: OutputConfig
    trajectory: TrajectoryConfig | None
    noise: NoiseConfig | None
    cost: CostConfig | None
    linearize: LinearizeConfig
    design: DesignConfig
    simulation: SimulationConfig
    n: int
    m: int
    p: int
    budget: BudgetConfig = field(default_factory=BudgetConfig)
    analysis: AnalysisConfig = field(default_factory=AnalysisConfig)
    source: str = field(default="<config>", compare=False)
    base_dir: Path | None = field(default=None, compare=False)
    #: Dotted keys given by ``--set`` (not by the file): an input artifact's values for them are
    #: what its stage was told, which a later stage takes over (see :func:`dlqg_cli.stages.inputs.agree`).
    overridden: tuple[str, ...] = field(default=(), compare=False)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Config):
            return NotImplemented
        return all(getattr(self, s) == getattr(other, s) for s in _SECTION_TYPES)

    __hash__ = None  # type: ignore[assignment]

    def missing_sections(self) -> str | None:
        """One line naming the sections this config lacks and the stages that will refuse it; None if complete."""
        missing = [name for name in NEEDED_BY if getattr(self, name) is None]
        if not missing:
            return None
        stages = sorted({stage for name in missing for stage in NEEDED_BY[name]}, key=_STAGE_ORDER.index)
        return (f"{self.source}: no " + ", ".join(f"[{name}]" for name in missing)
                + f": {_and(stages)} will refuse it (dlqg run needs every section)")

    def require(self, section: str, needed_by: str) -> Any:
        """The section, or a ConfigError naming the file, the section and the stage."""
        value = getattr(self, section)
        if value is None:
            raise ConfigError(f"missing section [{section}] (needed by {needed_by})", source=self.source)
        return value

    # -- models ----------------------------------------------------------------
    def design_model(self):
        """The model the design is based on, with its output map."""
        return _build_plant(self, self.model.params)

    def simulation_plant(self):
        """The simulated plant: the design model with ``[simulation.plant]`` overrides."""
        params = dict(self.model.params)
        params.update(self.simulation.plant or {})
        return _build_plant(self, params)

    # -- writing ---------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain TOML-writable dict of the resolved config (``None`` values omitted)."""
        out: dict[str, Any] = {"model": {"kind": self.model.kind, **_plain(dict(self.model.params))}}
        for name in ("output", "trajectory", "noise", "cost", "linearize", "design", "analysis", "simulation",
                     "budget"):
            section = getattr(self, name)
            if section is None:
                continue
            table = {}
            for key in KEYS[name]:
                value = getattr(section, key)
                if value is not None:
                    table[key] = _plain(value)
            if name == "trajectory":  # the instants give N (and t_f): an override of them must not meet stale ones
                implied = ("segments", "final_time") if "sample_instants" in table else ("segments",)
                for key in implied if {"sample_instants", "sample_fractions"} & set(table) else ():
                    table.pop(key, None)
            if table:
                out[name] = table
        return out

    def to_toml(self) -> str:
        """The resolved config as TOML text; :func:`parse_config` of it gives an equal config."""
        import tomli_w

        return tomli_w.dumps(self.to_dict())


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, tuple):
        return list(value)
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    return value


def _build_plant(cfg: Config, params: Mapping[str, Any]):
    from .models import LinearOutput
    from .models.registry import build_model

    model = build_model(cfg.model.kind, params, cfg.base_dir)
    if cfg.output.measured is not None:
        idx = [model.state_names.index(s) for s in cfg.output.measured]
        C = np.eye(model.n)[idx]
        return LinearOutput(model, C, cfg.output.measured, [model.state_units[i] for i in idx])
    if cfg.output.C is not None:
        p = cfg.output.C.shape[0]
        return LinearOutput(model, cfg.output.C, [f"y{i + 1}" for i in range(p)], [""] * p)
    return model


# -- reading -----------------------------------------------------------------------


def _dims(kind: str, n: int, m: int, p: int) -> list[int]:
    return [{"n": n, "m": m, "p": p}[d] for d in kind.split(":", 1)[1].split(",")]


def _convert(key: Key, value: Any, dotted: str, n: int, m: int, p: int) -> Any:
    kind = key.kind
    if kind == "str":
        if not isinstance(value, str):
            raise ConfigError(f"expected a string, got {describe(value)}", key=dotted)
        if key.choices and value not in key.choices:
            close = difflib.get_close_matches(value, key.choices, n=1, cutoff=0.5)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(
                f"expected one of {', '.join(map(repr, key.choices))}, got {value!r}{hint}", key=dotted
            )
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"expected true or false, got {describe(value)}", key=dotted)
        return value
    if kind == "int":
        return as_int(value, dotted, minimum=_INT_MIN.get(dotted))
    if kind == "float":
        value = as_float(value, dotted)
        if dotted in _FLOAT_RANGE and not _FLOAT_RANGE[dotted][0] <= value < _FLOAT_RANGE[dotted][1]:
            low, high = _FLOAT_RANGE[dotted]
            raise ConfigError(f"expected a number in [{low:g}, {high:g}), got {value!r}", key=dotted)
        return value
    if kind == "float+":
        return as_float(value, dotted, positive=True)
    if kind == "names":
        if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"expected a non-empty array of state names, got {describe(value)}", key=dotted)
        return tuple(value)
    if kind == "times":
        if not isinstance(value, list) or len(value) < 2:
            raise ConfigError(f"expected an array of at least 2 instants, got {describe(value)}", key=dotted)
        return as_vector(value, dotted, len(value))
    if kind == "table":
        if not isinstance(value, dict):
            raise ConfigError(f"expected a table, got {describe(value)}", key=dotted)
        return value
    dims = _dims(kind, n, m, p)
    if kind.startswith("vec"):
        return as_vector(value, dotted, dims[0], positive=kind.startswith("vec+"))
    if kind.startswith("bound"):
        return as_vector(value, dotted, dims[0], allow_inf=True)
    if kind.startswith("mat"):
        M = as_matrix(value, dotted, *dims)
        if key.check == "psd":
            check_psd(M, dotted)
        elif key.check == "pd":
            check_pd(M, dotted)
        return M
    raise AssertionError(f"unknown key kind {kind}")  # pragma: no cover - programming error


def _section(name: str, raw: Mapping[str, Any], n: int, m: int, p: int) -> dict[str, Any]:
    if not isinstance(raw, dict):
        raise ConfigError(f"expected a table [{name}], got {describe(raw)}", key=name)
    keys = KEYS[name]
    for k in raw:
        if k not in keys:
            raise unknown_key(k, list(keys), f"{name}.")
    out = {}
    for k, spec in keys.items():
        dotted = f"{name}.{k}"
        if k in raw:
            out[k] = _convert(spec, raw[k], dotted, n, m, p)
        elif spec.default is _REQUIRED:
            raise ConfigError(f"missing (required: {spec.doc})", key=dotted)
        else:
            out[k] = spec.default
    return out


def _check_instants(t: dict[str, Any]) -> None:
    """``sample_instants`` / ``sample_fractions``: one grid, increasing, ending right; fills ``segments``
    (and ``final_time`` from the instants)."""
    given = [k for k in ("sample_instants", "sample_fractions") if t[k] is not None]
    if not given:
        return
    if len(given) == 2:
        raise ConfigError("give sample_instants (fixed final time) or sample_fractions (time-optimal), not both",
                          key="trajectory.sample_fractions")
    key = given[0]
    dotted = f"trajectory.{key}"
    want = "quadratic" if key == "sample_instants" else "time"
    if t["objective"] != want:
        other = "sample_fractions" if want == "quadratic" else "sample_instants"
        raise ConfigError(f"only used by objective = {want!r} (objective = {t['objective']!r}"
                          + (f" takes {other})" if t["objective"] != "hold" else " has no grid to change)"),
                          key=dotted)
    grid = t[key]
    check_grid(grid, dotted, fractions=key == "sample_fractions")
    N = grid.size - 1
    if t["segments"] is not None and t["segments"] != N:
        raise ConfigError(f"segments = {t['segments']}, but {key} has {grid.size} instants (N = {N} intervals); "
                          "drop segments or make them agree", key=dotted)
    if t["sample_time"] is not None:
        raise ConfigError(f"sample_time = {t['sample_time']!r} conflicts with {key} (one grid: drop sample_time)",
                          key=dotted)
    if key == "sample_instants":
        tf = t["final_time"]
        if tf is not None and abs(grid[-1] - tf) > 1e-12 * tf:
            raise ConfigError(f"the last instant {grid[-1]!r} is not final_time = {tf!r} (drop final_time or make "
                              "them agree)", key=dotted)
        t["final_time"] = float(grid[-1])
    t["segments"] = N


def _check_trajectory(t: dict[str, Any]) -> None:
    # the rules the optimiser's problem states too: one implementation, in checks
    _check_instants(t)
    check_objective_keys(t)


def _check_timing(d: dict[str, Any], traj: dict[str, Any] | None) -> None:
    """``design.delay`` in ``[0, T)`` where the sample time is known here, and a method with a delayed form.

    A time-optimal problem with ``segments`` learns ``T = t_f / N`` only from optimize: the
    design stage checks the delay against the sampling instants then (:func:`check_delay`).
    """
    tau = d["delay"]
    if not (np.isfinite(tau) and tau >= 0.0):
        raise ConfigError(f"expected a computation time in seconds, 0 <= delay < the sample time, got {tau!r}",
                          key="design.delay")
    T = None
    if traj is not None:
        if traj["sample_instants"] is not None:
            T = float(np.min(np.diff(traj["sample_instants"])))
        elif traj["sample_fractions"] is not None:
            T = None  # the fractions of t_f: checked against the instants by the design stage
        elif traj["sample_time"] is not None:
            T = traj["sample_time"]
        elif traj["final_time"] is not None and traj["segments"] is not None:
            T = traj["final_time"] / traj["segments"]
    if T is not None and not tau < T:
        raise ConfigError(f"{tau:g} s is not below the sample time {T:g} s (the input computed at t_k must "
                          "reach the plant before t_{k+1})", key="design.delay")
    if tau > 0.0 and d["method"] not in DELAYED_FORM:
        raise ConfigError(_no_delayed_form(d["method"], tau), key="design.method")
    if d["hold"] and (tau > 0.0 or d["estimator"] != "predictor"):
        raise ConfigError("the hold law after t_f is the predictor without delay: not with design.delay > 0 or "
                          "design.estimator = 'current'", key="design.hold")


def _no_delayed_form(method: str, tau: float) -> str:
    """Why ``method`` has no design for a computation delay ``tau > 0`` (one line)."""
    return (f"method {method!r} has no form for design.delay = {tau:g} s: the continuous-time law has no state "
            f"for the input still being held; use method {' or '.join(map(repr, DELAYED_FORM))} (either estimator), "
            "or delay = 0")


def check_delay(delay: float, t_samples: Any, method: str) -> None:
    """The design stage's check of ``design.delay`` against the sampling instants and the method (exit 2)."""
    T = float(np.min(np.diff(np.asarray(t_samples, dtype=float))))
    if not delay < T:
        raise ConfigError(f"{delay:g} s is not below the shortest sampling interval {T:g} s (the input "
                          "computed at t_k must reach the plant before t_{k+1})", key="design.delay")
    if delay > 0.0 and method not in DELAYED_FORM:
        raise ConfigError(_no_delayed_form(method, delay), key="design.method")


def _check_hold_target(model: Any, t: dict[str, Any]) -> None:
    """``design.hold`` holds ``x_final`` (``x_initial`` for objective = 'hold'): it must be there and at rest."""
    from .equilibrium import equilibrium_input
    from .errors import NumericalError

    rest = t["objective"] == "hold"
    target, key = (t["x_initial"], "trajectory.x_initial") if rest else (t["x_final"], "trajectory.x_final")
    if target is None:
        raise ConfigError("needs trajectory.x_final, the state to hold after t_f (objective = 'hold' holds "
                          "x_initial instead)", key="design.hold")
    try:  # at t_0; the design checks again at t_f (a time-varying model may not stay at rest)
        equilibrium_input(model, target, 0.0, key=key)
    except NumericalError as exc:
        raise ConfigError(f"the hold needs {key.split('.')[1]} to be an equilibrium, but {exc}",
                          key="design.hold") from None


def parse_config(
    data: Mapping[str, Any],
    source: str = "<config>",
    base_dir: Path | None = None,
    overridden: Sequence[str] = (),
) -> Config:
    """Validate a TOML document (as a dict) into a :class:`Config`.

    Parameters
    ----------
    data : mapping
        The parsed TOML document.
    source : str
        Name used in error messages (normally the file path).
    base_dir : Path, optional
        Where user-model modules are also looked up.
    overridden : sequence of str
        Dotted keys set by ``--set``; errors about them name ``--set``.
    """
    try:
        cfg = _parse(data, source, base_dir)
        return replace(cfg, overridden=tuple(dict.fromkeys(overridden))) if overridden else cfg
    except ConfigError as exc:
        if exc.key and any(exc.key == k or exc.key.startswith(k + ".") or k.startswith(exc.key + ".")
                           for k in overridden):
            raise ConfigError(exc.message, key=f"{exc.key} (from --set)", source=exc.source or source) from None
        raise exc.with_source(source) from None


#: Unicode categories refused in names and units: controls (newline, tab, NUL, ...), format characters
#: (bidirectional overrides, zero-width joiners), line and paragraph separators, lone surrogates.
_UNPRINTABLE = frozenset({"Cc", "Cf", "Zl", "Zp", "Cs"})


def _check_labels(model: Any, kind: str, prefix: str = "model") -> None:
    """Refuse names and units holding characters that are not printable text.

    They label plots and tables and are copied into exported files (C
    comments, .mat, JSON); a newline or a bidirectional override there
    changes what a reader sees (or, unescaped, what a compiler reads).
    """
    for what in ("state", "input", "output"):
        for which in ("names", "units"):
            attr = f"{what}_{which}"
            for i, label in enumerate(getattr(model, attr, ())):
                if not isinstance(label, str):
                    continue  # the model protocol check reports the type
                bad = next((c for c in label if unicodedata.category(c) in _UNPRINTABLE), None)
                if bad is None:
                    continue
                if kind == "lti":  # a key of the config
                    key, where = f"{prefix}.{attr}", f"{attr}[{i}]"
                else:  # an attribute of the model's code
                    key, where = ("model.kind" if prefix == "model" else prefix), f"{kind}: {attr}[{i}]"
                raise ConfigError(f"{where} = {label!r} contains U+{ord(bad):04X}, a control or format "
                                  "character: names and units must be printable text", key=key)


def _plant_error(exc: ConfigError, overrides: Mapping[str, Any]) -> ConfigError:
    """A model's error about its ``model.<key>``, said of ``[simulation.plant]``, whose merged
    parameters it was built from: ``simulation.plant.<key>`` when the plant sets that key, else
    ``simulation.plant`` (the [model] value the plant's other overrides do not fit)."""
    key = exc.key or ""
    if not key.startswith("model."):
        return ConfigError(exc.message, key="simulation.plant")
    rest = key.removeprefix("model.")
    if rest.split(".")[0] in overrides:
        return ConfigError(exc.message, key=f"simulation.plant.{rest}")
    return ConfigError(f"{key}, with the plant's overrides: {exc.message}", key="simulation.plant")


def _parse(data: Mapping[str, Any], source: str, base_dir: Path | None) -> Config:
    from .models.registry import build_model, model_parameters, resolve_model_params

    for name in data:
        if name not in KEYS:
            raise unknown_key(name, list(KEYS))
    raw_model = data.get("model", {})
    if not isinstance(raw_model, dict):
        raise ConfigError(f"expected a table [model], got {describe(raw_model)}", key="model")
    kind = raw_model.get("kind", "two_link")
    if not isinstance(kind, str):
        raise ConfigError(f"expected a string, got {describe(kind)}", key="model.kind")
    params = resolve_model_params(kind, {k: v for k, v in raw_model.items() if k != "kind"})
    model = build_model(kind, params, base_dir)
    _check_labels(model, kind)
    n, m = model.n, model.m
    files = {"model.urdf": model.urdf_sha256} if kind == "urdf" else {}

    raw_output = data.get("output", {})
    if not isinstance(raw_output, dict):
        raise ConfigError(f"expected a table [output], got {describe(raw_output)}", key="output")
    for k in raw_output:
        if k not in KEYS["output"]:
            raise unknown_key(k, list(KEYS["output"]), "output.")
    if "measured" in raw_output and "C" in raw_output:
        raise ConfigError("give either measured or C, not both", key="output.measured")
    if kind == "lti" and "C" in params and raw_output:
        # [output] replaces the plant's own y = C x: model.C would be silently ignored
        which = "measured" if "measured" in raw_output else "C"
        raise ConfigError(f"both output.{which} and model.C define the output y: give one, not both",
                          key=f"output.{which}")
    if "measured" in raw_output:
        measured = _convert(KEYS["output"]["measured"], raw_output["measured"], "output.measured", n, m, 0)
        for s in measured:
            if s not in model.state_names:
                close = difflib.get_close_matches(s, model.state_names, n=1, cutoff=0.5)
                hint = f" (did you mean '{close[0]}'?)" if close else ""
                raise ConfigError(
                    f"unknown state {s!r}{hint}; the states are {', '.join(model.state_names)}",
                    key="output.measured",
                )
        if len(set(measured)) != len(measured):
            raise ConfigError(f"lists a state twice: {list(measured)}", key="output.measured")
        output = OutputConfig(measured=measured)
        p = len(measured)
    elif "C" in raw_output:
        C_raw = raw_output["C"]
        rows = len(C_raw) if isinstance(C_raw, list) and all(isinstance(r, list) for r in C_raw) else 0
        if rows == 0:
            raise ConfigError(f"expected a px{n} matrix (nested arrays), got {describe(C_raw)}", key="output.C")
        output = OutputConfig(C=as_matrix(C_raw, "output.C", rows, n))
        p = rows
    else:
        output = OutputConfig()
        p = model.p

    sections: dict[str, Any] = {}
    for name in ("trajectory", "noise", "cost"):
        if name in data:
            values = _section(name, data[name], n, m, p)
            if name == "trajectory":
                _check_trajectory(values)
            sections[name] = values
    if "noise" in sections and sections["noise"]["x0_mean"] is None:
        if "trajectory" not in sections:
            raise ConfigError("missing (needed when there is no [trajectory] to take x_initial from)",
                              key="noise.x0_mean")
        sections["noise"]["x0_mean"] = sections["trajectory"]["x_initial"]
    linearize = _section("linearize", data.get("linearize", {}), n, m, p)
    design = _section("design", data.get("design", {}), n, m, p)
    analysis = _section("analysis", data.get("analysis", {}), n, m, p)
    simulation = _section("simulation", data.get("simulation", {}), n, m, p)
    budget = _section("budget", data.get("budget", {}), n, m, p)
    _check_timing(design, sections.get("trajectory"))
    if design["hold"] and "trajectory" in sections:
        _check_hold_target(model, sections["trajectory"])
    if simulation["plant"] is not None:
        if model_parameters(kind) is None:
            # user models: the factory judges the merged parameters
            try:
                sim_model = build_model(kind, {**params, **simulation["plant"]}, base_dir)
            except ConfigError as exc:
                raise ConfigError(exc.message, key="simulation.plant") from None
            simulation["plant"] = dict(simulation["plant"])
        else:
            merged = resolve_model_params(kind, {**params, **simulation["plant"]}, prefix="simulation.plant")
            if kind == "urdf":  # a table of named joints changes those joints of [model]'s values
                from .models.urdf import merge_overrides

                merged = merge_overrides(params, {k: merged[k] for k in simulation["plant"]}, model.joint_names)
            simulation["plant"] = {k: merged[k] for k in simulation["plant"]}
            try:
                sim_model = build_model(kind, merged, base_dir)
            except ConfigError as exc:
                raise _plant_error(exc, simulation["plant"]) from None
            if kind == "urdf" and "urdf" in simulation["plant"]:
                files["simulation.plant.urdf"] = sim_model.urdf_sha256
        _check_labels(sim_model, kind, "simulation.plant")
        # Without [output] the plant's own g is measured, so p must match too.
        own_output = output.measured is None and output.C is None
        if (sim_model.n, sim_model.m) != (n, m) or (own_output and sim_model.p != p):
            raise ConfigError(
                f"changes the plant's dimensions to n={sim_model.n}, m={sim_model.m}, p={sim_model.p} "
                f"(the design model has n={n}, m={m}, p={model.p})",
                key="simulation.plant",
            )

    return Config(
        model=ModelConfig(kind=kind, params=params, files=files),
        output=output,
        trajectory=TrajectoryConfig(**sections["trajectory"]) if "trajectory" in sections else None,
        noise=NoiseConfig(**sections["noise"]) if "noise" in sections else None,
        cost=CostConfig(**sections["cost"]) if "cost" in sections else None,
        linearize=LinearizeConfig(**linearize),
        design=DesignConfig(**design),
        analysis=AnalysisConfig(**analysis),
        simulation=SimulationConfig(**simulation),
        budget=BudgetConfig(**budget),
        n=n, m=m, p=p,
        source=source,
        base_dir=base_dir,
    )


# -- --set overrides ----------------------------------------------------------------

_BARE_WORD = re.compile(r"[A-Za-z_][\w.:\-]*")


class _Remove:
    """The value of ``--set KEY=none``: remove KEY (TOML has no null)."""

    def __repr__(self) -> str:
        return "none"


REMOVE = _Remove()


def parse_override(text: str) -> tuple[list[str], Any]:
    """Parse ``section.key=VALUE`` (VALUE in TOML value syntax) into a key path and value.

    A bare word that is not valid TOML (``method=discrete``) is taken as a
    string, so shells need no extra quoting; the bare word ``none`` removes
    the key (``--set trajectory.segments=none --set trajectory.sample_time=0.05``).
    """
    where = f"--set {text}"
    key, sep, value_text = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError("expected section.key=VALUE", source=where)
    path = key.split(".")
    if len(path) < 2 or not all(re.fullmatch(r"[A-Za-z_][\w\-]*", part) for part in path):
        raise ConfigError(f"expected a dotted key like noise.Theta, got {key!r}", source=where)
    value_text = value_text.strip()
    if value_text == "none":  # bare, unquoted: '"none"' is the string
        return path, REMOVE
    try:
        value = _loads(f"v = {value_text}")["v"]
    except tomllib.TOMLDecodeError as exc:
        if _BARE_WORD.fullmatch(value_text) and value_text not in ("true", "false", "inf", "nan"):
            value = value_text
        else:
            raise ConfigError(f"VALUE is not a TOML value ({exc})", source=where) from None
    return path, value


def _loads(text: str) -> dict[str, Any]:
    """tomllib.loads, with every parse failure a TOMLDecodeError.

    tomllib raises a plain ValueError for integers of more than 4300 digits.
    """
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        raise
    except ValueError as exc:
        raise tomllib.TOMLDecodeError(str(exc)) from None


def apply_overrides(data: dict[str, Any], overrides: Sequence[str]) -> tuple[dict[str, Any], list[str]]:
    """Apply ``--set`` overrides to a parsed TOML document.

    Returns
    -------
    data : dict
        A new document with the overrides applied.
    keys : list of str
        The dotted keys that were set.
    """
    import copy

    data = copy.deepcopy(data)
    keys = []
    for text in overrides:
        path, value = parse_override(text)
        table = data
        for i, part in enumerate(path[:-1]):
            nxt = table.get(part) if value is REMOVE else table.setdefault(part, {})
            if not isinstance(nxt, dict):
                what = "is not in the config" if nxt is None else "is not a table"
                raise ConfigError(f"{'.'.join(path[: i + 1])} {what}", source=f"--set {text}")
            table = nxt
        if value is REMOVE:
            # only a key the file has can be removed: a typo must not pass silently
            if path[-1] not in table:
                raise ConfigError(f"{'.'.join(path)} is not in the config, nothing to remove",
                                  source=f"--set {text}")
            del table[path[-1]]
        else:
            table[path[-1]] = value
        keys.append(".".join(path))
    return data, keys


#: The UTF-8 byte order mark some editors put at the start of a text file.
_UTF8_BOM = b"\xef\xbb\xbf"

#: A config is a page of TOML; anything this big is another file given by mistake.
_MAX_CONFIG_BYTES = 16 * 2**20


def read_config_document(path: str | Path) -> dict[str, Any]:
    """Read a config file as a TOML document (not yet validated).

    Raises
    ------
    ConfigError
        The file is missing, unreadable, not UTF-8 or not TOML; the message
        names the file.
    """
    import os
    import stat

    path = Path(path)
    try:
        st = os.stat(path)
        # reading a FIFO would block, /dev/zero would never end
        if not stat.S_ISREG(st.st_mode) and not stat.S_ISDIR(st.st_mode):
            raise ConfigError("is not a regular file (a device, FIFO or socket), expected a TOML config file",
                              source=str(path))
        if st.st_size > _MAX_CONFIG_BYTES:
            raise ConfigError(f"is {st.st_size / 2**20:.0f} MiB, expected a TOML config of at most "
                              f"{_MAX_CONFIG_BYTES // 2**20} MiB", source=str(path))
        raw = path.read_bytes()
        if raw.startswith(b"\x89HDF\r\n\x1a\n"):
            raise ConfigError("is an HDF5 artifact, expected a TOML config (are the arguments swapped?)",
                              source=str(path))
        # a byte order mark (as Windows editors write UTF-8) is not part of the document
        bom = len(_UTF8_BOM) if raw.startswith(_UTF8_BOM) else 0
        text = raw[bom:].decode("utf-8")
    except FileNotFoundError:
        raise ConfigError("config file not found", source=str(path)) from None
    except IsADirectoryError:
        raise ConfigError("is a directory, expected a TOML config file", source=str(path)) from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"not UTF-8 text ({exc.reason} at byte {exc.start + bom})", source=str(path)) from None
    except OSError as exc:
        raise ConfigError(f"cannot read: {exc.strerror}", source=str(path)) from None
    try:
        return _loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"not valid TOML: {exc}", source=str(path)) from None


def load_config(path: str | Path, overrides: Sequence[str] = ()) -> Config:
    """Read, override and validate a config file.

    Raises
    ------
    ConfigError
        The file is missing or unreadable, not TOML, or a value is invalid;
        the message names the file and the key.
    """
    path = Path(path)
    data, keys = apply_overrides(read_config_document(path), overrides)
    return parse_config(data, source=str(path), base_dir=path.resolve().parent, overridden=keys)


def parse_config_text(text: str, source: str = "<config>", base_dir: Path | None = None) -> Config:
    """Validate TOML text (e.g. an artifact's ``config_toml``) into a :class:`Config`."""
    try:
        data = _loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"not valid TOML: {exc}", source=source) from None
    return parse_config(data, source=source, base_dir=base_dir)


def reference_markdown() -> str:
    """The config key reference as a markdown table (the README's, kept equal by a test)."""
    lines = ["| key | type | default | meaning |", "| --- | --- | --- | --- |"]
    for key, kind, default, doc in key_reference():
        lines.append(f"| `{key}` | {kind} | {default} | {doc} |")
    return "\n".join(lines)


def key_reference() -> list[tuple[str, str, str, str]]:
    """Rows (key, kind, default, meaning) of every config key, for docs and ``--help``."""
    rows = []
    for section, keys in KEYS.items():
        for name, spec in keys.items():
            default = "required" if spec.default is _REQUIRED else ("" if spec.default is None else repr(spec.default))
            rows.append((f"{section}.{name}", spec.kind, default, spec.doc))
    return rows

