"""The sweep loop: submit the points, checkpoint every (point, method) as it finishes.

Each point is one ``design_point`` task, then one ``simulate_method`` task
per designed method, or, on an engine with ``block_tasks > 1`` (Dask) once the last designs are
out, one ``simulate_part`` task per range of its 64-run blocks, merged here exactly; the loop polls
the futures, so every engine (this
process, a process pool, Dask) is driven the same way. Only the parent
writes checkpoints, so a worker on another machine needs no shared disk.
"""

from __future__ import annotations

import time
from typing import Callable, Sequence

from .checkpoint import Checkpoint
from .engine import Engine
from .tasks import (MethodResult, PointDesigns, SweepSpec, block_ranges, design_point,
                    merge_parts, simulate_method, simulate_part)

__all__ = ["run_points"]

#: How often the loop looks at its futures, s: short enough for a prompt Ctrl-C,
#: long enough to cost nothing next to a point (0.1-10 s).
_POLL = 0.01


class _Failed:
    """The future of a task the engine could not take."""

    def __init__(self, exc: BaseException):
        self.exc = exc

    def done(self) -> bool:
        return True

    def result(self):
        raise self.exc


def run_points(
    spec: SweepSpec,
    points: Sequence[int],
    engine: Engine,
    checkpoint: Checkpoint | None,
    done: dict[tuple[int, str], MethodResult],
    *,
    on_result: Callable[[MethodResult], None] | None = None,
    on_point: Callable[[int, list[MethodResult]], None] | None = None,
) -> dict[tuple[int, str], MethodResult]:
    """Compute every (point, method) of ``points`` not already in ``done``.

    Parameters
    ----------
    done : dict
        Finished records by (point, method), e.g. from a checkpoint; they are
        not recomputed. Updated in place and returned.
    on_result, on_point : callable, optional
        Called as each (point, method) and each point finishes.
    """
    methods = spec.methods
    queue = [i for i in points if any((i, m) not in done for m in methods)]
    queue.reverse()  # pop() takes the first point
    pending: list[tuple[object, int, str | None]] = []  # future, point, method (None: design)
    in_flight_designs = 0
    # a few designs ahead of the workers keep them busy; more would only delay
    # the simulations behind them in the engine's queue, and so the checkpoints
    ahead = max(1, engine.workers)

    def submit(fn, *args):
        try:
            return engine.submit(fn, *args)
        except Exception as exc:  # noqa: BLE001 - e.g. a broken pool: the task fails, the sweep goes on
            return _Failed(exc)

    def finish(r: MethodResult) -> None:
        done[(r.point, r.method)] = r
        if checkpoint is not None and r.stage != "worker":
            # a lost worker says nothing about the point: --resume computes it again
            checkpoint.save(r)
        if on_result:
            on_result(r)
        if on_point and all((r.point, m) in done for m in methods):
            on_point(r.point, [done[(r.point, m)] for m in methods])

    # a (point, method) split into block ranges: its designs, its ranges still out, the parts back
    split: dict[tuple[int, str], tuple[PointDesigns, dict[int, range], list]] = {}

    def simulate(designs: PointDesigns, m: str) -> None:
        i = designs.point
        # split only once no more designs are to come: until then the workers have whole tasks
        # to take, and each part repeats the simulation's set-up (~15 ms for the IBM case)
        ranges = block_ranges(spec.runs, 1 if queue else engine.block_tasks)
        if len(ranges) == 1:
            pending.append((submit(simulate_method, spec, designs, m), i, m))
            return
        split[(i, m)] = (designs, {}, [])
        for blocks in ranges:
            fut = submit(simulate_part, spec, designs, m, blocks)
            split[(i, m)][1][id(fut)] = blocks
            pending.append((fut, i, m))

    def design(i: int) -> None:
        missing = tuple(m for m in methods if (i, m) not in done)
        pending.append((submit(design_point, spec, i, missing), i, None))

    while queue or pending:
        while queue and in_flight_designs < ahead:
            i = queue.pop()
            in_flight_designs += 1
            design(i)
        ready = next((p for p in pending if p[0].done()), None)
        if ready is None:
            time.sleep(_POLL)
            continue
        pending.remove(ready)
        fut, i, method = ready
        if method is None:
            in_flight_designs -= 1
            try:
                designs: PointDesigns = fut.result()
            except Exception as exc:  # noqa: BLE001 - the worker died or the engine lost it
                missing = [m for m in methods if (i, m) not in done]
                for m in missing:
                    finish(MethodResult(i, m, stage="worker", reason=f"worker failed: {type(exc).__name__}: {exc}",
                                        exit_code=1))
                continue
            for m, failure in designs.failures.items():
                finish(failure)
            for m in designs.controllers:
                simulate(designs, m)
        elif (i, method) in split:
            designs, out, parts = split[(i, method)]
            blocks = out.pop(id(fut))
            try:
                part, seconds = fut.result()
            except Exception as exc:  # noqa: BLE001 - the worker died or the engine lost it
                part, seconds = MethodResult(i, method, stage="worker", exit_code=1,
                                             reason=f"worker failed: {type(exc).__name__}: {exc}"), 0.0
            parts.append((blocks, part, seconds))
            if not out:
                del split[(i, method)]
                finish(merge_parts(spec, designs, method, parts))
        else:
            try:
                r: MethodResult = fut.result()
            except Exception as exc:  # noqa: BLE001
                r = MethodResult(i, method, stage="worker", reason=f"worker failed: {type(exc).__name__}: {exc}",
                                 exit_code=1)
            finish(r)
    return done
