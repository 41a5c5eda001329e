"""The work of a sweep, as two picklable tasks any engine can run.

``design_point`` optimizes and linearizes one point and designs each method
there; ``simulate_method`` runs the Monte-Carlo of one (point, method). Both
are pure functions of their arguments (the seeded Monte-Carlo included), so
their results are bit-identical in whatever process, engine or shard they
run. Neither raises for a failure of the numbers: each returns records that
carry the failure's reason and exit code, so one failed method never hides
the others.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping

from ..errors import ConfigError, DlqgError
from .grid import SAMPLE_TIME, Grid

__all__ = ["SweepSpec", "MethodResult", "PointDesigns", "design_point", "simulate_method", "simulate_part",
           "merge_parts", "block_ranges", "point_config"]


@dataclass(frozen=True)
class SweepSpec:
    """Everything a task needs, and nothing machine-specific but ``keep_dir``.

    Attributes
    ----------
    data : dict
        The config document, ``--set`` overrides applied.
    source : str
        The config file's name, for messages.
    base_dir : str or None
        Where relative paths in the config (user models) resolve.
    grid : Grid
    methods : tuple of str
    runs, seed : int
    keep_dir : str or None
        Keep each point's artifacts under this directory.
    """

    data: Mapping[str, Any]
    source: str
    base_dir: str | None
    grid: Grid
    methods: tuple[str, ...]
    runs: int
    seed: int
    keep_dir: str | None = None


@dataclass
class MethodResult:
    """The outcome of one (point, method): its numbers or why there are none."""

    point: int
    method: str
    ok: bool = False
    stage: str = ""  # where it failed: optimize, linearize, design, simulate (or worker)
    reason: str = ""
    exit_code: int = 0  # of the failure: 1 numerical, 2 config, 3 artifact
    segments: int = 0
    final_time: float = math.nan
    predicted: float = math.nan
    mc_mean: float = math.nan
    mc_se: float = math.nan
    seconds: float = math.nan  # design share of the point plus this method's simulation
    # the worst window of the point's structure analysis (dlqg_cli.analysis), the same for every method
    sigma_reachability: float = math.nan
    sigma_reconstructibility: float = math.nan

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "MethodResult":
        return cls(**{k: d[k] for k in cls.__dataclass_fields__})

    def numbers(self) -> tuple:
        """Everything but the timing: what must be identical across engines, shards and resumes."""
        d = self.to_json()
        d.pop("seconds")
        return tuple(d.values())


@dataclass
class PointDesigns:
    """What ``design_point`` hands on: per method a :class:`~dlqg_cli.stages.design.Design`, or a failure.

    The designs are pickled to whatever process simulates them, as they are: no file between.
    """

    point: int
    segments: int = 0
    final_time: float = math.nan
    sigma: tuple[float, float] = (math.nan, math.nan)  # worst reachability, reconstructibility window
    controllers: dict[str, Any] = field(default_factory=dict)
    predicted: dict[str, float] = field(default_factory=dict)
    failures: dict[str, MethodResult] = field(default_factory=dict)
    seconds: float = math.nan


def point_config(spec: SweepSpec, index: int):
    """The validated :class:`~dlqg_cli.config.Config` of point ``index``."""
    from ..config import parse_config

    doc = spec.grid.apply(spec.data, index)
    if SAMPLE_TIME in spec.grid.keys and doc.get("trajectory", {}).get("objective", "time") == "quadratic":
        raise ConfigError("sweeping the sample time re-optimises in fixed-sample-time mode and needs "
                          "objective = 'time'", key="trajectory.objective", source=spec.source)
    return parse_config(doc, source=f"{spec.source} ({spec.grid.label(index)})",
                        base_dir=Path(spec.base_dir) if spec.base_dir else None)


def _failure(exc: BaseException) -> tuple[str, int]:
    if isinstance(exc, DlqgError):
        return str(exc), exc.exit_code
    return f"internal error: {type(exc).__name__}: {exc}", 1


def design_point(spec: SweepSpec, index: int, methods: tuple[str, ...]) -> PointDesigns:
    """Optimize and linearize point ``index``, then design each of ``methods`` there.

    A failure of optimize or linearize fails every method of the point; a
    failed design fails only its method.
    """
    import dataclasses

    from ..stages.design import design
    from ..stages.linearization import linearize
    from ..stages.trajectory import optimize

    start = time.perf_counter()
    out = PointDesigns(point=index)
    stage = "optimize"
    keep = _keeper(spec, index)
    try:
        cfg = point_config(spec, index)
        traj = keep(optimize(cfg), "trajectory.h5")
        out.segments, out.final_time = int(traj.attrs["segments"]), float(traj.attrs["final_time"])
        stage = "linearize"
        lin = keep(linearize(cfg, traj), "linear.h5")
    except Exception as exc:  # noqa: BLE001 - a failed point must not stop the sweep
        reason, code = _failure(exc)
        for m in methods:
            out.failures[m] = MethodResult(index, m, stage=stage, reason=reason, exit_code=code,
                                           segments=out.segments, final_time=out.final_time)
    else:
        for m in methods:
            try:
                des = keep(design(cfg, lin, method=m), f"controller_{m}.h5")
                out.predicted[m] = float(des.attrs["expected_cost"])
                an = des.core.analysis
                out.sigma = (float(an.reachability.sigma.min()), float(an.reconstructibility.sigma.min()))
                out.controllers[m] = dataclasses.replace(des, core=None)  # what simulate needs, pickled light
            except Exception as exc:  # noqa: BLE001 - the other methods go on
                reason, code = _failure(exc)
                out.failures[m] = MethodResult(index, m, stage="design", reason=reason, exit_code=code,
                                               segments=out.segments, final_time=out.final_time)
    out.seconds = time.perf_counter() - start
    for r in out.failures.values():
        r.seconds = out.seconds
    return out


def _keeper(spec: SweepSpec, index: int) -> Any:
    """``keep(result, name)``: with ``--keep-dir`` the result written under the point's directory, else as is."""
    if not spec.keep_dir:
        return lambda res, name: res
    wd = Path(spec.keep_dir) / f"point{index:05d}"
    return lambda res, name: res.to_artifact(wd / name)


def _method_result(designs: PointDesigns, method: str) -> MethodResult:
    return MethodResult(designs.point, method, segments=designs.segments, final_time=designs.final_time,
                        predicted=designs.predicted[method], sigma_reachability=designs.sigma[0],
                        sigma_reconstructibility=designs.sigma[1])


def _design_share(designs: PointDesigns) -> float:
    return designs.seconds / max(1, len(designs.controllers) + len(designs.failures))


def simulate_method(spec: SweepSpec, designs: PointDesigns, method: str) -> MethodResult:
    """The Monte-Carlo true cost of one designed (point, method)."""
    from ..stages.simulation import simulate

    start = time.perf_counter()
    res = _method_result(designs, method)
    try:
        cfg = point_config(spec, designs.point)
        sim = _keeper(spec, designs.point)(simulate(cfg, designs.controllers[method], runs=spec.runs, seed=spec.seed),
                                           f"simulation_{method}.h5")
        res.mc_mean, res.mc_se, res.ok = float(sim.attrs["mean_cost"]), float(sim.attrs["cost_standard_error"]), True
    except Exception as exc:  # noqa: BLE001 - the other methods go on
        res.reason, res.exit_code = _failure(exc)
        res.stage = "simulate"
    res.seconds = _design_share(designs) + (time.perf_counter() - start)
    return res


def block_ranges(runs: int, tasks: int) -> list[range]:
    """Split the ``ceil(runs / 64)`` seeded blocks of a simulation into at most ``tasks`` consecutive,
    near-equal ranges (never less than one block each)."""
    from ..simulate import BLOCK_SIZE

    blocks = -(-runs // BLOCK_SIZE)
    k = max(1, min(tasks, blocks))
    edges = [blocks * j // k for j in range(k + 1)]
    return [range(a, b) for a, b in zip(edges, edges[1:])]


def simulate_part(spec: SweepSpec, designs: PointDesigns, method: str, blocks: range) -> tuple[Any, float]:
    """Blocks ``blocks`` of (point, method)'s Monte-Carlo: ``(BlockResults or a failed MethodResult,
    seconds)``; :func:`merge_parts` joins a partition of them exactly."""
    from ..stages.simulation import simulation_problem
    from ..simulate import simulate_blocks

    start = time.perf_counter()
    try:
        prob = simulation_problem(point_config(spec, designs.point), designs.controllers[method], runs=spec.runs,
                                  seed=spec.seed)
        out: Any = simulate_blocks(*prob.args, blocks=blocks, runs=prob.runs, seed=prob.seed, **prob.options)
    except Exception as exc:  # noqa: BLE001 - returned, not raised: an exception may not pickle
        out = _method_result(designs, method)
        out.reason, out.exit_code = _failure(exc)
        out.stage = "simulate"
    return out, time.perf_counter() - start


def merge_parts(spec: SweepSpec, designs: PointDesigns, method: str, parts: list[tuple[range, Any, float]]
                ) -> MethodResult:
    """The (point, method) record from every part of :func:`block_ranges` (``(blocks, output, seconds)``,
    any order): bit-identical to :func:`simulate_method`'s, the simulation merged block by block."""
    from ..simulate import merge_blocks
    from ..stages.simulation import simulate

    parts = sorted(parts, key=lambda p: p[0].start)
    seconds = _design_share(designs) + sum(p[2] for p in parts)
    failed = next((out for _, out, _ in parts if isinstance(out, MethodResult)), None)
    if failed is not None:  # the lowest failing blocks: the failure a single task meets first
        failed.seconds = seconds
        return failed
    res = _method_result(designs, method)
    try:
        sim = merge_blocks(out for _, out, _ in parts)
        if spec.keep_dir:  # the same artifact as simulate_method keeps
            _keeper(spec, designs.point)(simulate(point_config(spec, designs.point), designs.controllers[method],
                                                  runs=spec.runs, seed=spec.seed, result=sim),
                                         f"simulation_{method}.h5")
        res.mc_mean, res.mc_se, res.ok = float(sim.mean_cost), float(sim.cost_standard_error), True
    except Exception as exc:  # noqa: BLE001 - the other methods go on
        res.reason, res.exit_code = _failure(exc)
        res.stage = "simulate"
    res.seconds = seconds
    return res
