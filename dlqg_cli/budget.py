"""Up-front size checks: refuse, before starting, a stage that cannot fit.

Each stage states its own estimate next to the code it models, from the
config (and, for later stages, the input artifact's N and substeps): the
bytes of the arrays the stage allocates at its peak, as the code is, and the
seconds its inner loops take at a rate faster than this code reaches:

- optimize: :func:`dlqg_cli.optimize.footprint.estimate_optimize`
- linearize: :func:`dlqg_cli.linearize.estimate_linearize`
- design: :func:`dlqg_cli.design.footprint.estimate_design`
- simulate: :func:`dlqg_cli.simulate.footprint.estimate_simulate`

This module holds what they share: the :class:`Estimate` they return, the
units they count in (:data:`FLOAT`, :data:`FLOPS`, :data:`BASE`), and the
checks. A stage is refused (exit 2, naming the key and the estimate) only
when the estimate exceeds the memory available or ``budget.max_seconds``, so
a stage never dies after minutes with a MemoryError. The memory estimates are
checked against the peak numpy really allocates (tracemalloc), at a small and
a large size of every stage: within a factor 2 (tests/test_budget.py).

It imports nothing heavy and nothing of the config, so the numerical stages
import :class:`Estimate` from it; it imports their estimates only when it
checks a whole run (the estimates stay importable from here by name).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from .errors import ConfigError

__all__ = ["Estimate", "FLOAT", "FLOPS", "BASE", "available_memory", "estimate_optimize", "estimate_linearize",
           "estimate_design", "estimate_simulate", "check_budget", "check_run_budget", "may_run_compiled"]

#: Bytes of one float.
FLOAT = 8
#: Multiply-adds per second, above what numpy reaches on one core (so the time is a lower bound).
FLOPS = 2e10
#: Bytes every stage allocates whatever its size (config, model, the artifacts read and written):
#: 0.4-1.2 MiB measured with tracemalloc.
BASE = 0.75 * 2**20

#: Where each stage's estimate lives (imported when first asked for).
_ESTIMATES = {"estimate_optimize": "dlqg_cli.optimize.footprint", "estimate_linearize": "dlqg_cli.linearize",
              "estimate_design": "dlqg_cli.design.footprint", "estimate_simulate": "dlqg_cli.simulate.footprint"}


def __getattr__(name: str) -> Any:
    if name in _ESTIMATES:
        from importlib import import_module

        return getattr(import_module(_ESTIMATES[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True)
class Estimate:
    """What a stage needs: its estimated peak memory and a lower bound of its time.

    Attributes
    ----------
    stage : str
    memory : float
        Bytes.
    seconds : float
    key : str
        The config key that drives the estimate most (named when refused).
    formula : str
        How the memory was counted, for the message.
    """

    stage: str
    memory: float
    seconds: float
    key: str
    formula: str
    time_key: str = ""


def available_memory() -> float:
    """Bytes this process may still allocate: MemAvailable, capped by a cgroup limit and RLIMIT_AS."""
    limits = []
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    limits.append(float(line.split()[1]) * 1024)
    except OSError:
        pass
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            with open(path) as fh:
                text = fh.read().strip()
        except OSError:
            continue
        if text.isdigit() and float(text) < 2**60:
            limits.append(float(text))
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
        if soft != resource.RLIM_INFINITY:
            limits.append(float(soft))
    except (ImportError, OSError, ValueError):
        pass
    if not limits:
        try:
            limits.append(float(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")))
        except (ValueError, OSError, AttributeError):
            return float("inf")
    return min(limits)


def _gib(b: float) -> str:
    return f"{b / 2**30:.3g} GiB" if b >= 2**27 else f"{b / 2**20:.3g} MiB"


def _duration(seconds: float) -> str:
    for unit, size in (("days", 86400), ("hours", 3600), ("minutes", 60)):
        if seconds >= 2 * size:
            return f"{seconds / size:.3g} {unit}"
    return f"{seconds:.3g} s"


def check_budget(est: Estimate, budget: Any, memory: float | None = None) -> Estimate:
    """Raise a :class:`ConfigError` naming ``est.key`` if ``est`` cannot fit.

    Parameters
    ----------
    est : Estimate
    budget : BudgetConfig
        ``max_memory_gib`` (None: the memory available) and ``max_seconds``.
    memory : float, optional
        Bytes available (default: :func:`available_memory`).
    """
    limit = budget.max_memory_gib * 2**30 if budget.max_memory_gib is not None else (
        available_memory() if memory is None else memory)
    if est.memory > limit:
        source = "budget.max_memory_gib" if budget.max_memory_gib is not None else "available memory"
        raise ConfigError(f"{est.stage} would need at least {_gib(est.memory)} ({est.formula}), more than the "
                          f"{_gib(limit)} of {source}", key=est.key)
    if est.seconds > budget.max_seconds:
        raise ConfigError(f"{est.stage} would take at least {_duration(est.seconds)}, more than "
                          f"budget.max_seconds = {budget.max_seconds:g} (raise it to go ahead)",
                          key=est.time_key or est.key)
    return est


def may_run_compiled(cfg: Any, plant: Any) -> bool:
    """Whether simulate may use its compiled engine for ``plant`` (then it holds less noise)."""
    if getattr(cfg.simulation, "engine", "numpy") == "numpy":
        return False
    try:
        from .simulate.run import may_have_kernels
    except ImportError:  # a simulate without engines
        return False
    return bool(may_have_kernels(plant))


def check_run_budget(cfg: Any, runs: int | None = None) -> list[Estimate]:
    """Check every stage of ``dlqg run`` from the config alone, before the first starts.

    The trajectory's N is known up front only with ``trajectory.segments``;
    with ``sample_time`` the stages are checked again as they start.
    """
    traj = cfg.trajectory
    if traj is None or traj.segments is None:
        return []
    from .design.footprint import estimate_design
    from .linearize import estimate_linearize
    from .optimize.footprint import estimate_optimize
    from .simulate.footprint import estimate_simulate

    N, s, n, m, p = traj.segments, traj.substeps, cfg.n, cfg.m, cfg.p
    sim = cfg.simulation
    bounds = traj.x_min is not None or traj.x_max is not None
    j = cfg.linearize.substeps  # the Jacobian grid linearize and design work on
    ests = [estimate_optimize(N, s, traj.starts, n, m, bounds), estimate_linearize(N, j, n, m, p),
            estimate_design(N, j, n, m, p),
            estimate_simulate(N, s, n, m, p, runs=sim.runs if runs is None else runs,
                              noise_substeps=sim.noise_substeps, chunk_size=sim.chunk_size,
                              store_runs=sim.store_runs, workers=sim.workers,
                              compiled=may_run_compiled(cfg, cfg.simulation_plant()))]
    memory = available_memory()
    for est in ests:
        check_budget(est, cfg.budget, memory)
    total = sum(e.seconds for e in ests) + ests[-1].seconds  # the open loop is simulated too
    if total > cfg.budget.max_seconds:
        raise ConfigError(f"dlqg run would take at least {_duration(total)}, more than budget.max_seconds = "
                          f"{cfg.budget.max_seconds:g} (raise it to go ahead)", key=ests[-1].key)
    return ests
