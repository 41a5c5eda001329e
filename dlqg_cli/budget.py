"""Up-front size checks: refuse, before starting, a stage that cannot fit.

Each estimate is a *lower bound* from the config (and, for later stages, the
input artifact's N and substeps): the bytes of the arrays the stage cannot do
without, and the seconds its inner loops take at a rate faster than this
code reaches. A stage is refused (exit 2, naming the key and the estimate)
only when even that lower bound exceeds the memory available or
``budget.max_seconds``: what is refused surely would not have fitted, and
what passes may still be slow but never dies after minutes with a
MemoryError.

The formulas follow the code:

optimize (``trajectory.segments`` N, ``substeps`` s, ``starts`` B, n states,
m inputs, L = N s RK4 steps)
    the sensitivities ``S`` of the sample states to all N m + 1 unknowns,
    ``B (N+1) n (N m + 1)`` floats, the per-step maps ``A``, ``PA`` (``2 B L
    n^2``), ``Bu``, ``PB`` (``2 B L n m``), the RK4 stages ``st``, ``ks`` (``8 B
    L n``) and, with state bounds, the node sensitivities and their
    temporary (``2 B (L+1) n (N m + 1)``). The B starts are solved together
    on a coarse grid of a few intervals, the best alone (B = 1) on N: the
    larger phase counts. Time: building ``S`` costs ``N^2 m n^2``
    multiply-adds per iteration, and each start some milliseconds.
linearize (``linearize.substeps`` j, the Jacobian grid)
    A, B on the 2 N j + 1 nodes and midpoints, with the complex-step
    temporaries (``(2 N j + 1) n (n+m)`` complex numbers twice).
design
    per interval some 12 matrices of size ``(n+m+p)^2`` (Phi, Gamma, the cost
    and noise integrals, L, S, H, P, the moments); time ``N s (2n+m)^3``.
simulate (``runs`` R, ``noise_substeps`` q, ``chunk_size`` c, ``workers``)
    per run ``1 + 2n + m`` floats of results, the stored runs, the per-node
    statistics, and per chunk and worker the noise increments ``c s q n``
    floats (at least one block of 64 runs); time ``R L q n`` state updates.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from .errors import ConfigError

__all__ = ["Estimate", "available_memory", "estimate_optimize", "estimate_linearize", "estimate_design",
           "estimate_simulate", "check_budget", "check_run_budget"]

_FLOAT = 8
_COMPLEX = 16
#: Multiply-adds per second, above what numpy reaches on one core (so the time is a lower bound).
_FLOPS = 2e10
#: Seconds per run, RK4 step and state of the Monte-Carlo loop: 5 ns, some 30 times faster than
#: the numpy loop measured on the two-link robot (600 ns per run-step, n = 4), so compiled kernels pass too.
_SIM_STEP = 5e-9
#: Seconds of solver work per optimize start, at least: 5 ms, some 18 times less than measured on the
#: two-link robot (88 ms per start); 10^6 starts are refused, not run for hours.
_START_SECONDS = 5e-3
#: The Monte-Carlo noise is drawn in blocks of this many runs (simulate.BLOCK_SIZE).
_BLOCK = 64


@dataclass(frozen=True)
class Estimate:
    """A lower bound of what a stage needs.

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
            text = open(path).read().strip()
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


def estimate_optimize(N: int, s: int, starts: int, n: int, m: int, bounds: bool) -> Estimate:
    """Lower bound for ``dlqg optimize`` with N segments (see the module docstring).

    The starts are solved together on a coarse grid of ``Nc`` intervals, the
    best carried to N alone: the larger of the two phases is needed.
    """
    def phase(N: int, B: int) -> tuple[float, float]:
        L, W = N * s, N * m + 1
        sens = B * (N + 1) * n * W + (2 * B * (L + 1) * n * W if bounds else 0)
        return sens, B * L * (2 * n * n + 2 * n * m + 8 * n)

    Nc = min(N, max(4, -(-(n + 1) // m) + 2))
    coarse, fine = phase(Nc, starts), phase(N, 1)
    big = max((coarse, "coarse"), (fine, "fine"), key=lambda c: sum(c[0]))
    (sens, steps), which = big
    if which == "coarse":
        key = "trajectory.substeps" if s > starts else "trajectory.starts"
    else:
        key = "trajectory.substeps" if steps > sens and s > N else "trajectory.segments"
    seconds = starts * _START_SECONDS + N * N * m * n * n / _FLOPS
    if seconds > 0 and starts * _START_SECONDS > N * N * m * n * n / _FLOPS:
        key_time = "trajectory.starts"
    else:
        key_time = key
    formula = ("starts x the coarse grid's RK4 stages and sensitivities" if which == "coarse"
               else "sensitivities (N+1) x n x (N m + 1) and RK4 stages of N x substeps steps")
    return Estimate("optimize", (sens + steps) * _FLOAT, seconds, key, formula, key_time)


def estimate_linearize(N: int, s: int, n: int, m: int, p: int) -> Estimate:
    """Lower bound for ``dlqg linearize`` on a grid of ``s`` RK4 steps per interval (``linearize.substeps``)."""
    points = 2 * N * s + 1
    memory = points * n * (n + m) * (2 * _COMPLEX + _FLOAT) + points * (n + p) * _FLOAT
    return Estimate("linearize", memory, points * n * (n + m) * n / _FLOPS, "linearize.substeps",
                    "Jacobians on 2 N s + 1 points")


def estimate_design(N: int, s: int, n: int, m: int, p: int) -> Estimate:
    """Lower bound for ``dlqg design`` (see the module docstring)."""
    k = n + m + p
    return Estimate("design", 12 * N * k * k * _FLOAT, N * s * (2 * n + m) ** 3 / _FLOPS,
                    "linearize.substeps" if s > N else "trajectory.segments",
                    "12 matrices of (n+m+p)^2 per interval")


def estimate_simulate(N: int, s: int, n: int, m: int, p: int, *, runs: int, noise_substeps: int,
                      chunk_size: int | None, store_runs: int, workers: int, compiled: bool = False) -> Estimate:
    """Lower bound for ``dlqg simulate`` (see the module docstring).

    ``compiled``: the compiled engine may run, which draws the noise step by
    step instead of holding an interval's increments (``c n`` floats, not
    ``c s q n``).
    """
    L, q = N * s, noise_substeps
    chunk = max(_BLOCK, min(runs, chunk_size or _BLOCK))
    chunk = -(-chunk // _BLOCK) * _BLOCK
    per_chunk = chunk * n * (1 if compiled else s * q) + (L + 1) * (chunk // _BLOCK) * 2 * n
    stored = min(store_runs, runs) * ((L + 1) * n + N * (m + p) + (N + 1) * n)
    whole = runs * (1 + 2 * n + m) + stored + (L + 1) * 2 * n * 2 + (N + 1) * n * n
    memory = (whole + min(workers, -(-runs // chunk)) * per_chunk) * _FLOAT
    noise_part = min(workers, -(-runs // chunk)) * per_chunk
    if noise_part >= whole and q > 1:
        key = "simulation.noise_substeps"
    elif noise_part >= whole and chunk_size and chunk_size > _BLOCK:
        key = "simulation.chunk_size"
    elif noise_part >= whole:
        key = "trajectory.substeps"
    elif stored > runs * (1 + 2 * n + m):
        key = "simulation.store_runs"
    else:
        key = "simulation.runs"
    time_key = ("simulation.noise_substeps" if q > runs else "simulation.runs" if runs >= L else
                "trajectory.substeps" if s > N else "trajectory.segments")
    return Estimate("simulate", memory, runs * L * q * n * _SIM_STEP, key,
                    "runs x (1 + 2n + m) results, stored runs, noise of c s q n per chunk", time_key)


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
        from .simulate.run import _may_have_kernels
    except ImportError:  # a simulate without engines
        return False
    return bool(_may_have_kernels(plant))


def check_run_budget(cfg: Any, runs: int | None = None) -> list[Estimate]:
    """Check every stage of ``dlqg run`` from the config alone, before the first starts.

    The trajectory's N is known up front only with ``trajectory.segments``;
    with ``sample_time`` the stages are checked again as they start.
    """
    traj = cfg.trajectory
    if traj is None or traj.segments is None:
        return []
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
