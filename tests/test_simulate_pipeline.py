"""The simulate stage in the pipeline: the Xi conventions and the plant-side noise overrides."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from dlqg_cli.artifacts import read_artifact
from dlqg_cli.config import load_config
from dlqg_cli.errors import ConfigError
from dlqg_cli.pipeline import design_file, linearize_file, optimize_file, simulate_file

LTI = "configs/lti_double_integrator.toml"


@pytest.fixture(scope="module")
def lin(tmp_path_factory):
    out = tmp_path_factory.mktemp("lti")
    cfg = load_config(LTI)
    traj = optimize_file(cfg, out / "trajectory.h5")[0]
    return out, linearize_file(cfg, traj, out / "linear.h5")


def _attrs(path):
    return read_artifact(path, "simulate").attrs


def _design(out, lin_path, sets, name):
    cfg = load_config(LTI, sets)
    return cfg, design_file(cfg, lin_path, out / f"{name}.h5")


def test_held_step_variance_designs_for_the_equivalent_intensity(lin):
    out, lin_path = lin
    with h5py.File(lin_path) as f:
        T = float(np.diff(f["t_samples"][()])[0])
    h = T / 10  # the config's substeps
    _, (_, held) = _design(out, lin_path, ["noise.Xi_convention=held_step_variance", "noise.Xi=[0, 0.5]"], "held")
    _, (_, white) = _design(out, lin_path, [f"noise.Xi=[0, {0.5 * h!r}]"], "white")
    # the same design: Xi read as a held variance is the intensity Xi h (round-off of Xi * h)
    np.testing.assert_allclose(held.integrals.Wk, white.integrals.Wk, rtol=1e-13, atol=1e-300)
    np.testing.assert_allclose(held.H, white.H, rtol=1e-10)
    assert held.expected_cost == pytest.approx(white.expected_cost, rel=1e-12)


def test_plant_side_noise_overrides_change_the_truth_not_the_design(lin):
    out, lin_path = lin
    cfg, (ctrl, d) = _design(out, lin_path, [], "controller")
    _, base = simulate_file(cfg, ctrl, out / "base.h5", runs=640, seed=3)
    # the plant has no process noise and a better sensor than the design assumed
    wrong = load_config(LTI, ["simulation.Xi=[0, 0]", "simulation.Theta=[1e-5]", "simulation.plant={}"])
    path, res = simulate_file(wrong, ctrl, out / "wrong.h5", runs=640, seed=3)
    attrs, base_attrs = _attrs(path), _attrs(out / "base.h5")
    assert attrs["noise_differs"] == ["Xi", "Theta"] and attrs["plant_differs"] is False
    assert base_attrs["noise_differs"] == [] and base_attrs["plant_differs"] is False
    assert attrs["predicted_cost"] == base_attrs["predicted_cost"] == pytest.approx(d.expected_cost)
    assert attrs["Xi_convention"] == "intensity" and attrs["engine"] == "compiled"
    # with less noise the runs cost less (common random numbers for the initial state)
    assert res.mean_cost < base.mean_cost
    # and a plant that differs is said so
    heavy = load_config(LTI, ["simulation.plant={A = [[0.0, 1.0], [0.0, -0.5]]}"])
    path, _ = simulate_file(heavy, ctrl, out / "heavy.h5", runs=64, seed=3)
    attrs = _attrs(path)
    assert attrs["plant_differs"] is True and attrs["noise_differs"] == []


def test_override_with_the_design_value_is_not_a_difference(lin):
    out, lin_path = lin
    cfg, (ctrl, _) = _design(out, lin_path, [], "controller2")
    same = load_config(LTI, ["simulation.Xi=[0.0, 1e-2]"])  # equal to [noise] Xi
    path, _ = simulate_file(same, ctrl, out / "same.h5", runs=64, seed=1)
    assert _attrs(path)["noise_differs"] == []


def test_override_shapes_are_checked():
    with pytest.raises(ConfigError) as err:
        load_config(LTI, ["simulation.Theta=[1e-4, 1e-4]"])  # p = 1 output
    assert err.value.key.startswith("simulation.Theta")
    with pytest.raises(ConfigError) as err:
        load_config(LTI, ["simulation.Xi=[[0, 1], [1, 0]]"])  # not positive semi-definite
    assert err.value.key.startswith("simulation.Xi")
