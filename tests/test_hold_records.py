"""What a held design and a held simulation record, and how the summary labels them.

The double integrator with named units: the hold datasets carry the state,
input and output units, a ``--hold-time`` simulation records how long it held
and from when, and the summary keeps the designed horizon apart from the hold.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import pytest

from dlqg_cli.config import load_config
from dlqg_cli.pipeline import design_file, linearize_file, optimize_file, simulate_file
from dlqg_cli.report import collect_inputs, summary_rows

pytestmark = pytest.mark.slow  # the whole pipeline, end to end

ROOT = Path(__file__).resolve().parent.parent
LTI = ROOT / "configs" / "lti_double_integrator.toml"
UNITS = ['model.state_units=["m", "m/s"]', 'model.input_units=["N"]']


@pytest.fixture(scope="module")
def held(tmp_path_factory):
    d = tmp_path_factory.mktemp("held_records")
    cfg = load_config(LTI, ["design.hold=true", "simulation.u_limit=[1.5]", *UNITS])
    traj, _ = optimize_file(cfg, d / "t.h5")
    lin = linearize_file(cfg, traj, d / "l.h5")
    ctrl, _ = design_file(cfg, lin, d / "c.h5")
    sim, _ = simulate_file(cfg, ctrl, d / "s.h5", runs=64, hold_time=1.0)
    return {"controller": ctrl, "simulation": sim}


def test_hold_datasets_carry_their_units(held):
    with h5py.File(held["controller"]) as f:
        got = {k: list(f[f"hold/{k}"].attrs.get("units")) for k in ("x_eq", "u_eq", "y_eq", "sample_time")}
    assert got == {"x_eq": ["m", "m/s"], "u_eq": ["N"], "y_eq": ["m"], "sample_time": ["s"]}


def test_a_held_simulation_records_its_hold(held):
    with h5py.File(held["simulation"]) as f:
        a = dict(f.attrs)
    # 1 s of hold at T = 0.2 s after t_f = 2 s
    assert a["hold_samples"] == 5 and a["hold_time_units"] == "s"
    assert a["hold_start"] == pytest.approx(2.0, rel=1e-9) and a["hold_time"] == pytest.approx(1.0, rel=1e-9)


def test_the_summary_keeps_the_designed_horizon_apart_from_the_hold(held):
    rows = dict(summary_rows(collect_inputs([held["simulation"]])))
    assert rows["final time t_f"] == "2 s" and rows["samples N"] == "10"
    assert rows["hold after t_f (stationary law)"] == "1 s, 5 samples"
    assert rows["simulated horizon"] == "3 s, 15 samples"


def test_the_summary_shows_the_actuator_limit_not_the_planning_bound(held):
    rows = dict(summary_rows(collect_inputs([held["simulation"]])))
    assert "peak input, worst run (bound)" not in rows
    value = rows["peak input, worst run (actuator limit)"]
    assert "(1.5)" in value and "(1)" not in value, value
