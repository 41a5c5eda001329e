"""sweep: the true cost of each design method against the sample time.

For each sample time T the trajectory is re-optimised in fixed-sample-time
mode (the least N reaching the target, then least control energy), then
linearised, designed with each method and simulated; the point records the
predicted and the Monte-Carlo true cost (eq. 9) per method. Points run in a
process pool; a point that fails is recorded with its reason and the others
go on.
"""

from __future__ import annotations

import copy
import math
import tempfile
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .artifacts import write_artifact, write_text_atomic
from .config import parse_config
from .errors import ConfigError, DlqgError
from .methods import METHODS

__all__ = ["SweepPoint", "SweepResult", "sweep", "write_sweep", "sweep_point", "METHODS"]



@dataclass
class SweepPoint:
    """One sample time of a sweep."""

    sample_time: float
    ok: bool = False
    reason: str = ""
    exit_code: int = 0  # of the error that failed the point (1 numerical, 2 config, 3 artifact)
    segments: int = 0
    final_time: float = math.nan
    predicted: dict[str, float] = field(default_factory=dict)
    mc_mean: dict[str, float] = field(default_factory=dict)
    mc_se: dict[str, float] = field(default_factory=dict)
    seconds: float = math.nan


@dataclass
class SweepResult:
    methods: tuple[str, ...]
    runs: int
    points: list[SweepPoint]


def _point_config(data: Mapping[str, Any], T: float, source: str, base_dir: str | None):
    d = copy.deepcopy(dict(data))
    traj = d.setdefault("trajectory", {})
    traj.pop("segments", None)
    traj["sample_time"] = T
    if traj.get("objective", "time") == "quadratic":
        raise ConfigError("sweep re-optimises in fixed-sample-time mode and needs objective = 'time'",
                          key="trajectory.objective", source=source)
    return parse_config(d, source=f"{source} (sample_time={T:g})", base_dir=Path(base_dir) if base_dir else None)


def sweep_point(
    data: Mapping[str, Any],
    T: float,
    methods: Sequence[str],
    runs: int,
    seed: int,
    source: str,
    base_dir: str | None,
    workdir: str,
) -> SweepPoint:
    """Run one sample time end to end; failures are caught and recorded.

    Top-level (picklable) so a process pool can run it.
    """
    import time

    from .pipeline import design_file, linearize_file, optimize_file, simulate_file

    start = time.perf_counter()
    point = SweepPoint(sample_time=T)
    try:
        cfg = _point_config(data, T, source, base_dir)
        wd = Path(workdir) / f"T{T:.6g}"
        traj_path, traj = optimize_file(cfg, wd / "trajectory.h5")
        point.segments, point.final_time = traj.segments, traj.final_time
        lin_path = linearize_file(cfg, traj_path, wd / "linear.h5")
        for method in methods:
            des_path, des = design_file(cfg, lin_path, wd / f"controller_{method}.h5", method=method)
            _, sim = simulate_file(cfg, des_path, wd / f"simulation_{method}.h5", runs=runs, seed=seed)
            point.predicted[method] = des.expected_cost
            point.mc_mean[method] = sim.mean_cost
            point.mc_se[method] = sim.cost_standard_error
        point.ok = True
    except DlqgError as exc:
        point.reason, point.exit_code = str(exc), exc.exit_code
    except Exception as exc:  # a failed point must not stop the sweep
        point.reason, point.exit_code = f"internal error: {type(exc).__name__}: {exc}", 1
    point.seconds = time.perf_counter() - start
    return point


def sweep(
    data: Mapping[str, Any],
    sample_times: Sequence[float],
    *,
    methods: Sequence[str] = METHODS,
    runs: int = 200,
    seed: int = 0,
    jobs: int = 1,
    source: str = "<config>",
    base_dir: str | Path | None = None,
    keep_dir: str | Path | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SweepResult:
    """Run every sample time; ``jobs > 1`` runs points in a process pool.

    Parameters
    ----------
    data : mapping
        The config document (``--set`` overrides already applied).
    sample_times : sequence of float
        Positive, finite.
    keep_dir : path, optional
        Keep each point's artifacts under this directory (else a temporary one).
    """
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise ConfigError(f"unknown method {bad[0]!r}: expected some of {', '.join(METHODS)}", key="--methods")
    if not sample_times:
        raise ConfigError("give at least one sample time", key="--sample-times")
    for T in sample_times:
        if not (isinstance(T, (int, float)) and math.isfinite(T) and T > 0):
            raise ConfigError(f"sample times must be positive and finite, got {T!r}", key="--sample-times")
    if runs < 1:
        raise ConfigError(f"must be at least 1, got {runs}", key="--runs")
    if jobs < 1:
        raise ConfigError(f"must be at least 1, got {jobs}", key="--jobs")
    # Validate the base config once, so a typo fails fast instead of at every point.
    _point_config(data, float(sample_times[0]), source, str(base_dir) if base_dir else None)

    with tempfile.TemporaryDirectory(prefix="dlqg-sweep-") as tmp:
        workdir = str(keep_dir) if keep_dir is not None else tmp
        args = [(data, float(T), tuple(methods), runs, seed, source, str(base_dir) if base_dir else None, workdir)
                for T in sample_times]
        points: list[SweepPoint | None] = [None] * len(args)
        if jobs == 1:
            for i, a in enumerate(args):
                points[i] = sweep_point(*a)
                if progress:
                    progress(i + 1, len(args))
        else:
            import multiprocessing

            # spawn: the solvers may start threads, and fork after threads is unsafe
            with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
                futures = {pool.submit(sweep_point, *a): i for i, a in enumerate(args)}
                for done, fut in enumerate(as_completed(futures), 1):
                    i = futures[fut]
                    try:
                        points[i] = fut.result()
                    except Exception as exc:  # the worker process died
                        points[i] = SweepPoint(sample_time=args[i][1], reason=f"worker failed: {exc}", exit_code=1)
                    if progress:
                        progress(done, len(args))
    return SweepResult(methods=tuple(methods), runs=runs, points=[p for p in points if p is not None])


def table_rows(result: SweepResult) -> list[list[str]]:
    """Rows (T, N, t_f, method, predicted, MC mean ± SE, status) of the sweep table."""
    rows = []
    for p in result.points:
        for m in result.methods:
            if p.ok:
                rows.append([f"{p.sample_time * 1e3:.4g}", str(p.segments), f"{p.final_time:.5g}", m,
                             f"{p.predicted[m]:.5g}", f"{p.mc_mean[m]:.5g} ± {p.mc_se[m]:.2g}", "ok"])
            else:
                rows.append([f"{p.sample_time * 1e3:.4g}", "", "", m, "", "", f"failed: {p.reason}"])
    return rows


TABLE_HEADER = ["T [ms]", "N", "t_f [s]", "method", "predicted cost", "MC true cost ± SE", "status"]


def write_sweep(result: SweepResult, output: str | Path, *, config_toml: str = "", command: str = "") -> dict[str, Path]:
    """Write ``sweep.h5``, the table ``<stem>.md`` and the figure ``<stem>.png`` beside it."""
    from .report import pyplot, save_figure

    plt = pyplot()
    from matplotlib.ticker import ScalarFormatter
    output = Path(output)
    P, M = len(result.points), len(result.methods)
    grab = lambda attr: np.array([[getattr(p, attr).get(m, np.nan) for m in result.methods]  # noqa: E731
                                  for p in result.points]).reshape(P, M)
    data = {
        "sample_time": np.array([p.sample_time for p in result.points]),
        "segments": np.array([p.segments for p in result.points]),
        "final_time": np.array([p.final_time for p in result.points]),
        "predicted_cost": grab("predicted"),
        "mc_mean_cost": grab("mc_mean"),
        "mc_standard_error": grab("mc_se"),
        "ok": np.array([p.ok for p in result.points]),
        "reason": np.array([p.reason for p in result.points], dtype=str),
        "seconds": np.array([p.seconds for p in result.points]),
    }
    h5 = write_artifact(output, "sweep", data, attrs={"methods": list(result.methods), "runs": result.runs},
                        units={"sample_time": "s", "final_time": "s", "seconds": "s"},
                        config_toml=config_toml, command=command)
    md = output.with_suffix(".md")
    lines = ["| " + " | ".join(TABLE_HEADER) + " |", "|" + " --- |" * len(TABLE_HEADER)]
    lines += ["| " + " | ".join(r) + " |" for r in table_rows(result)]
    write_text_atomic(md, f"# Sample-time sweep ({result.runs} runs per point)\n\n" + "\n".join(lines) + "\n")

    png = output.with_suffix(".png")
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    T = data["sample_time"] * 1e3
    order = np.argsort(T)
    for j, m in enumerate(result.methods):
        ok = data["ok"][order]
        # methods often nearly coincide (digital and discrete with these weights):
        # offset markers and distinct styles keep every curve visible
        shift = 1.0 + 0.01 * (j - (M - 1) / 2)
        ax1.errorbar(T[order][ok] * shift, data["mc_mean_cost"][order, j][ok],
                     yerr=2 * data["mc_standard_error"][order, j][ok], marker="osD"[j % 3], ms=5, capsize=3,
                     color=f"C{j}", ls="-", label=f"{m}: Monte-Carlo (± 2 SE)")
        ax1.plot(T[order][ok], data["predicted_cost"][order, j][ok], ls=("--", ":", "-.")[j % 3], lw=1.5,
                 color=f"C{j}", label=f"{m}: predicted (linear)")
    ax1.set_xlabel("sample time T [ms]")
    ax1.set_ylabel("true cost J (eq. 9)")
    ax1.set_yscale("log")
    ax1.yaxis.set_major_formatter(ScalarFormatter())  # 200, not 2x10^2
    ax1.yaxis.set_minor_formatter(ScalarFormatter())
    ax1.grid(alpha=0.3)
    ax1.legend(fontsize=7)
    ok = data["ok"][order]
    ax2.plot(T[order][ok], data["final_time"][order][ok], "ko-")
    ax2.set_xlabel("sample time T [ms]")
    ax2.set_ylabel("t_f = N T [s] (least N reaching the target)")
    ax2.grid(alpha=0.3)
    save_figure(fig, png)
    return {"sweep": h5, "table": md, "figure": png}
