"""The optimize stage: the ideal trajectory, its dataset table and the in-memory stage function."""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable

import numpy as np

from .base import Data, StageResult, model_names

if TYPE_CHECKING:
    from ..config import Config

__all__ = ["Trajectory", "DATASETS", "optimize", "optimize_problem"]

#: The sampling instants: every time-stacked artifact has them.
TIME = {"t_samples": Data(("N+1",), increasing=True, units="s", description="sampling instants t_0 .. t_N")}

#: The nominal (ideal) response every later stage regulates about.
NOMINAL = {
    "u_nominal": Data(("N", "m"), units="input", description="ideal input u0_k, held on [t_k, t_k+1)"),
    "x_nominal": Data(("N+1", "n"), units="state", description="ideal state x0(t_k) at the sampling instants"),
    "x_nodes": Data(("K", "n"), units="state", description="ideal state at the RK4 nodes (substeps per interval)"),
}
Y_NOMINAL = {"y_nominal": Data(("N", "p"), units="output", description="ideal output y0_k = g(x0(t_k))")}
T_NODES = Data(("K",), increasing=True, units="s", description="times of the RK4 nodes")

DATASETS: dict[str, Data] = {**TIME, **NOMINAL, **Y_NOMINAL, "t_nodes": T_NODES}


class Trajectory(StageResult):
    """The optimize stage's result: the ideal piecewise-constant input and its state.

    Datasets (``traj.t_samples``, ...; shapes in :mod:`dlqg_cli.schema`'s symbols)

    ``t_samples`` (N+1,) s, ``u_nominal`` (N, m), ``x_nominal`` (N+1, n),
    ``x_nodes`` (K, n) with K = N substeps + 1, ``y_nominal`` (N, p), ``t_nodes`` (K,) s.

    Attributes such as ``final_time``, ``sample_time``, ``segments``,
    ``substeps``, ``converged``, ``iterations`` and ``objective_value`` are
    read the same way (``traj.final_time``).
    """

    STAGE = "optimize"
    DATASETS = DATASETS


def optimize_problem(cfg: "Config"):
    """The :class:`~dlqg_cli.optimize.OptimizeProblem` of the config's ``[trajectory]``."""
    from dataclasses import fields

    from ..optimize import OptimizeProblem

    traj = cfg.require("trajectory", "optimize")
    names = {f.name for f in fields(OptimizeProblem)}
    values = {f.name: getattr(traj, f.name) for f in fields(traj) if f.name in names}
    if traj.sample_instants is not None:  # fixed final time t_N: the instants as fractions of it
        values["sample_fractions"] = np.asarray(traj.sample_instants) / traj.sample_instants[-1]
        values["sample_fractions"][-1] = 1.0
    return OptimizeProblem(**values)


def optimize(cfg: "Config", *, progress: Callable[..., None] | None = None, command: str = "") -> Trajectory:
    """The optimize stage in memory: the ideal trajectory of ``cfg``'s ``[trajectory]``.

    Parameters
    ----------
    cfg : Config
    progress : callable, optional
        Called with the optimiser's progress.
    command : str
        The command line recorded when the result is written.

    Returns
    -------
    Trajectory

    Raises
    ------
    NumericalError
        The target is unreachable, or the solver did not converge.
    """
    from ..budget import check_budget
    from ..optimize.footprint import estimate_optimize
    from ..errors import NumericalError
    from .inputs import provenance_attrs

    traj_cfg = cfg.require("trajectory", "optimize")
    # N is known up front only with segments; else N >= 1 still bounds the starts' cost
    check_budget(estimate_optimize(traj_cfg.segments or 1, traj_cfg.substeps, traj_cfg.starts, cfg.n, cfg.m,
                                   traj_cfg.x_min is not None or traj_cfg.x_max is not None), cfg.budget)
    model = cfg.design_model()
    if traj_cfg.objective == "hold":
        from ..equilibrium import rest_nominal

        res = rest_nominal(model, traj_cfg.x_initial, traj_cfg.segments, traj_cfg.sample_time, traj_cfg.substeps,
                           u_max=traj_cfg.u_max)
    else:
        from ..optimize import optimize as solve

        res = solve(model, optimize_problem(cfg), progress=progress)
    if not res.converged:
        raise NumericalError(f"optimize did not converge: {res.message} (no artifact written)")
    s = res.substeps
    x_samples = res.x_nodes[::s]
    N = res.t_samples.size - 1
    data = {
        "t_samples": res.t_samples, "u_nominal": res.u, "x_nominal": x_samples,
        "y_nominal": model.g(x_samples[:N], res.t_samples[:N]), "t_nodes": res.t_nodes, "x_nodes": res.x_nodes,
    }
    names = model_names(model)
    attrs = names | {
        "objective": traj_cfg.objective, "final_time": res.final_time, "sample_time": res.sample_time,
        "segments": res.segments, "substeps": s, "converged": res.converged, "iterations": res.iterations,
        "max_terminal_error": res.max_terminal_error, "solve_seconds": res.solve_seconds,
        "objective_value": res.objective, "control_energy": res.energy, "bound_fraction": res.bound_fraction,
        "message": res.message, "starts": [r.as_dict() for r in res.starts],
    } | provenance_attrs(cfg)
    out = Trajectory(data=data, attrs=attrs, units=Trajectory.table_units(names, data),
                     config_toml=cfg.to_toml(), dims=(cfg.n, cfg.m, cfg.p),
                     descriptions=Trajectory.table_descriptions(), command=command, core=res)
    out.check_finite()
    return out
