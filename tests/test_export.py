"""`dlqg export`: the exported controller is the compensator `dlqg simulate` runs.

The C is compiled by the system compiler with the strict flags in both
precisions (a missing `cc` is a failure, not a skip) and fed the stored
measurement records of a simulation; the .mat and JSON files load back to
the artifact's arrays exactly.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.io
from typer.testing import CliRunner

from dlqg_cli.cli import app
from dlqg_cli.config import load_config
from dlqg_cli.export import export_controller
from dlqg_cli.export.host import HostController, compile_object, compiler
from dlqg_cli.export.reference import run_controller
from dlqg_cli.export.tables import read_controller
from dlqg_cli.pipeline import design_file, linearize_file, optimize_file, simulate_file
from pendulum_case import pendulum_toml

runner = CliRunner()
ROOT = Path(__file__).resolve().parent.parent
IBM = ROOT / "configs" / "ibm7535_angles.toml"
FULL = ROOT / "configs" / "ibm7535_full_state.toml"
LTI = ROOT / "configs" / "lti_double_integrator.toml"
TESTS = Path(__file__).resolve().parent

PENDULUM = pendulum_toml(simulation="runs = 64\nstore_runs = 8")


def pipeline(cfg_path: Path, out: Path, overrides=(), runs: int = 64) -> dict[str, Path]:
    """optimize, linearize, design and simulate into ``out``; the paths by stage."""
    cfg = load_config(cfg_path, overrides)
    out.mkdir(parents=True, exist_ok=True)
    traj, _ = optimize_file(cfg, out / "trajectory.h5")
    lin = linearize_file(cfg, traj, out / "linear.h5")
    ctrl, _ = design_file(cfg, lin, out / "controller.h5")
    sim, _ = simulate_file(cfg, ctrl, out / "simulation.h5", runs=runs)
    return {"trajectory": traj, "linear": lin, "controller": ctrl, "simulation": sim}


@pytest.fixture(scope="module")
def ibm(tmp_path_factory):
    return pipeline(IBM, tmp_path_factory.mktemp("ibm"))


@pytest.fixture(scope="module")
def lti_saturated(tmp_path_factory):
    # |u0| = 1 on the bang-bang nominal: a limit of 1.02 clips most corrections
    return pipeline(LTI, tmp_path_factory.mktemp("lti_sat"), ["simulation.u_limit=[1.02]"])


def stored(sim: Path) -> dict[str, np.ndarray]:
    with h5py.File(sim) as f:
        return {k: f[f"stored/{k}"][()] for k in ("y", "u", "xhat")} | {"x_nominal": f["x_nominal"][()]}


def export_c(ctrl: Path, out: Path, precision: str = "double", name: str = "ctl") -> HostController:
    res = export_controller(ctrl, "c", out, name=name, precision=precision)
    assert [p.name for p in res.paths] == [f"{name}.h", f"{name}.c"]
    t = read_controller(ctrl)
    return HostController(out, name, precision, t.n, t.m, t.p)


def assert_replays_simulate(run: dict[str, Path], tmp_path: Path) -> None:
    rec = stored(run["simulation"])
    c = export_c(run["controller"], tmp_path)
    u, xhat = c.replay(rec["y"])
    # 1e-12: the C folds Gamma L into F_k, simulate keeps them apart; both round to ~1e-16
    # relative per step and the predictor's 20-50 steps amplify that by far less than 1e4
    assert np.max(np.abs(u - rec["u"])) <= 1e-12 * np.max(np.abs(rec["u"]))
    x_abs = rec["x_nominal"][None] + xhat
    assert np.max(np.abs(x_abs - rec["xhat"])) <= 1e-12 * np.max(np.abs(rec["xhat"]))


def test_compiler_is_there():
    # the export's proof needs the system compiler: its absence fails here, never skips
    assert Path(compiler()).exists()


def test_c_compiles_strictly_and_freestanding_in_both_precisions(ibm, tmp_path):
    for precision in ("double", "float"):
        d = tmp_path / precision
        export_controller(ibm["controller"], "c", d, name="arm", precision=precision)
        obj = compile_object(d / "arm.c", d / "arm.o", "-ffreestanding")
        undefined = subprocess.run(["nm", "-u", str(obj)], capture_output=True, text=True, check=True).stdout
        assert undefined.strip() == "", f"the {precision} C needs {undefined}: not freestanding"
        header = (d / "arm.h").read_text()
        real = "double" if precision == "double" else "float"
        assert f"typedef {real} arm_real;" in header
        assert "#define ARM_N_STATES 4" in header and "#define ARM_N_SAMPLES 20" in header
        assert "32 multiply-adds" in header and "#define ARM_MULTIPLY_ADDS 32" in header
        assert f"#define ARM_TABLE_BYTES {(8 if real == 'double' else 4) * 724}" in header
        source = (d / "arm.c").read_text()
        assert "static const arm_real arm_F[ARM_N_SAMPLES][ARM_N_STATES][ARM_N_STATES]" in source
        assert "malloc" not in source and "stdio" not in source and "math.h" not in source


def test_c_double_reproduces_the_simulated_inputs_and_predictions(ibm, tmp_path):
    assert_replays_simulate(ibm, tmp_path)


def test_c_with_saturation_reproduces_the_simulated_inputs(lti_saturated, tmp_path):
    rec = stored(lti_saturated["simulation"])
    assert np.mean(np.isclose(np.abs(rec["u"]), 1.02, rtol=0, atol=1e-15)) > 0.2  # the limit is active
    assert_replays_simulate(lti_saturated, tmp_path)
    t = read_controller(lti_saturated["controller"])
    assert t.saturated and t.multiply_adds == 2 * (2 + 1 + 1) + 2 * 1 * 2  # n(n+m+p) + 2mn
    # in float too the C is its emulation, clipping included
    c = export_c(lti_saturated["controller"], tmp_path / "f", "float")
    u32, x32 = run_controller(t, rec["y"], np.float32)
    u, xhat = c.replay(rec["y"])
    assert np.array_equal(u, u32.astype(float)) and np.array_equal(xhat, x32.astype(float))
    assert np.mean(np.abs(u) == np.float32(1.02)) > 0.2


def test_c_float_is_the_numpy_emulation_and_close_to_double(ibm, tmp_path):
    rec = stored(ibm["simulation"])
    c = export_c(ibm["controller"], tmp_path, "float")
    u, xhat = c.replay(rec["y"])
    t = read_controller(ibm["controller"])
    u32, x32 = run_controller(t, rec["y"], np.float32)
    # the emulation rounds every operation to float in the C's order: the same bits
    assert np.array_equal(u, u32.astype(float)) and np.array_equal(xhat, x32.astype(float))
    # float keeps 24 bits (6e-8); the measured deviation is 1e-6 of the largest input, 1e-5 leaves room
    assert np.max(np.abs(u - rec["u"])) <= 1e-5 * np.max(np.abs(rec["u"]))
    res = export_controller(ibm["controller"], "c", tmp_path / "f2", precision="float")
    dev = res.float_deviation
    assert dev is not None and 0 < dev["max_rel"] < 1e-5 and dev["samples"] == 64 * 20


def test_c_return_codes_and_nothing_changed_on_error(ibm, tmp_path):
    c = export_c(ibm["controller"], tmp_path)
    t = read_controller(ibm["controller"])
    s = c.state()
    assert s.k == 0 and np.array_equal(s.xhat[:], t.dxhat0)
    nan_y = np.array([np.nan, 0.0])
    assert c.update(s, nan_y) == -4 and c.update(s, [np.inf, 0.0]) == -4
    assert s.k == 0 and np.array_equal(s.xhat[:], t.dxhat0)
    for k in range(t.N):
        assert c.input(s)[0] == 0 and c.update(s, t.y_nominal[k]) == 0
    before = s.xhat[:]
    assert c.input(s)[0] == -1 and c.update(s, t.y_nominal[-1]) == -1  # past the horizon, no hold law
    assert s.k == t.N and s.xhat[:] == before
    s.k = -3
    assert c.input(s)[0] == -2 and c.update(s, t.y_nominal[0]) == -2
    header = (tmp_path / "ctl.h").read_text()
    for code, value in (("OK", "0"), ("ERR_HORIZON", "(-1)"), ("ERR_STATE", "(-2)"), ("ERR_NULL", "(-3)"),
                        ("ERR_MEASUREMENT", "(-4)")):
        assert f"#define CTL_{code} {value}  /* " in header


def test_c_null_pointers(ibm, tmp_path):
    c = export_c(ibm["controller"], tmp_path)
    import ctypes

    s = c.state()
    assert c.lib.ctl_input(ctypes.byref(s), None) == -3 and c.lib.ctl_update(None, None) == -3  # the C API's own names


def test_mat_loads_back_to_the_artifact_exactly(ibm, tmp_path):
    (path,) = export_controller(ibm["controller"], "mat", tmp_path).paths
    m = scipy.io.loadmat(path)
    with h5py.File(ibm["controller"]) as f:
        h5 = {k: f[k][()] for k in ("t_samples", "u_nominal", "y_nominal", "x_nominal", "dxhat0", "Phi", "Gamma",
                                   "C", "L", "H")}
    N = h5["L"].shape[0]
    assert m["L"].shape == (2, 4, N) and m["u_nominal"].shape == (2, N) and m["t_samples"].shape == (1, N + 1)
    for k in ("Phi", "Gamma", "C", "L", "H"):
        assert np.array_equal(np.moveaxis(m[k], -1, 0), h5[k]), k
    for k in ("u_nominal", "y_nominal", "x_nominal"):
        assert np.array_equal(m[k].T, h5[k]), k
    assert np.array_equal(m["t_samples"][0], h5["t_samples"]) and np.array_equal(m["dxhat0"][:, 0], h5["dxhat0"])
    t = read_controller(ibm["controller"])
    assert np.array_equal(np.moveaxis(m["F"], -1, 0), t.F)
    assert m["sample_time"][0, 0] == t.sample_time and m["N"][0, 0] == N
    readme = str(m["readme"][0])
    assert "xhat = F(:,:,k) * xhat + H(:,:,k) * (y - y_nominal(:,k))" in readme
    # the readme's loop, run in numpy with MATLAB's layout, gives the C inputs
    rec = stored(ibm["simulation"])
    xh, u = m["dxhat0"][:, 0], []
    for k in range(N):
        u.append(m["u_nominal"][:, k] - m["L"][:, :, k] @ xh)
        xh = m["F"][:, :, k] @ xh + m["H"][:, :, k] @ (rec["y"][0, k] - m["y_nominal"][:, k])
    assert np.allclose(u, rec["u"][0], rtol=1e-12, atol=0)


def test_mat_has_the_names_and_units_and_names_phi_minus_hc_for_what_it_is(ibm, tmp_path):
    (path,) = export_controller(ibm["controller"], "mat", tmp_path).paths
    m = scipy.io.loadmat(path)
    t = read_controller(ibm["controller"])
    with h5py.File(ibm["controller"]) as f:
        want = {k: [str(v) for v in f.attrs[k]] for k in ("state_names", "input_names", "output_names",
                                                          "state_units", "input_units", "output_units")}
    for key, texts in want.items():
        cell = m[key]
        assert cell.dtype == object and cell.shape == (1, len(texts)), key
        assert [str(c[0]) if c.size else "" for c in cell[0]] == texts, key
    assert want["state_units"] == ["rad", "rad", "rad/s", "rad/s"]
    assert "A" not in m  # A is the plant's Jacobian in linear.h5; the predictor matrix is Phi - H C
    assert np.array_equal(np.moveaxis(m["Phi_minus_HC"], -1, 0), t.A)
    # 1e-14: the same two-term products, summed in einsum's order rather than BLAS's
    HC = np.einsum("kij,kjl->kil", t.H, t.C)
    np.testing.assert_allclose(t.A, t.Phi - HC, rtol=0, atol=1e-14 * np.abs(t.Phi).max())
    assert "Phi_minus_HC = Phi - H C" in str(m["readme"][0])


def test_json_loads_back_to_the_artifact_exactly(ibm, tmp_path):
    (path,) = export_controller(ibm["controller"], "json", tmp_path).paths
    doc = json.loads(path.read_text())
    with h5py.File(ibm["controller"]) as f:
        for k in ("t_samples", "u_nominal", "y_nominal", "x_nominal", "dxhat0", "Phi", "Gamma", "C", "L", "H"):
            assert np.array_equal(np.array(doc[k]), f[k][()]), k
    t = read_controller(ibm["controller"])
    assert np.array_equal(np.array(doc["F"]), t.F) and np.array_equal(np.array(doc["Phi_minus_HC"]), t.A)
    assert "A" not in doc  # A is the plant's Jacobian in linear.h5; this is Phi - H C
    assert doc["state_units"] == ["rad", "rad", "rad/s", "rad/s"] and doc["input_units"] == ["N m", "N m"]
    assert doc["layout"] == "time-first" and (doc["N"], doc["n"], doc["m"], doc["p"]) == (20, 4, 2, 2)
    assert doc["sample_time"] == t.sample_time and doc["state_names"][0] == "theta1"
    assert "xhat = F[k] * xhat + H[k] * (y - y_nominal[k])" in doc["readme"]


@pytest.mark.parametrize("config", ["ibm_full_state", "lti", "pendulum"])
@pytest.mark.slow
def test_export_works_for_the_shipped_configs_and_a_user_model(config, tmp_path, monkeypatch):
    if config == "pendulum":
        monkeypatch.syspath_prepend(str(TESTS))
        path = tmp_path / "pendulum.toml"
        path.write_text(PENDULUM)
    else:
        path = {"ibm_full_state": FULL, "lti": LTI}[config]
    run = pipeline(path, tmp_path / "run", runs=64)
    for fmt in ("mat", "json"):
        r = runner.invoke(app, ["export", str(run["controller"]), "--format", fmt, "-o", str(tmp_path / fmt)])
        assert r.exit_code == 0, r.output
        assert r.stdout.split() == [str(tmp_path / fmt / f"dlqg_controller.{fmt}")]
    r = runner.invoke(app, ["export", str(run["controller"]), "--format", "c", "-o", str(tmp_path / "c")])
    assert r.exit_code == 0, r.output
    assert "multiply-adds per sample" in r.stderr
    assert_replays_simulate(run, tmp_path / "c")


def test_cli_prints_the_paths_and_the_figures(ibm, tmp_path):
    r = runner.invoke(app, ["export", str(ibm["controller"]), "--format", "c", "--precision", "float",
                            "--name", "arm", "-o", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert r.stdout.split() == [str(tmp_path / "arm.h"), str(tmp_path / "arm.c")]
    assert "32 multiply-adds per sample, 2896 bytes of float tables" in r.stderr
    assert "largest input deviation" in r.stderr
    r = runner.invoke(app, ["export", str(ibm["controller"]), "--format", "json", "--json", "-o", str(tmp_path)])
    doc = json.loads(r.stdout)
    assert doc["json"] == str(tmp_path / "dlqg_controller.json") and doc["multiply_adds"] == 32


def _fails(args: list[str], code: int, needle: str, out: Path, console_script: bool = False) -> None:
    if console_script:  # typer's own usage errors are one line only through the console script
        proc = subprocess.run([sys.executable, "-m", "dlqg_cli", *args], capture_output=True, text=True)
        rc, stdout, stderr = proc.returncode, proc.stdout, proc.stderr
    else:
        r = runner.invoke(app, args)
        rc, stdout, stderr = r.exit_code, r.stdout, r.stderr
    assert rc == code, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], stderr
    assert stdout == "" and "Traceback" not in stderr
    assert not out.exists() or not any(out.iterdir()), "something was written"


@pytest.mark.slow
def test_bad_input_is_one_line_and_writes_nothing(ibm, tmp_path):
    out = tmp_path / "out"
    ctrl = str(ibm["controller"])
    _fails(["export", str(ibm["simulation"]), "--format", "c", "-o", str(out)], 3,
           "is a 'simulate' artifact, expected 'design'", out)
    _fails(["export", str(tmp_path / "none.h5"), "--format", "c", "-o", str(out)], 3, "no such file", out)
    _fails(["export", ctrl, "--format", "fortran", "-o", str(out)], 2, "fortran", out, console_script=True)
    _fails(["export", ctrl, "--format", "c", "--precision", "half", "-o", str(out)], 2, "half", out,
           console_script=True)
    for bad in ("2fast", "my-ctl", "int", "_Reserved", "a b", "x" * 41):
        _fails(["export", ctrl, "--format", "c", "--name", bad, "-o", str(out)], 2, "--name", out)
    _fails(["export", ctrl, "--format", "mat", "--precision", "float", "-o", str(out)], 2, "--precision", out)
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    _fails(["export", ctrl, "--format", "c", "-o", str(blocker)], 2, str(blocker), out)
    _fails(["export", ctrl, "--format", "json", "-o", str(blocker / "sub")], 2, str(blocker / "sub"), out)
    _fails(["export", ctrl, "--format", "c", "-o", "/proc/dlqg_export"], 2, "/proc/dlqg_export", out)
    assert blocker.read_text() == "not a directory"


def test_a_failed_write_leaves_no_partial_pair(ibm, tmp_path, monkeypatch):
    from dlqg_cli.export import c99

    good = c99.c_source(read_controller(ibm["controller"]))

    class Half:
        header = good.header

        @property
        def source(self):
            raise KeyboardInterrupt  # interrupted between the two files

    monkeypatch.setattr(c99, "c_source", lambda *a, **k: Half())
    with pytest.raises(KeyboardInterrupt):
        export_controller(ibm["controller"], "c", tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_the_readme_loop_compiles_against_an_export_and_runs_the_horizon(ibm, tmp_path):
    import re

    loop = re.search(r"```c\n(.*?)\n```", (ROOT / "README.md").read_text(), re.S).group(1)
    export_controller(ibm["controller"], "c", tmp_path)
    (tmp_path / "main.c").write_text(
        '#include "dlqg_controller.h"\n'
        "static int samples;\n"
        "static void wait_for_sample(void) { samples += 1; }\n"
        "static void write_actuators(const dlqg_controller_real *u) { (void)u; }\n"
        "static void read_sensors(dlqg_controller_real *y) { y[0] = 0.0; y[1] = 0.0; }\n"
        f"int main(void)\n{{\n{loop}\n    return samples == DLQG_CONTROLLER_N_SAMPLES ? 0 : 1;\n}}\n")
    exe = tmp_path / "loop"
    subprocess.run([compiler(), "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", str(tmp_path / "main.c"),
                    str(tmp_path / "dlqg_controller.c"), "-o", str(exe)], check=True, capture_output=True)
    assert subprocess.run([str(exe)]).returncode == 0  # the loop ran the N samples and stopped at the horizon
