"""The entry points: check the options, build the plan, run chunks of blocks, merge."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from typing import Any, Callable, Iterable

import numpy as np
from numpy.typing import ArrayLike

from ..checks import as_int
from ..errors import ConfigError
from ..models.base import Model
from ..models.guard import nonfinite_tolerated
from . import numpy_engine
from .controller import SampleController
from .inputs import Compensator, Uncertainty, check_dimensions, check_square
from .plan import BLOCK_SIZE, Plan, default_chunk
from .result import BlockResults, SimulationResult, merge_blocks

__all__ = ["ENGINES", "simulate", "simulate_blocks", "may_have_kernels"]

ENGINES = ("auto", "compiled", "numpy")


def simulate(
    plant: Model,
    compensator: Compensator,
    uncertainty: Uncertainty,
    Q0: ArrayLike,
    R0: ArrayLike,
    F0: ArrayLike,
    *,
    runs: int,
    seed: int,
    open_loop: bool = False,
    u_limit: ArrayLike | None = None,
    noise_substeps: int = 1,
    chunk_size: int | None = None,
    store_runs: int = 10,
    workers: int = 1,
    engine: str = "auto",
    controller: SampleController | None = None,
    max_diverged_fraction: float = 0.01,
    progress: Callable[[int, int], None] | None = None,
) -> SimulationResult:
    """Monte-Carlo runs of the nonlinear plant under the digital compensator.

    See the package docstring (:mod:`dlqg_cli.simulate`) for the model, the
    noise scheme and its order, what is measured and the random numbers.

    Parameters
    ----------
    plant : Model
        The simulated plant (may differ from the design model).
    compensator : Compensator
    uncertainty : Uncertainty
        The plant's truth (may differ from the noise the design assumed).
    Q0 : array_like, shape (n, n)
    R0 : array_like, shape (m, m)
    F0 : array_like, shape (n, n)
        Weights of the continuous-time cost (eq. 9).
    runs : int
        Number of runs, at least 1.
    seed : int
        Non-negative seed.
    open_loop : bool
        Apply ``u0`` only (``du = 0``; the predictor still runs).
    u_limit : array_like, shape (m,), optional
        Saturation ``|u_i| <= u_limit_i`` (``inf`` for none); the predictor is
        fed the ``du`` actually applied.
    noise_substeps : int
        Plant RK4 steps per design RK4 step (a finer integration and noise grid).
    chunk_size : int, optional
        Runs per task, rounded up to a multiple of :data:`BLOCK_SIZE`; does
        not change the results. Default: 256 (compiled), up to 4096 (numpy,
        fewer if memory asks for it).
    store_runs : int
        Number of leading runs whose trajectories are kept.
    workers : int
        Threads running chunks concurrently: the compiled engine and numpy's
        random-number fills release the GIL, numpy's loops partly. Does not
        change the results; the plant's ``f`` and ``g`` must then be
        thread-safe (pure numpy functions are).
    engine : {"auto", "compiled", "numpy"}
        ``auto``: compiled when the plant has compiled kernels
        (:mod:`dlqg_cli.models.compiled`) and no *controller* is given.
        The engines agree to round-off, not bit for bit.
    controller : SampleController, optional
        Replaces the built-in compensator (numpy engine only; see
        :mod:`dlqg_cli.simulate.controller`). ``compensator`` still gives the
        nominal, the grids and the initial estimate.
    max_diverged_fraction : float
        Runs that leave the finite range (the plant diverged, or a user
        model returned NaN) are recorded and left out of every statistic,
        with one :class:`RuntimeWarning`, if they are at most this fraction
        of the runs; more is a :class:`~dlqg_cli.errors.NumericalError`.
        In ``[0, 1)``; ``0`` makes any divergence an error.
    progress : callable, optional
        ``progress(done_runs, total_runs)``, called at the start and after
        each chunk, from the calling thread.

    Returns
    -------
    SimulationResult

    Raises
    ------
    ConfigError
        Bad option or dimensions that do not agree (the message says which).
    NumericalError
        More than ``max_diverged_fraction`` of the runs left the finite range (the plant diverged).

    Notes
    -----
    Chunk independence needs the plant's ``f`` and ``g`` to compute every
    run independently of the others in the batch, which elementwise numpy
    code does; a model that multiplies the batch by a matrix with ``@``
    (BLAS) may round differently (about 1 ulp) for different batch sizes; the
    built-in models use :class:`~dlqg_cli.models.base.RowMap` for that reason.
    """
    plan, chunk_blocks, runner = _prepare(plant, compensator, uncertainty, Q0, R0, F0, runs=runs, seed=seed,
                                          open_loop=open_loop, u_limit=u_limit, noise_substeps=noise_substeps,
                                          chunk_size=chunk_size, store_runs=store_runs, workers=workers,
                                          engine=engine, controller=controller,
                                          max_diverged_fraction=max_diverged_fraction)
    tasks = [(b, min(chunk_blocks, plan.blocks - b)) for b in range(0, plan.blocks, chunk_blocks)]
    parts = _run_tasks(runner, tasks, plan.runs, int(workers), progress)
    return merge_blocks(parts)


def simulate_blocks(
    plant: Model,
    compensator: Compensator,
    uncertainty: Uncertainty,
    Q0: ArrayLike,
    R0: ArrayLike,
    F0: ArrayLike,
    *,
    blocks: range,
    runs: int,
    seed: int,
    **options: Any,
) -> BlockResults:
    """Run only the seeded blocks *blocks* of the simulation :func:`simulate` would run.

    For distributing one simulation over processes or machines: every task
    calls this with the same arguments and its own consecutive range of
    blocks (``range(0, ceil(runs / 64))`` in all); :func:`~.result.merge_blocks`
    of the parts equals ``simulate(...)`` with the same arguments bit for bit.
    *options* are :func:`simulate`'s keyword options (``progress`` and
    ``workers`` excepted).

    Raises
    ------
    ValueError
        *blocks* is empty, not consecutive, or outside the simulation's blocks.
    """
    if "workers" in options or "progress" in options:
        raise TypeError("simulate_blocks takes neither workers nor progress")
    plan, chunk_blocks, runner = _prepare(plant, compensator, uncertainty, Q0, R0, F0, runs=runs,
                                          seed=seed, workers=1, **options)
    if not isinstance(blocks, range) or blocks.step != 1 or len(blocks) == 0 \
            or blocks.start < 0 or blocks.stop > plan.blocks:
        raise ValueError(f"blocks must be a non-empty range within range(0, {plan.blocks}), got {blocks!r}")
    tasks = [(b, min(chunk_blocks, blocks.stop - b)) for b in range(blocks.start, blocks.stop, chunk_blocks)]
    parts = _run_tasks(runner, tasks, plan.runs, 1, None)
    return _concat(parts)


# --------------------------------------------------------------------------- internals
def _prepare(plant, comp, unc, Q0, R0, F0, *, runs, seed, open_loop=False, u_limit=None, noise_substeps=1,
             chunk_size=None, store_runs=10, workers=1, engine="auto", controller=None, max_diverged_fraction=0.01):
    """Check the options, build the plan, choose the engine: (plan, blocks per chunk, runner)."""
    runs = as_int(runs, "simulation.runs", minimum=1)
    seed = as_int(seed, "simulation.seed", minimum=0)
    store_runs = as_int(store_runs, "simulation.store_runs", minimum=0)
    q = as_int(noise_substeps, "simulation.noise_substeps", minimum=1)
    as_int(workers, "simulation.workers", minimum=1)
    if chunk_size is not None:
        chunk_size = as_int(chunk_size, "simulation.chunk_size", minimum=1)
    if isinstance(max_diverged_fraction, bool) or not isinstance(max_diverged_fraction, (int, float)) \
            or not 0.0 <= max_diverged_fraction < 1.0:
        raise ConfigError(f"expected a number in [0, 1), got {max_diverged_fraction!r}",
                          key="simulation.max_diverged_fraction")
    if engine not in ENGINES:
        raise ConfigError(f"expected one of {', '.join(ENGINES)}, got {engine!r}", key="simulation.engine")
    check_dimensions(plant, comp, unc)
    n, m = comp.n, comp.m
    Q0 = check_square(Q0, "cost.Q0", n, f"n={n} states")
    R0 = check_square(R0, "cost.R0", m, f"m={m} inputs")
    F0 = check_square(F0, "cost.F0", n, f"n={n} states")
    lim = None
    if u_limit is not None:
        lim = np.asarray(u_limit, dtype=float)
        if lim.shape != (m,) or np.any(np.isnan(lim)) or np.any(lim <= 0):
            raise ConfigError(
                f"expected {m} positive numbers (m={m} inputs), got {np.asarray(u_limit).tolist()}",
                key="simulation.u_limit",
            )
    plan = Plan.build(plant, comp, unc, Q0, R0, F0, runs=runs, seed=seed, open_loop=bool(open_loop),
                      lim=lim, q=q, R_store=min(store_runs, runs),
                      max_diverged_fraction=float(max_diverged_fraction))
    kernels = _kernels(plant, engine, controller)
    if chunk_size is None:
        chunk_size = default_chunk(plan, kernels is not None)
    chunk_blocks = min(-(-chunk_size // BLOCK_SIZE), plan.blocks)
    if kernels is not None:
        from . import compiled_engine

        def runner(b0: int, nb: int) -> BlockResults:
            return compiled_engine.run_chunk(plan, kernels, b0, nb)
    else:
        maps = numpy_engine.make_maps(plan)

        def runner(b0: int, nb: int) -> BlockResults:
            # thread-local: set per task; a user model's NaN is noted (naming it), the run recorded as diverged
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"), nonfinite_tolerated() as notes:
                res = numpy_engine.run_chunk(plan, maps, b0, nb, controller)
            return replace(res, note=notes[0]) if notes and (res.diverged >= 0).any() else res
    return plan, chunk_blocks, runner


def _kernels(plant: Model, engine: str, controller: SampleController | None):
    """The plant's compiled kernels if the compiled engine is to run, else None."""
    if engine == "numpy":
        return None
    if controller is not None:
        if engine == "compiled":
            raise ConfigError("an external controller runs on the numpy engine only", key="simulation.engine")
        return None
    if engine == "auto" and not may_have_kernels(plant):
        return None  # a user model: do not import numba for nothing
    from ..models.compiled import kernels_of

    kernels = kernels_of(plant)
    if kernels is None and engine == "compiled":
        raise ConfigError("the simulated plant has no compiled kernels (use engine 'numpy' or 'auto')",
                          key="simulation.engine")
    return kernels


def may_have_kernels(plant: Model) -> bool:
    """What :func:`~dlqg_cli.models.compiled.kernels_of` accepts, decided without importing numba."""
    from ..models.base import LinearOutput
    from ..models.lti import LTI
    from ..models.two_link import TwoLink

    while isinstance(plant, LinearOutput):
        plant = plant.plant
    return isinstance(plant, (LTI, TwoLink)) or callable(getattr(plant, "compiled_kernels", None))


def _run_tasks(runner, tasks, runs: int, workers: int, progress) -> list[BlockResults]:
    parts: list[BlockResults] = []
    done = 0
    if progress is not None:
        progress(0, runs)
    if workers == 1 or len(tasks) == 1:
        results: Iterable[BlockResults] = (runner(b0, nb) for b0, nb in tasks)
        pool = None
    else:
        pool = ThreadPoolExecutor(max_workers=workers)
        results = pool.map(lambda task: runner(*task), tasks)
    try:
        for res in results:
            parts.append(res)
            done += res.cost.size
            if progress is not None:
                progress(done, runs)
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    return parts


def _concat(parts: list[BlockResults]) -> BlockResults:
    """Consecutive parts as one :class:`BlockResults`."""
    if len(parts) == 1:
        return parts[0]
    stored = {}
    for name in ("x", "u", "y", "xhat"):
        have = [p.stored[name] for p in parts if name in p.stored]
        if have:
            stored[name] = np.concatenate(have)
    cat = {name: np.concatenate([getattr(p, name) for p in parts])
           for name in ("cost", "final_error", "max_deviation", "peak_input", "node_sums", "sample_sums")}
    return BlockResults(meta=parts[0].meta, first_block=parts[0].first_block,
                        blocks=sum(p.blocks for p in parts), stored=stored, **cat)
