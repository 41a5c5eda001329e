"""`--scheduler local:2`: a real dask.distributed LocalCluster of two worker processes (no mock).

Its results must be bit-identical to the local run's, whatever the engine,
the number of workers or the shard split.
"""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from dlqg_cli.cli import app
from sweep_helpers import LTI, assert_same_sweep

pytest.importorskip("distributed", reason="the [distributed] extra is not installed")  # .ci/run installs it


runner = CliRunner()
ARGS = ["--sample-times", "0.2,0.25,0.4", "--grid", "cost.R0=[0.1],[1.0]", "--runs", "130",
        "--methods", "digital,emulated"]  # 130 runs: three 64-run blocks, the last one partial


def test_a_local_cluster_of_two_workers_gives_the_local_results_bit_for_bit(tmp_path):
    local = tmp_path / "local.h5"
    assert runner.invoke(app, ["sweep", LTI, *ARGS, "-o", str(local)]).exit_code == 0
    dask = tmp_path / "dask.h5"
    r = runner.invoke(app, ["sweep", LTI, *ARGS, "--scheduler", "local:2", "--shard", "1/2", "-o", str(dask)])
    assert r.exit_code == 0, r.output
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
