"""The compiled C controller in the loop of the nonlinear plant reproduces `dlqg simulate`.

`dlqg simulate` runs the built-in compensator (on the compiled engine when
numba is there); the same simulation (same config, same seed, hence the same
initial states and noise) on the numpy engine with the exported C, compiled
by the system compiler and called through ctypes as the per-sample
controller (`dlqg_cli.simulate.controller`), must give the same cost for
every run.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from dlqg_cli.cli import app
from dlqg_cli.config import load_config
from dlqg_cli.export import export_controller
from dlqg_cli.export.host import HostController
from dlqg_cli.export.tables import read_controller
from dlqg_cli.pipeline import design_file, linearize_file, optimize_file, simulate_file

runner = CliRunner()
ROOT = Path(__file__).resolve().parent.parent
IBM = ROOT / "configs" / "ibm7535_angles.toml"
LTI = ROOT / "configs" / "lti_double_integrator.toml"
RUNS, SEED = 128, 7


def design(cfg_path: Path, out: Path, overrides: list[str]) -> Path:
    cfg = load_config(cfg_path, overrides)
    traj, _ = optimize_file(cfg, out / "t.h5")
    lin = linearize_file(cfg, traj, out / "l.h5")
    return design_file(cfg, lin, out / "c.h5")[0]


def timed_c_in_the_loop(cfg, ctrl: Path, tmp_path: Path, name: str):
    """A timed design's exported C (double), compiled with cc, in the loop of ``dlqg simulate``
    (128 runs, seed 7) and replaying its stored measurements: both give simulate's inputs to
    1e-12 of their largest. Returns (simulate's result, the controller tables, the C host, the
    replay's inputs)."""
    _, ref = simulate_file(cfg, ctrl, tmp_path / "sim.h5", runs=128, seed=7)
    t = read_controller(ctrl)
    assert t.timed
    export_controller(ctrl, "c", tmp_path / "c", name=name)
    host = HostController(tmp_path / "c", name, "double", t.n, t.m, t.p, timed=True)
    with h5py.File(tmp_path / "sim.h5") as f:
        x_nominal = f["x_nominal"][()]
    _, res = simulate_file(cfg, ctrl, tmp_path / "with_c.h5", runs=128, seed=7,
                           controller_object=host.sample_controller(x_nominal))
    # the same operations in the same order as the built-in compensator; the engines agree to round-off
    scale = np.abs(ref.u).max()
    np.testing.assert_allclose(res.u, ref.u, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(res.cost, ref.cost, rtol=1e-9)
    u_c, _ = host.replay(ref.y)
    np.testing.assert_allclose(u_c, ref.u, rtol=0, atol=1e-12 * scale)
    return ref, t, host, u_c


def closed_loop(cfg_path: Path, tmp_path: Path, overrides: list[str], extra: list[str] = ()) -> None:
    ctrl = design(cfg_path, tmp_path, overrides)
    sets = sum((["--set", o] for o in overrides), [])
    ref = tmp_path / "dlqg_simulate.h5"
    r = runner.invoke(app, ["simulate", str(cfg_path), str(ctrl), "-o", str(ref), "--runs", str(RUNS), "--seed",
                            str(SEED), *extra, *sets])
    assert r.exit_code == 0, r.output
    t = read_controller(ctrl)
    export_controller(ctrl, "c", tmp_path / "c", name="loop")
    host = HostController(tmp_path / "c", "loop", "double", t.n, t.m, t.p)
    with h5py.File(ref) as f:
        want = {k: f[k][()] for k in ("runs/cost", "stored/u", "stored/xhat", "x_nominal")}
        mean = float(f.attrs["mean_cost"])
    cfg = load_config(cfg_path, overrides)
    hold_time = float(extra[1]) if extra else None
    _, res = simulate_file(cfg, ctrl, tmp_path / "with_c.h5", runs=RUNS, seed=SEED, hold_time=hold_time,
                           controller_object=host.sample_controller(want["x_nominal"]))
    # 1e-9: the C folds Gamma L into F_k and rounds differently (1e-15 relative per step), and the two
    # engines agree to round-off; the nonlinear plant and the cost integral carry that along, far below 1e-9
    np.testing.assert_allclose(res.cost, want["runs/cost"], rtol=1e-9, atol=0)
    assert res.mean_cost == pytest.approx(mean, rel=1e-9)
    np.testing.assert_allclose(res.u, want["stored/u"], rtol=0, atol=1e-12 * np.abs(want["stored/u"]).max())
    np.testing.assert_allclose(res.xhat, want["stored/xhat"], rtol=0, atol=1e-12 * np.abs(want["stored/xhat"]).max())


@pytest.mark.slow
def test_c_in_the_loop_of_the_arm_gives_dlqg_simulates_cost(tmp_path):
    closed_loop(IBM, tmp_path, [])


@pytest.mark.slow
def test_c_in_the_loop_with_saturation_and_a_hold(tmp_path):
    closed_loop(LTI, tmp_path, ["design.hold=true", "simulation.u_limit=[1.02]"], ["--hold-time", "1.0"])
