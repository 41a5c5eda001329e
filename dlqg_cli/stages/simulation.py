"""The simulate stage: Monte-Carlo runs of the plant under a design, its dataset table and the stage function."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from .base import Data, StageResult, as_input
from .design import Design
from .trajectory import NOMINAL, T_NODES, TIME

if TYPE_CHECKING:
    from ..config import Config

__all__ = ["Simulation", "DATASETS", "simulate", "simulation_problem", "SimulationProblem"]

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


@dataclass(frozen=True)
class SimulationProblem:
    """What ``dlqg simulate`` simulates, from a config and a design.

    ``simulate(*args, runs=runs, seed=seed, **options)`` runs it, and
    ``simulate_blocks(*args, blocks=..., runs=runs, seed=seed, **options)``
    any range of its 64-run blocks, anywhere (the sweep's Dask engine).
    """

    ctrl: Any  # the Design (dlqg_cli.stages.design)
    args: tuple  # plant, compensator, uncertainty, Q0, R0, F0
    options: dict[str, Any]  # simulate's keyword options but workers and progress
    runs: int
    seed: int
    hold: Any  # (hold law, samples) of --hold-time, or None
    noise_differs: bool
    cfg: "Config | None" = None  # the config the problem was made with: the one given, agreeing with ctrl


def simulation_problem(cfg: "Config", controller: Any, *, runs: int | None = None, seed: int | None = None,
                       open_loop: bool = False, hold_time: float | None = None, controller_object: Any = None,
                       output: str | Path | None = None) -> SimulationProblem:
    """Check the inputs of :func:`simulate`: ``controller`` a design artifact's path or a
    :class:`~dlqg_cli.stages.design.Design` (``output`` only names the stage in messages)."""
    from ..checks import as_int
    from ..errors import ConfigError
    from ..noise import plant_noise
    from ..simulate import Uncertainty
    from .design import COMPENSATOR
    from .inputs import agree, read_input

    sim = cfg.simulation
    runs = sim.runs if runs is None else as_int(runs, "--runs", minimum=1)
    seed = sim.seed if seed is None else as_int(seed, "--seed", minimum=0)
    cfg.require("noise", "simulate")
    cfg.require("cost", "simulate")
    if isinstance(controller, Design):
        ctrl, cfg = controller, agree(controller, "design", cfg, tuple(COMPENSATOR))
    else:
        art, cfg = read_input(controller, "design", cfg, tuple(COMPENSATOR), output=output)
        ctrl = Design.from_read(art)
    noise, cost = cfg.noise, cfg.cost
    s = int(ctrl.attr("substeps"))
    from ..budget import check_budget, may_run_compiled
    from ..simulate.footprint import estimate_simulate

    hold = None
    if hold_time is not None:  # known before the budget: the hold lengthens the horizon
        from ..hold import hold_samples

        hold = ctrl.hold_law()
        if hold is None:
            raise ConfigError(f"{ctrl.label} has no hold law: design it with design.hold = true", key="--hold-time")
        hold = (hold, hold_samples(hold_time, hold.sample_time))
    check_budget(estimate_simulate(ctrl["t_samples"].size - 1, s, cfg.n, cfg.m, cfg.p, runs=runs,
                                   noise_substeps=sim.noise_substeps, chunk_size=sim.chunk_size,
                                   store_runs=sim.store_runs, workers=sim.workers,
                                   compiled=may_run_compiled(cfg, cfg.simulation_plant()),
                                   hold_samples=0 if hold is None else hold[1], hold_time=hold_time), cfg.budget)
    comp = ctrl.compensator()
    if hold is not None:
        from ..hold import extend_compensator

        comp = extend_compensator(comp, *hold)
    truth, noise_differs = plant_noise(noise, sim)  # [noise] with the [simulation] overrides
    unc = Uncertainty(**truth, Xi_convention=noise.Xi_convention)
    options = dict(open_loop=open_loop, u_limit=sim.u_limit, noise_substeps=sim.noise_substeps,
                   chunk_size=sim.chunk_size, store_runs=sim.store_runs, engine=sim.engine,
                   controller=controller_object, max_diverged_fraction=sim.max_diverged_fraction)
    return SimulationProblem(ctrl=ctrl, args=(cfg.simulation_plant(), comp, unc, cost.Q0, cost.R0, cost.F0),
                             options=options, runs=runs, seed=seed, hold=hold, noise_differs=noise_differs, cfg=cfg)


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
    from .inputs import provenance_attrs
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
    if comp.timed:  # the estimate and the input's timing (stored/xhat is the estimate the input used)
        attrs |= {"estimator": comp.estimator, "delay": comp.delay}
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
