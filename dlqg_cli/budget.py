"""Up-front size checks: refuse, before starting, a stage that cannot fit.

Each estimate is computed from the config (and, for later stages, the input
artifact's N and substeps): the bytes of the arrays the stage allocates at its
peak, as the code is, and the seconds its inner loops take at a rate faster
than this code reaches. A stage is refused (exit 2, naming the key and the
estimate) only when the estimate exceeds the memory available or
``budget.max_seconds``, so a stage never dies after minutes with a
MemoryError. The memory estimates are checked against the peak numpy really
allocates (tracemalloc), at a small and a large size of every stage: within a
factor 2 (tests/test_budget.py).

The formulas follow the code (floats of 8 bytes; every stage also has a fixed
working set of some 0.75 MiB: the config, the model, the artifact read and
written, measured 0.4-1.2 MiB):

optimize (``trajectory.segments`` N, ``substeps`` s, ``starts`` B, n states,
m inputs, L = N s RK4 steps)
    the B starts are solved together on a coarse grid of a few intervals
    (their RK4 stages and step maps, ``2 n^2 + 2 n m + 8 n`` floats per step
    and start), the best alone on N: per RK4 step the trajectory, its RK4
    stages and the exact step Jacobians the adjoint (reverse) sweep and its
    recursive-doubling scan run through, ``16 n^2 (n+m) + 32 n`` floats
    (measured: 283 floats per step for n = 2, m = 1 and 1864 for n = 4,
    m = 2, linear in L from 600 to 40000 steps). The larger phase counts.
    With state bounds also the node sensitivities and their temporary
    (``2 B (L+1) n (N m + 1)``). Time: at least 10 iterations of ``L n^2
    (n+m)`` multiply-adds, and each start some milliseconds.
linearize (``linearize.substeps`` j, the Jacobian grid of P = 2 N j + 1 points)
    ``A``, ``B``, the grid's states and times: ``P (n (n+m) + n + 2)`` floats
    (the complex-step temporaries are made in chunks).
design
    the Jacobian grid read (twice: the input and the integration's working
    copies, ``2 N (2j+1) (n (n+m) + n + 1)`` floats), and per interval some
    12 matrices of size ``(n+m+p)^2``; time ``N j (2n+m)^3``.
simulate (``runs`` R, ``noise_substeps`` q, ``chunk_size`` c, ``workers``,
N + K samples with ``--hold-time`` adding K)
    per run ``1 + 2n + m`` floats of results; per block of 64 runs its sums of
    dx and dx^2 at every node and of dx dx' at the samples, kept until they
    are merged (``(L+1) 2n + (N+1) n (n+1) / 2``); the stored runs; along the
    L steps the noise factors and their computation, the nominal and the
    per-node statistics (``9 n^2 + 11 n`` floats per step); per chunk and
    worker the noise increments (``c s q n`` floats for the numpy engine,
    ``c n`` for the compiled one). Time ``R L q n`` state updates.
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
#: Bytes every stage allocates whatever its size (config, model, the artifacts read and written):
#: 0.4-1.2 MiB measured with tracemalloc.
_BASE = 0.75 * 2**20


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


def estimate_optimize(N: int, s: int, starts: int, n: int, m: int, bounds: bool) -> Estimate:
    """Estimate for ``dlqg optimize`` with N segments (see the module docstring).

    The starts are solved together on a coarse grid of ``Nc`` intervals, the
    best carried to N alone: the larger of the two phases is needed.
    """
    def phase(N: int, B: int, per_step: int) -> tuple[float, float]:
        L, W = N * s, N * m + 1
        sens = 2 * B * (L + 1) * n * W if bounds else 0
        return sens, B * L * per_step

    # the B starts in lockstep hold their RK4 stages and step maps; the best one alone on N also
    # the step Jacobians of its adjoint sweep
    lockstep, adjoint = 2 * n * n + 2 * n * m + 8 * n, 16 * n * n * (n + m) + 32 * n

    Nc = min(N, max(4, -(-(n + 1) // m) + 2))
    coarse, fine = phase(Nc, starts, lockstep), phase(N, 1, adjoint)
    big = max((coarse, "coarse"), (fine, "fine"), key=lambda c: sum(c[0]))
    (sens, steps), which = big
    if which == "coarse":
        key = "trajectory.substeps" if s > starts else "trajectory.starts"
    else:
        key = "trajectory.substeps" if s > N else "trajectory.segments"
    work = 10 * N * s * n * n * (n + m) / _FLOPS
    seconds = starts * _START_SECONDS + work
    key_time = "trajectory.starts" if starts * _START_SECONDS > work else key
    formula = ("starts x the coarse grid's RK4 steps and Jacobians" if which == "coarse"
               else "the trajectory and its step Jacobians on N x substeps RK4 steps"
               + (", node sensitivities for the state bounds" if bounds else ""))
    return Estimate("optimize", (sens + steps) * _FLOAT + _BASE, seconds, key, formula, key_time)


def estimate_linearize(N: int, s: int, n: int, m: int, p: int) -> Estimate:
    """Estimate for ``dlqg linearize`` on a grid of ``s`` RK4 steps per interval (``linearize.substeps``)."""
    points = 2 * N * s + 1
    memory = points * (n * (n + m) + n + 2) * _FLOAT + N * (n + p) * _FLOAT + _BASE
    return Estimate("linearize", memory, points * n * (n + m) * n / _FLOPS, "linearize.substeps",
                    "Jacobians on 2 N s + 1 points")


def estimate_design(N: int, s: int, n: int, m: int, p: int) -> Estimate:
    """Estimate for ``dlqg design`` on the Jacobian grid of ``s`` steps per interval (see the module docstring)."""
    k = n + m + p
    grid = 2 * N * (2 * s + 1) * (n * (n + m) + n + 1)
    return Estimate("design", (grid + 12 * N * k * k) * _FLOAT + _BASE, N * s * (2 * n + m) ** 3 / _FLOPS,
                    "linearize.substeps" if s > N else "trajectory.segments",
                    "the Jacobian grid and 12 matrices of (n+m+p)^2 per interval")


def estimate_simulate(N: int, s: int, n: int, m: int, p: int, *, runs: int, noise_substeps: int,
                      chunk_size: int | None, store_runs: int, workers: int, compiled: bool = False,
                      hold_samples: int = 0, hold_time: float | None = None) -> Estimate:
    """Estimate for ``dlqg simulate`` (see the module docstring).

    ``compiled``: the compiled engine may run, which draws the noise step by
    step instead of holding an interval's increments (``c n`` floats, not
    ``c s q n``). ``hold_samples``: the samples ``--hold-time`` (``hold_time``
    seconds, named in the message) adds after the design's N.
    """
    N_all = N + hold_samples
    L, q = N_all * s, noise_substeps
    chunk = max(_BLOCK, min(runs, chunk_size or _BLOCK))
    chunk = -(-chunk // _BLOCK) * _BLOCK
    per_chunk = chunk * n * (1 if compiled else s * q)
    blocks = -(-runs // _BLOCK) * ((L + 1) * 2 * n + (N_all + 1) * n * (n + 1) // 2)
    stored = min(store_runs, runs) * ((L + 1) * n + N_all * (m + p) + (N_all + 1) * n)
    along = L * (9 * n * n + 11 * n) + N_all * (3 * n * n + 2 * n * (m + p))
    whole = runs * (1 + 2 * n + m) + blocks + stored + along
    noise_part = min(workers, -(-runs // chunk)) * per_chunk
    memory = (whole + noise_part) * _FLOAT + _BASE
    if hold_samples > N:
        key = "--hold-time"
    elif noise_part >= whole and q > 1:
        key = "simulation.noise_substeps"
    elif noise_part >= whole and chunk_size and chunk_size > _BLOCK:
        key = "simulation.chunk_size"
    elif noise_part >= whole or along >= whole / 2:
        key = "trajectory.substeps"
    elif stored > runs * (1 + 2 * n + m) + blocks:
        key = "simulation.store_runs"
    else:
        key = "simulation.runs"
    time_key = ("--hold-time" if hold_samples > N else "simulation.noise_substeps" if q > runs else
                "simulation.runs" if runs >= L else "trajectory.substeps" if s > N else "trajectory.segments")
    formula = "runs x (1 + 2n + m) results, per-block node sums, stored runs, noise factors along the steps"
    if hold_samples:
        formula += (f"; N = {N} + {hold_samples} samples of --hold-time"
                    + (f" {hold_time:g} s" if hold_time is not None else ""))
    return Estimate("simulate", memory, runs * L * q * n * _SIM_STEP, key, formula, time_key)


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
