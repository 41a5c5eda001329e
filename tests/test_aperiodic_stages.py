"""Aperiodic sampling instants through linearize, design, simulate, export and the hold law.

Independent truths: the interval integrals of an LTI plant by Gauss-Legendre quadrature of
the matrix exponential on each interval (not Van Loan's block exponential the design uses),
Monte-Carlo z-scores of the predicted cost, the exported C replayed against ``dlqg simulate``,
and the equidistant result for instants given explicitly.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.linalg as sla
from typer.testing import CliRunner

from dlqg_cli.cli import app
from dlqg_cli.config import parse_config_text
from dlqg_cli.pipeline import design_file, hold_period, linearize_file, optimize_file, simulate_file

runner = CliRunner()
ROOT = Path(__file__).resolve().parent.parent
A_OSC = np.array([[0.0, 1.0], [-4.0, -0.4]])
INSTANTS = [0.0, 0.1, 0.3, 0.45, 0.8, 1.0, 1.1, 1.5]
FRACTIONS = [0.0, 0.2, 0.35, 0.45, 0.5, 0.55, 0.62, 0.7, 0.8, 0.9, 1.0]

OSC = f"""
[model]
kind = "lti"
A = {A_OSC.tolist()}
B = [[0.0], [1.0]]
[output]
measured = ["x1"]
[trajectory]
objective = "quadratic"
x_initial = [0.0, 0.0]
x_final = [0.5, 0.0]
u_max = [10.0]
Qx = [1.0, 0.1]
Ru = [0.1]
sample_instants = {INSTANTS}
substeps = 4
[noise]
Sigma0 = [1e-2, 1e-2]
Xi = [0.01, 0.03]
Theta = [1e-4]
[cost]
Q0 = [1.0, 0.1]
R0 = [0.1]
F0 = [1.0, 0.1]
[linearize]
substeps = 4
"""


def _lti_aperiodic() -> str:
    text = (ROOT / "configs" / "lti_double_integrator.toml").read_text()
    import re

    return re.sub(r"^segments = 10 .*$", f"sample_fractions = {FRACTIONS}", text, flags=re.M)


def _design(tmp_path: Path, text: str, tag: str = ""):
    cfg = parse_config_text(text, base_dir=tmp_path)
    traj = optimize_file(cfg, tmp_path / f"t{tag}.h5")[0]
    lin = linearize_file(cfg, traj, tmp_path / f"l{tag}.h5")
    return cfg, design_file(cfg, lin, tmp_path / f"d{tag}.h5")[0]


def _gauss(fun, T: float, nodes: int = 24):
    """int_0^T fun(s) ds by Gauss-Legendre: the integrands are entire functions of s on an interval of
    |lambda| T <= 0.8, so 24 nodes reach round-off."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    s = 0.5 * T * (x + 1.0)
    return sum(0.5 * T * wi * fun(si) for si, wi in zip(s, w))


def test_aperiodic_lti_integrals_against_per_interval_quadrature(tmp_path):
    cfg, ctrl = _design(tmp_path, OSC)
    B = np.array([[0.0], [1.0]])
    Q0, R0, Xi = np.diag([1.0, 0.1]), np.array([[0.1]]), np.diag([0.01, 0.03])
    # Gamma(s) = int_0^s e^{A r} dr B = A^{-1} (e^{A s} - I) B in closed form (A_OSC is invertible)
    Gam = lambda s: np.linalg.solve(A_OSC, sla.expm(A_OSC * s) - np.eye(2)) @ B  # noqa: E731
    with h5py.File(ctrl) as f:
        np.testing.assert_allclose(f["t_samples"][()], INSTANTS, rtol=0, atol=1e-15)
        d = {k: f[k][()] for k in ("Phi", "Gamma", "Qk", "Mk", "Rk", "Wk")}
        assert bool(f.attrs["exact_intervals"])
    for k, T in enumerate(np.diff(INSTANTS)):
        want = {
            "Phi": sla.expm(A_OSC * T),
            "Gamma": Gam(T),
            "Qk": _gauss(lambda s: sla.expm(A_OSC * s).T @ Q0 @ sla.expm(A_OSC * s), T),
            "Mk": _gauss(lambda s: sla.expm(A_OSC * s).T @ Q0 @ Gam(s), T),
            "Rk": _gauss(lambda s: R0 + Gam(s).T @ Q0 @ Gam(s), T),
            "Wk": _gauss(lambda s: sla.expm(A_OSC * s) @ Xi @ sla.expm(A_OSC * s).T, T),
        }
        for name, W in want.items():
            # two exact methods (block exponential, quadrature of the exponential) agree to round-off
            np.testing.assert_allclose(d[name][k], W, rtol=0, atol=1e-10 * max(1.0, np.abs(W).max()),
                                       err_msg=f"{name}[{k}] on T = {T}")


def test_equidistant_instants_reproduce_the_sample_time_design_bit_for_bit(tmp_path):
    grid = [0.0, 0.2, 0.4, 0.6000000000000001, 0.8, 1.0, 1.2000000000000002, 1.4000000000000001, 1.6]
    a = OSC.replace(f"sample_instants = {INSTANTS}", "segments = 8\nsample_time = 0.2")
    b = OSC.replace(f"sample_instants = {INSTANTS}", f"sample_instants = {grid}")
    _, da = _design(tmp_path, a, "a")
    _, db = _design(tmp_path, b, "b")
    with h5py.File(da) as fa, h5py.File(db) as fb:
        for k in ("t_samples", "u_nominal", "x_nominal", "Phi", "Gamma", "L", "H", "S", "P"):
            np.testing.assert_array_equal(fa[k][()], fb[k][()], err_msg=k)
        assert fa.attrs["expected_cost"] == fb.attrs["expected_cost"]


def test_hold_law_takes_the_last_interval():
    assert hold_period([0.0, 0.1, 0.2, 0.30000000000000004]) == pytest.approx(0.1, rel=1e-15)
    assert hold_period(INSTANTS) == pytest.approx(0.4, rel=1e-15)


def test_export_tables_carry_the_intervals(tmp_path):
    from dlqg_cli.export import export_controller
    from dlqg_cli.export.tables import read_controller

    _, ctrl = _design(tmp_path, OSC)
    t = read_controller(ctrl)
    assert not t.equidistant
    np.testing.assert_allclose(t.sample_intervals, np.diff(INSTANTS), rtol=0, atol=1e-15)
    export_controller(ctrl, "json", tmp_path / "j")
    doc = json.loads(next((tmp_path / "j").glob("*.json")).read_text())
    assert "sample_time" not in doc and "aperiodic" in doc["readme"]
    np.testing.assert_array_equal(doc["sample_intervals"], t.sample_intervals)
    export_controller(ctrl, "mat", tmp_path / "m")
    from scipy.io import loadmat

    mat = loadmat(next((tmp_path / "m").glob("*.mat")))
    assert "sample_time" not in mat
    np.testing.assert_array_equal(mat["sample_intervals"].ravel(), t.sample_intervals)
    export_controller(ctrl, "c", tmp_path / "c", name="ap")
    header = (tmp_path / "c" / "ap.h").read_text()
    assert "#define AP_APERIODIC 1" in header and "AP_SAMPLE_TIME" not in header
    assert "ap_sample_instants[AP_N_SAMPLES + 1]" in header and "must sample at" in header
    src = (tmp_path / "c" / "ap.c").read_text()
    line = next(ln for ln in src.splitlines() if ln.startswith("const double ap_sample_instants"))
    values = [float(v) for v in line.split("{")[1].split("}")[0].split(",")]
    np.testing.assert_array_equal(values, t.t_samples)  # shortest round-trip decimals: the doubles


@pytest.mark.slow
@pytest.mark.parametrize("seed", [3, 11])
def test_monte_carlo_is_unbiased_on_an_aperiodic_time_optimal_grid(tmp_path, seed):
    cfg, ctrl = _design(tmp_path, _lti_aperiodic())
    with h5py.File(ctrl) as f:
        t = f["t_samples"][()]
        predicted = float(f.attrs["expected_cost"])
    T = np.diff(t)
    assert T.max() / T.min() > 3.9  # the grid is aperiodic (0.05 t_f to 0.2 t_f)
    _, res = simulate_file(cfg, ctrl, tmp_path / "s.h5", runs=20_000, seed=seed)
    z = (res.mean_cost - predicted) / res.cost_standard_error
    # the plant is linear, so the predicted cost is the exact expectation: |z| <= 3 but 0.3 % of the time
    assert abs(z) <= 3.0, (res.mean_cost, predicted, z)


@pytest.mark.slow
def test_exported_c_replays_dlqg_simulate_on_an_aperiodic_grid(tmp_path):
    from test_export_closed_loop import closed_loop

    path = tmp_path / "lti_aperiodic.toml"
    path.write_text(_lti_aperiodic())
    closed_loop(path, tmp_path, [])


@pytest.mark.slow
def test_exported_timed_c_replays_dlqg_simulate_on_an_aperiodic_grid(tmp_path):
    """The current estimator with a 50 ms delay (below the shortest interval, 0.1 t_f)."""
    from test_export_closed_loop import timed_c_in_the_loop

    cfg, ctrl = _design(tmp_path, _lti_aperiodic().replace("[design]", '[design]\nestimator = "current"\ndelay = 0.05'))
    _, t, _, _ = timed_c_in_the_loop(cfg, ctrl, tmp_path, "late")
    assert not t.equidistant


@pytest.mark.slow
@pytest.mark.parametrize("sets, words", [
    (["trajectory.segments=none", "trajectory.sample_fractions=[0, 0.6, 0.5, 1]"], "strictly increasing"),
    (["trajectory.segments=none", "trajectory.sample_fractions=[0.1, 0.5, 1]"], "t_0 = 0"),
    (["trajectory.sample_fractions=[0, 0.5, 1]"], "segments = 10"),
    (["trajectory.segments=none", "trajectory.sample_fractions=[0, 0.5, 1]", "trajectory.sample_instants=[0, 1]"],
     "not both"),
])
def test_cli_bad_instants_are_exit_2_on_one_line(tmp_path, config_path, sets, words):
    args = ["optimize", str(config_path("lti_double_integrator")), "-o", str(tmp_path / "t.h5")]
    r = runner.invoke(app, args + sum((["--set", s] for s in sets), []))
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "trajectory.sample_" in lines[0] and words in lines[0], r.output
    assert not (tmp_path / "t.h5").exists()


@pytest.mark.slow
def test_sweep_over_grids_gives_each_grids_own_design(tmp_path):
    """A sweep point on an aperiodic grid is the design of that grid run stage by stage."""
    path = tmp_path / "lti.toml"
    path.write_text(_lti_aperiodic())
    eq = [k / 10 for k in range(11)]
    grid = f"trajectory.sample_fractions={eq},{FRACTIONS}"
    r = runner.invoke(app, ["sweep", str(path), "--grid", grid, "--methods", "digital", "--runs", "50",
                            "-o", str(tmp_path / "s.h5")])
    assert r.exit_code == 0, r.output
    with h5py.File(tmp_path / "s.h5") as f:
        tf, pred = f["final_time"][()], f["predicted_cost"][()][:, 0]
    _, ctrl = _design(tmp_path, _lti_aperiodic(), "ap")
    with h5py.File(ctrl) as f:
        t_ap, cost_ap = f["t_samples"][()], float(f.attrs["expected_cost"])
    # the sweep runs the same stages on the same config: the same numbers to the last bit
    assert tf[1] == t_ap[-1] and pred[1] == cost_ap
    assert tf[0] != tf[1] or pred[0] != pred[1]  # the two grids differ


def test_a_swept_grid_replaces_the_configs_segments_and_the_reverse():
    from dlqg_cli.sweep import make_grid, parse_grid_option

    base = {"trajectory": {"objective": "time", "segments": 20, "sample_fractions": None}}
    g = make_grid([parse_grid_option("trajectory.sample_fractions=[0, 0.3, 1],[0, 0.5, 0.7, 1]")])
    assert g.apply(base, 1)["trajectory"] == {"objective": "time", "sample_fractions": [0, 0.5, 0.7, 1]}
    base = {"trajectory": {"objective": "time", "sample_fractions": [0, 0.3, 1]}}
    g = make_grid([parse_grid_option("trajectory.segments=5,10")])
    assert g.apply(base, 0)["trajectory"] == {"objective": "time", "segments": 5}
    base = {"trajectory": {"objective": "quadratic", "segments": 2, "final_time": 1.0}}
    g = make_grid([parse_grid_option("trajectory.sample_instants=[0, 0.5, 2]")])
    assert g.apply(base, 0)["trajectory"] == {"objective": "quadratic", "sample_instants": [0, 0.5, 2]}


def test_hold_law_after_an_aperiodic_grid_has_the_last_interval(tmp_path):
    text = OSC.replace('x_final = [0.5, 0.0]', 'x_final = [0.0, 0.0]').replace("[linearize]", "[design]\nhold = true\n[linearize]")
    _, ctrl = _design(tmp_path, text)
    with h5py.File(ctrl) as f:
        assert float(f["hold/sample_time"][()]) == pytest.approx(INSTANTS[-1] - INSTANTS[-2], rel=1e-12)


def test_a_delay_not_below_the_shortest_instant_interval_is_refused():
    from dlqg_cli.errors import ConfigError

    with pytest.raises(ConfigError) as exc:
        parse_config_text(OSC + "[design]\ndelay = 0.1\n")  # the shortest interval is 0.1 s
    assert "design.delay" in str(exc.value) and "0.1" in str(exc.value)
    parse_config_text(OSC + "[design]\ndelay = 0.09\n")


@pytest.mark.slow
def test_dlqg_run_on_an_aperiodic_grid_reports_the_real_instants(tmp_path):
    path = tmp_path / "lti.toml"
    path.write_text(_lti_aperiodic())
    r = runner.invoke(app, ["run", str(path), "--runs", "200", "-o", str(tmp_path / "r")])
    assert r.exit_code == 0, r.output
    summary = (tmp_path / "r" / "summary.md").read_text()
    assert "not equidistant" in summary
    with h5py.File(tmp_path / "r" / "simulation.h5") as f:
        t = f["t_samples"][()]
    np.testing.assert_allclose(t / t[-1], FRACTIONS, rtol=0, atol=1e-15)
    assert (tmp_path / "r" / "inputs.png").stat().st_size > 0
