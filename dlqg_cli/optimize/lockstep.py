"""Several solver runs in lock-step, sharing batched model evaluations.

Each start of the search is a *job* running in its own thread; whenever every
unfinished job waits for a model evaluation, all their requests are
evaluated in one batched :meth:`~dlqg_cli.optimize.engine._Engine.evaluate`
call. Only one thread computes at a time, so results do not depend on
scheduling.
"""

from __future__ import annotations

import math
import threading
from typing import Any, Callable, Sequence

import numpy as np

from .engine import _Engine
from .trajectory import _Eval, _Request


class _Aborted(Exception):
    """Raised inside a worker when the lock-step run is torn down."""


class _Lockstep:
    """Run several solver jobs so that their model evaluations are batched.

    Each job is a callable ``job(evaluate, emit)``: ``evaluate(requests)``
    blocks until the engine has evaluated the list of :class:`_Request` for
    this job, ``emit(event)`` queues a progress event. With more than one job
    every job runs in its own thread; the calling thread waits until every
    unfinished job is blocked in ``evaluate`` (or done), evaluates all their
    requests in one :meth:`_Engine.evaluate` call, and wakes them. Only one
    thread computes at a time, so the results do not depend on timing, and
    the progress callback is only ever called from the calling thread.

    Returns the jobs' return values; an exception raised by a job is re-raised
    in the calling thread (the first one, by job index).
    """

    def __init__(self, engine: _Engine, progress: Callable[[dict], None] | None):
        self.engine = engine
        self.progress = progress

    def run(self, jobs: Sequence[Callable[[Callable, Callable], Any]],
            between_rounds: Callable[[], None] | None = None) -> list[Any]:
        if len(jobs) == 1:
            def emit1(ev: dict) -> None:
                if self.progress is not None:
                    self.progress(ev)
            return [jobs[0](self.engine.evaluate, emit1)]

        K = len(jobs)
        cond = threading.Condition()
        pending: dict[int, list[_Request]] = {}
        answers: dict[int, Any] = {}
        finished: set[int] = set()
        events: list[dict] = []
        outcome: list[Any] = [None] * K
        failed: list[BaseException | None] = [None] * K
        state = {"abort": False}

        def make_eval(i: int):
            def evaluate(reqs: list[_Request]) -> list[_Eval]:
                with cond:
                    if state["abort"]:
                        raise _Aborted()
                    pending[i] = list(reqs)
                    cond.notify_all()
                    while i not in answers and not state["abort"]:
                        cond.wait()
                    if state["abort"]:
                        raise _Aborted()
                    ans = answers.pop(i)
                if isinstance(ans, BaseException):
                    raise ans
                return ans
            return evaluate

        def emit(ev: dict) -> None:
            with cond:
                events.append(ev)

        # numpy's error state is per thread: the jobs inherit the caller's (optimize()
        # silences overflow in trial points; a new thread would print multi-line warnings)
        errstate = np.geterr()

        def worker(i: int) -> None:
            try:
                with np.errstate(**errstate):
                    outcome[i] = jobs[i](make_eval(i), emit)
            except BaseException as exc:  # noqa: BLE001 - handed to the calling thread
                failed[i] = exc
            finally:
                with cond:
                    finished.add(i)
                    cond.notify_all()

        threads = [threading.Thread(target=worker, args=(i,), daemon=True, name=f"dlqg-start-{i}")
                   for i in range(K)]
        try:
            for t in threads:
                t.start()
            while True:
                with cond:
                    while len(pending) + len(finished) < K:
                        cond.wait()
                    batch = dict(pending)
                    pending.clear()
                    evs = list(events)
                    events.clear()
                    if between_rounds is not None:
                        between_rounds()
                if self.progress is not None:
                    for ev in evs:
                        self.progress(ev)
                if not batch:
                    break
                order = sorted(batch)
                flat = [r for i in order for r in batch[i]]
                try:
                    res = self.engine.evaluate(flat)
                    ans: dict[int, Any] = {}
                    pos = 0
                    for i in order:
                        ans[i] = res[pos : pos + len(batch[i])]
                        pos += len(batch[i])
                except Exception as exc:  # noqa: BLE001 - each job sees the failure
                    ans = {i: exc for i in order}
                with cond:
                    answers.update(ans)
                    cond.notify_all()
        except BaseException:
            with cond:
                state["abort"] = True
                cond.notify_all()
            for t in threads:
                t.join(timeout=5.0)
            raise
        for t in threads:
            t.join()
        with cond:
            evs = list(events)
        if self.progress is not None:
            for ev in evs:
                self.progress(ev)
        for exc in failed:
            if exc is not None:
                raise exc
        return outcome


class _Race:
    """Iteration budget shared by the starts of one lock-step group.

    Once some start has converged after k iterations, the others may run to
    ``max(1.5 k, k + 10)`` iterations; a start still running then is abandoned
    (it is slower than the one that converged and rarely better). Reports
    take effect between lock-step rounds, so the outcome does not depend on
    thread scheduling."""

    def __init__(self, budget: float = math.inf) -> None:
        self.budget = budget  # the limit until some start has converged
        self.first: int | None = None
        self._pending: list[int] = []
        self._lock = threading.Lock()

    def report(self, iterations: int) -> None:
        with self._lock:
            self._pending.append(int(iterations))

    def commit(self) -> None:
        with self._lock:
            if self._pending:
                k = min(self._pending)
                self.first = k if self.first is None else min(self.first, k)
                self._pending.clear()

    def limit(self) -> float:
        if self.first is None:
            return self.budget
        return max(1.5 * self.first, self.first + 10)
