"""The simulate stage: Monte-Carlo runs of the plant under a design, its dataset table and the stage function."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from .base import Data, StageResult, as_input
from .design import Design
from .trajectory import NOMINAL, T_NODES, TIME

if TYPE_CHECKING:
    from ..config import Config

__all__ = ["Simulation", "DATASETS", "simulate"]

DATASETS: dict[str, Data] = {
    **TIME, **NOMINAL, "t_nodes": T_NODES,
    "runs/cost": Data(("R",), description="realised cost of each run that stayed finite"),
    "runs/final_error": Data(("R", "n"), units="state", description="x(t_f) - x0(t_f) of each run"),
    "runs/max_deviation": Data(("R", "n"), units="state", description="max |x(t) - x0(t)| over the nodes, per run"),
    "runs/peak_input": Data(("R", "m"), units="input", description="max |u_k| per run"),
    "dx_mean": Data(("N+1", "n"), units="state", description="mean deviation x - x0 at the samples"),
    "dx_second_moment": Data(("N+1", "n", "n"), description="second moment of the deviation at the samples"),
    "dx_node_mean": Data(("K", "n"), units="state", description="mean deviation at the RK4 nodes"),
    "dx_node_std": Data(("K", "n"), units="state", description="standard deviation of the deviation at the nodes"),
    "stored/x": Data(("S", "K", "n"), units="state", description="state of the stored runs at the nodes"),
    "stored/u": Data(("S", "N", "m"), units="input", description="applied input of the stored runs"),
    "stored/y": Data(("S", "N", "p"), units="output", description="measurements of the stored runs"),
    "stored/xhat": Data(("S", "N+1", "n"), units="state", description="state estimate of the stored runs"),
    # the runs that left the finite range (out of every statistic) and the sample time it was found
    "diverged/run": Data(("D",), optional=True, integer=True, increasing=True,
                         description="index of each run that left the finite range"),
    "diverged/t": Data(("D",), optional=True, units="s", description="when each diverged run was found"),
}


class Simulation(StageResult):
    """The simulate stage's result: the Monte-Carlo cost and statistics of the plant under a design.

    Datasets: the nominal, ``runs/cost`` (R,), ``runs/final_error`` (R, n), ...,
    ``dx_mean`` (N+1, n), ``dx_second_moment`` (N+1, n, n), the stored runs
    ``stored/x`` (S, K, n), ... (``sim["runs/cost"]``). Attributes: ``runs``,
    ``seed``, ``mean_cost``, ``cost_standard_error``, ``predicted_cost``,
    ``z_score`` (``sim.mean_cost``).
    """

    STAGE = "simulate"
    DATASETS = DATASETS


def simulate(cfg: "Config", des: Design, *, runs: int | None = None, seed: int | None = None,
             open_loop: bool = False, hold_time: float | None = None, controller: Any = None,
             progress: Callable[..., None] | None = None, result: Any = None, command: str = "") -> Simulation:
    """The simulate stage in memory: Monte-Carlo runs of the nonlinear plant under ``des``.

    Parameters
    ----------
    cfg : Config
        ``[simulation]`` says how; ``[noise]`` and ``[cost]`` must agree with the design's.
    des : Design
    runs, seed : int, optional
        Override ``simulation.runs`` and ``simulation.seed``.
    open_loop : bool
        The nominal input alone (zero gains).
    hold_time : float, optional
        Seconds of the design's hold law (``design.hold``) after t_f.
    controller : SampleController, optional
        Replaces the compensator (:mod:`dlqg_cli.simulate.controller`), e.g. the exported C.
    progress : callable, optional
        Called with (runs done, runs).
    result : SimulationResult, optional
        The result of this very problem computed elsewhere (merged blocks): only recorded.

    Returns
    -------
    Simulation
        ``predicted_cost`` is the design's prediction of the same loop, ``z_score``
        the Monte-Carlo mean's distance from it in standard errors.
    """
    from ..pipeline import provenance_attrs, simulation_problem
    from ..simulate import simulate as run_runs

    prob = simulation_problem(cfg, des, runs=runs, seed=seed, open_loop=open_loop, hold_time=hold_time,
                              controller_object=controller)
    cfg = prob.cfg
    sim, noise, cost = cfg.simulation, cfg.noise, cfg.cost
    runs, seed, hold, noise_differs = prob.runs, prob.seed, prob.hold, prob.noise_differs
    plant, comp = prob.args[0], prob.args[1]
    s = int(des.attr("substeps"))
    res = result if result is not None else run_runs(*prob.args, runs=runs, seed=seed, workers=sim.workers,
                                                      progress=progress, **prob.options)
    predicted = des.predicted_cost(noise.Theta, noise.Sigma0, cost.F0, open_loop=open_loop,
                                   hold=None if hold is None else hold[0], hold_samples=0 if hold is None else hold[1])
    se = res.cost_standard_error
    z = (res.mean_cost - predicted) / se if se and np.isfinite(se) and se > 0 else float("nan")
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
    names = {"state_units": list(plant.state_units), "input_units": list(plant.input_units),
             "output_units": list(plant.output_units)}
    attrs = {k: des.attrs[k] for k in ("state_names", "input_names", "output_names", "state_units",
                                       "input_units", "output_units", "method") if k in des.attrs}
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
    if hold is not None:  # the horizon runs on past t_f: say where and for how long
        N = des["t_samples"].size - 1
        attrs |= {"hold_samples": int(hold[1]), "hold_start": float(res.t_samples[N]),
                  "hold_time": float(res.t_samples[-1] - res.t_samples[N]), "hold_time_units": "s"}
    attrs |= provenance_attrs(cfg)
    out = Simulation(data=data, attrs=attrs, units=Simulation.table_units(names, data), config_toml=cfg.to_toml(),
                     dims=(cfg.n, cfg.m, cfg.p), descriptions=Simulation.table_descriptions(),
                     inputs=(as_input(des),), command=command, core=res)
    out.check_finite()
    return out
