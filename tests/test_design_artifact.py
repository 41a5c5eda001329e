"""What the design artifact stores, and that it says so (descriptions, the discrete weights, S of each method)."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from dlqg_cli.cli import app

CONFIG = "configs/lti_double_integrator.toml"
HOLD = ["--set", "trajectory.objective=hold", "--set", "trajectory.x_final=none", "--set", "trajectory.segments=20",
        "--set", "trajectory.sample_time=0.1"]


@pytest.fixture(scope="module")
def linear(tmp_path_factory):
    d = tmp_path_factory.mktemp("art")
    runner = CliRunner()
    for args in (["optimize", CONFIG, *HOLD, "-o", f"{d}/t.h5"], ["linearize", CONFIG, *HOLD, f"{d}/t.h5", "-o", f"{d}/l.h5"]):
        res = runner.invoke(app, args)
        assert res.exit_code == 0, res.output
    return d


@pytest.mark.parametrize("method", ["digital", "discrete", "emulated"])
def test_every_design_dataset_says_what_it_is(linear, method):
    out = linear / f"{method}.h5"
    res = CliRunner().invoke(app, ["design", CONFIG, *HOLD, f"{linear}/l.h5", "--method", method, "-o", str(out)])
    assert res.exit_code == 0, res.output
    with h5py.File(out) as f:
        for name in ("Phi", "Gamma", "Qk", "Mk", "Rk", "Wk", "Vk", "L", "S", "H", "P", "cost_to_go", "integral_error"):
            assert f[name].attrs["description"], name
        assert ("Qd" in f) == (method == "discrete")
        assert f.attrs["exact_intervals"] == 20 and f.attrs["expected_cost_uncertainty"] == 0.0
        if method == "discrete":
            T = np.diff(f["t_samples"][()])[:, None, None]
            np.testing.assert_array_equal(f["Qd"][()], T * np.diag([1.0, 0.1]))  # Q0 T_k, not Q_k
            np.testing.assert_array_equal(f["Md"][()], 0.0)
            assert not np.allclose(f["Qd"][()], f["Qk"][()], rtol=1e-3)  # the true integral differs
        if method == "digital":
            np.testing.assert_allclose(f["S"][()], f["cost_to_go"][()], rtol=1e-12)
        if method == "emulated":
            assert "K(t_k)" in f["S"].attrs["description"]
            # K is not the cost of the sampled loop: the true cost-to-go differs
            assert np.abs(f["S"][0] - f["cost_to_go"][0]).max() > 1e-6 * np.abs(f["cost_to_go"][0]).max()
