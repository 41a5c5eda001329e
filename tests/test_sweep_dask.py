"""`--scheduler local:2`: a real dask.distributed LocalCluster of two worker processes (no mock).

Its results must be bit-identical to the local run's, whatever the engine,
the number of workers or the shard split.
"""

from __future__ import annotations

import contextlib
import importlib.util
import socket

import pytest
from typer.testing import CliRunner

from dlqg_cli.cli import app
from dlqg_cli.sweep.engine import usable_cpus
from sweep_helpers import LTI, assert_same_sweep

# found, not imported: importing distributed costs each test process a second at collection
pytestmark = pytest.mark.skipif(importlib.util.find_spec("distributed") is None,
                                reason="the [distributed] extra is not installed")  # .ci/run installs it


runner = CliRunner()
ARGS = ["--sample-times", "0.2,0.25,0.4", "--grid", "cost.R0=[0.1],[1.0]", "--runs", "130",
        "--methods", "digital,emulated"]  # 130 runs: three 64-run blocks, the last one partial


@pytest.mark.skipif(usable_cpus() < 2, reason="local:2 is capped to the one usable CPU")
@pytest.mark.slow
def test_a_local_cluster_of_two_workers_gives_the_local_results_bit_for_bit(tmp_path, monkeypatch):
    from dlqg_cli.sweep import engine as engine_mod
    from dlqg_cli.sweep.tasks import simulate_method, simulate_part

    submitted: dict[tuple[int, str], list[range]] = {}  # the block ranges sent to the cluster, per (point, method)
    real_open = engine_mod.open_engine

    @contextlib.contextmanager
    def recording_engine(jobs, scheduler):
        with real_open(jobs, scheduler) as engine:
            if scheduler is not None:  # the cluster's engine: what it is sent is recorded
                real_submit = engine.submit

                def submit(fn, *args):
                    if fn is simulate_part:
                        _, designs, method, blocks = args
                        submitted.setdefault((designs.point, method), []).append(blocks)
                    elif fn is simulate_method:  # a whole Monte-Carlo: all three blocks
                        _, designs, method = args
                        submitted.setdefault((designs.point, method), []).append(range(0, 3))
                    return real_submit(fn, *args)

                engine.submit = submit
            yield engine

    monkeypatch.setattr(engine_mod, "open_engine", recording_engine)
    local = tmp_path / "local.h5"
    assert runner.invoke(app, ["sweep", LTI, *ARGS, "-o", str(local)]).exit_code == 0
    dask = tmp_path / "dask.h5"
    with socket.socket() as busy:  # another cluster's port 8787: the sweep's log must not warn about it
        try:
            busy.bind(("127.0.0.1", 8787))
            busy.listen()
        except OSError:
            pass  # held already: the same situation
        r = runner.invoke(app, ["sweep", LTI, *ARGS, "--scheduler", "local:2", "--shard", "1/2", "-o", str(dask),
                                "--keep-artifacts", str(tmp_path / "kept")])
    assert r.exit_code == 0, r.output
    assert "warning" not in r.stderr, r.stderr
    # shard 1/2 of the 6 points has 3, each with 2 methods. While designs remain to be sent, a
    # Monte-Carlo goes out whole; those of the last point(s) went out as two tasks (two workers)
    # each, so the merge below includes merges of parts run in different processes
    assert len(submitted) == 3 * 2, submitted
    split = [ranges for ranges in submitted.values() if len(ranges) > 1]
    assert split and all(sorted(r, key=lambda b: b.start) == [range(0, 1), range(1, 3)] for r in split), submitted
    assert all(ranges == [range(0, 3)] for ranges in submitted.values() if len(ranges) == 1), submitted
    kept = sorted(tmp_path.glob("kept/point*/simulation_*.h5"))  # merged parts are kept as simulate keeps them
    assert len(kept) == 3 * 2, kept
    pool = tmp_path / "pool.h5"  # the other shard on the local process pool
    r = runner.invoke(app, ["sweep", LTI, *ARGS, "-j", "2", "--shard", "2/2", "-o", str(pool)])
    assert r.exit_code == 0, r.output
    merged = tmp_path / "merged.h5"
    r = runner.invoke(app, ["sweep-merge", str(dask), str(pool), "-o", str(merged)])
    assert r.exit_code == 0, r.output
    assert_same_sweep(merged, local)


def test_an_unreachable_scheduler_is_a_usage_error(tmp_path, monkeypatch):
    monkeypatch.setattr("dlqg_cli.sweep.engine.CONNECT_TIMEOUT", "1s")  # nothing listens there: no need to wait 10 s
    r = runner.invoke(app, ["sweep", LTI, *ARGS, "--scheduler", "tcp://127.0.0.1:9", "-o", str(tmp_path / "s.h5")])
    assert r.exit_code == 2 and "--scheduler" in r.stderr and "Traceback" not in r.output, r.output
    assert not any(tmp_path.iterdir())  # no empty checkpoint left to block the next run


def test_block_ranges_partition_the_blocks_into_at_most_the_tasks_asked():
    from dlqg_cli.sweep.tasks import block_ranges

    for runs in (1, 64, 65, 130, 1000, 6400):
        blocks = -(-runs // 64)
        for tasks in (1, 2, 3, 7, 200):
            ranges = block_ranges(runs, tasks)
            assert len(ranges) == min(tasks, blocks)
            assert [b for r in ranges for b in r] == list(range(blocks))  # consecutive, each block once
            assert min(map(len, ranges)) >= 1 and max(map(len, ranges)) - min(map(len, ranges)) <= 1
