"""The config file: every check, through the CLI (`dlqg config`), plus the round trip and user models.

Every bad config must stop `dlqg config` with exit code 2 and exactly one line
on stderr, ``error: <file>: <dotted key>: <expected> ... <found>``, without a
traceback; a good one prints the resolved config as TOML that reads back equal.
"""

from __future__ import annotations

import importlib
import importlib.util
import math
import os
import shutil
import sys
import textwrap
import tomllib
import uuid
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
import tomli_w
from typer.testing import CliRunner

from dlqg_cli.cli import app
from dlqg_cli.config import KEYS, Config, load_config, parse_config, parse_config_text, parse_override
from dlqg_cli.errors import ConfigError
from pendulum_case import PENDULUM_CONFIG

ROOT = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent
CONFIGS = ROOT / "configs"
ANGLES = CONFIGS / "ibm7535_angles.toml"
FULL = CONFIGS / "ibm7535_full_state.toml"
LTI_EXAMPLE = CONFIGS / "lti_double_integrator.toml"
SHIPPED = [ANGLES, FULL, LTI_EXAMPLE]

runner = CliRunner()

DEL = object()  # marks a key to delete in a mutation


# -- helpers ---------------------------------------------------------------------------------


def invoke(path: Path | str, *sets: str):
    args = ["config", str(path)]
    for s in sets:
        args += ["--set", s]
    return runner.invoke(app, args)


def assert_error(result, prefix: str, *fragments: str) -> str:
    """Exit 2, nothing on stdout, one line on stderr starting with *prefix*, containing *fragments*."""
    assert result.exit_code == 2, (result.exit_code, result.output)
    assert isinstance(result.exception, SystemExit), result.exception  # no stray exception
    assert "Traceback" not in result.output
    assert result.stdout == ""
    assert result.stderr.endswith("\n")
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    line = lines[0]
    assert line.startswith("error: ")
    assert line.startswith(prefix), (prefix, line)
    for fragment in fragments:
        assert fragment in line, (fragment, line)
    return line


def assert_ok(result, path: Path | str | None = None, base_dir: Path | None = None) -> Config:
    """Exit 0, stdout is TOML that parses to the resolved config; on stderr at most the note of
    the sections some stage needs and the file lacks."""
    assert result.exit_code == 0, result.output
    tomllib.loads(result.stdout)  # valid TOML
    cfg = parse_config_text(result.stdout, base_dir=base_dir)
    note = cfg.missing_sections()
    if note is None:
        assert result.stderr == ""
    else:  # the part after the source (the file as the caller named it)
        assert result.stderr.startswith("warning: ") and result.stderr.endswith(note.split(": ", 1)[1] + "\n")
    if path is not None:
        assert cfg == load_config(path)
    return cfg


def apply(data: dict, changes: dict[str, Any]) -> dict:
    """A deep copy of *data* with dotted keys set (or deleted, value ``DEL``)."""
    data = tomllib.loads(tomli_w.dumps(data))
    for dotted, value in changes.items():
        *parents, last = dotted.split(".")
        table = data
        for part in parents:
            table = table.setdefault(part, {})
        if value is DEL:
            table.pop(last, None)
        else:
            table[last] = value
    return data


def _read(path: Path) -> dict:
    return tomllib.loads(path.read_text())


BASES: dict[str, Callable[[], dict]] = {
    "angles": lambda: _read(ANGLES),
    "full": lambda: _read(FULL),
    "lti": lambda: _read(LTI_EXAMPLE),
    # the angles problem with a fixed final time and a quadratic objective
    "quad": lambda: apply(_read(ANGLES), {"trajectory.objective": "quadratic", "trajectory.final_time": 1.0}),
    # quadratic, fixed sample time instead of segments
    "quad_sample": lambda: apply(
        _read(ANGLES),
        {"trajectory.objective": "quadratic", "trajectory.final_time": 1.0,
         "trajectory.segments": DEL, "trajectory.sample_time": 0.05},
    ),
    # time-optimal with a fixed sample time instead of segments
    "time_sample": lambda: apply(_read(ANGLES), {"trajectory.segments": DEL, "trajectory.sample_time": 0.05}),
    # the output as a C matrix instead of measured states
    "c_output": lambda: apply(
        _read(ANGLES), {"output.measured": DEL, "output.C": [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]]}
    ),
}


def write(tmp_path: Path, data: dict | str | bytes, name: str = "run.toml") -> Path:
    path = tmp_path / name
    if isinstance(data, bytes):
        path.write_bytes(data)
    elif isinstance(data, str):
        path.write_text(data)
    else:
        path.write_text(tomli_w.dumps(data))
    return path


def toml_value(value: Any) -> str:
    """*value* in TOML value syntax, for --set."""
    return tomli_w.dumps({"v": value}).partition("=")[2].strip()


def set_attribution(error_key: str, dotted: str) -> str:
    """How an error names a key that came from --set (see config.parse_config)."""
    related = error_key == dotted or error_key.startswith(dotted + ".") or dotted.startswith(error_key + ".")
    return f"{error_key} (from --set)" if related else error_key


# -- success, round trip ------------------------------------------------------------------------


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_config_prints_its_resolved_toml(path):
    result = invoke(path)
    cfg = assert_ok(result, path)
    resolved = tomllib.loads(result.stdout)
    # defaults are filled in, matrices written out in full
    assert resolved["trajectory"]["substeps"] == 10
    assert resolved["trajectory"]["max_segments"] == 200
    assert resolved["simulation"]["noise_substeps"] == 1
    n = cfg.n
    assert np.shape(resolved["noise"]["Sigma0"]) == (n, n)
    assert np.shape(resolved["noise"]["Theta"]) == (cfg.p, cfg.p)
    assert np.shape(resolved["cost"]["R0"]) == (cfg.m, cfg.m)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_config_round_trips(path):
    cfg = load_config(path)
    text = cfg.to_toml()
    again = parse_config_text(text)
    assert again == cfg
    assert again.to_toml() == text  # the resolved form is a fixed point


@pytest.mark.parametrize("base", sorted(BASES))
def test_every_base_variant_is_valid_and_round_trips(tmp_path, base):
    path = write(tmp_path, BASES[base]())
    cfg = assert_ok(invoke(path), path)
    assert parse_config_text(cfg.to_toml()) == cfg


def test_shipped_configs_dimensions():
    angles, full, lti = (load_config(p) for p in SHIPPED)
    assert (angles.n, angles.m, angles.p) == (4, 2, 2)
    assert (full.n, full.m, full.p) == (4, 2, 4)
    assert (lti.n, lti.m, lti.p) == (2, 1, 1)
    assert lti.trajectory.segments == 10
    np.testing.assert_array_equal(lti.trajectory.u_max, [1.0])
    np.testing.assert_array_equal(lti.trajectory.x_final - lti.trajectory.x_initial, [1.0, 0.0])
    np.testing.assert_array_equal(lti.noise.Theta, [[1e-4]])
    model = lti.design_model()
    np.testing.assert_array_equal(model.f(np.array([0.0, 2.0]), np.array([3.0]), 0.0), [2.0, 3.0])
    np.testing.assert_array_equal(model.g(np.array([5.0, 2.0]), 0.0), [5.0])


def test_equality_is_not_vacuous():
    a = load_config(ANGLES)
    assert a != load_config(ANGLES, ["cost.R0=[0.2, 0.1]"])
    assert a != load_config(ANGLES, ["model.m2=20.0"])
    assert a != load_config(ANGLES, ["simulation.seed=1"])
    assert a != load_config(FULL)


def test_x0_mean_defaults_to_x_initial(tmp_path):
    path = write(tmp_path, apply(_read(ANGLES), {"noise.x0_mean": DEL, "trajectory.x_initial": [0.1, 0, 0, 0]}))
    cfg = assert_ok(invoke(path), path)
    np.testing.assert_array_equal(cfg.noise.x0_mean, [0.1, 0, 0, 0])


def test_minimal_configs(tmp_path):
    # an empty file is the default model without any stage sections
    cfg = assert_ok(invoke(write(tmp_path, "", "empty.toml")))
    assert cfg.model.kind == "two_link" and cfg.trajectory is None and cfg.noise is None
    assert parse_config_text(cfg.to_toml()) == cfg
    lti = "[model]\nkind = 'lti'\nA = [[0.0, 1.0], [0.0, 0.0]]\nB = [[0.0], [1.0]]\n"
    cfg = assert_ok(invoke(write(tmp_path, lti, "lti.toml")))
    assert (cfg.n, cfg.m, cfg.p) == (2, 1, 2)


def test_flat_array_is_a_diagonal_and_psd_allows_zeros(tmp_path):
    path = write(tmp_path, apply(_read(ANGLES), {"noise.Xi": [0.0, 0.0, 0.0, 0.0]}))
    cfg = assert_ok(invoke(path), path)
    np.testing.assert_array_equal(cfg.noise.Xi, np.zeros((4, 4)))
    np.testing.assert_array_equal(cfg.cost.Q0, np.diag([10.0, 1.0, 0.1, 0.1]))
    nested = [[2.0, 1.0, 0.0, 0.0], [1.0, 2.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
    cfg = load_config(ANGLES, [f"cost.Q0={nested}"])
    np.testing.assert_array_equal(cfg.cost.Q0, nested)


def test_semidefinite_matrix_with_round_off_is_accepted():
    v = np.array([0.1, 0.7, 0.3, 1.3])
    M = np.outer(v, v)  # rank one: eigenvalues 0 (to round-off) and |v|^2
    M = 0.5 * (M + M.T)
    cfg = load_config(ANGLES, [f"noise.Sigma0={M.tolist()}"])
    np.testing.assert_array_equal(cfg.noise.Sigma0, M)


@pytest.mark.filterwarnings("error")  # no overflow warning may reach stderr
def test_huge_but_finite_matrix_entries(tmp_path):
    cfg = load_config(ANGLES, ["cost.R0=[1e308, 1.7e308]"])
    assert cfg.cost.R0[1, 1] == 1.7e308
    result = invoke(ANGLES, "cost.R0=[[1.0, 1e308], [-1e308, 1.0]]")
    assert_error(result, f"error: {ANGLES}: cost.R0 (from --set): must be symmetric", "1e+308", "-1e+308")


# -- --set ---------------------------------------------------------------------------------


def _diag(*d: float) -> list[list[float]]:
    return np.diag(d).tolist()


# dotted key -> (base, --set value, extra --set, expected resolved value)
OVERRIDES: dict[str, tuple[str, str, tuple[str, ...], Any]] = {
    "model.kind": ("angles", "two_link", (), "two_link"),
    "output.measured": ("angles", '["theta1", "dtheta1"]', (), ["theta1", "dtheta1"]),
    "output.C": ("c_output", "[[0, 0, 1, 0], [0, 0, 0, 1]]", (), [[0.0, 0, 1, 0], [0, 0, 0, 1]]),
    "trajectory.objective": ("angles", "quadratic", ("trajectory.final_time=1.0",), "quadratic"),
    "trajectory.x_initial": ("angles", "[0.1, 0, 0, 0]", (), [0.1, 0, 0, 0]),
    "trajectory.x_final": ("angles", "[1, 0.5, 0, 0]", (), [1.0, 0.5, 0, 0]),
    "trajectory.u_max": ("angles", "[20, 8.5]", (), [20.0, 8.5]),
    "trajectory.segments": ("angles", "30", (), 30),
    "trajectory.sample_time": ("time_sample", "0.1", (), 0.1),
    "trajectory.final_time": ("quad", "2.0", (), 2.0),
    "trajectory.substeps": ("angles", "5", (), 5),
    "trajectory.x_min": ("angles", "[-inf, -inf, -10, -10]", (), [-math.inf, -math.inf, -10.0, -10.0]),
    "trajectory.x_max": ("angles", "[inf, 3, 10, 10]", (), [math.inf, 3.0, 10.0, 10.0]),
    "trajectory.max_segments": ("angles", "100", (), 100),
    "trajectory.starts": ("angles", "2", (), 2),
    "trajectory.Qx": ("quad", "[1, 2, 3, 4]", (), _diag(1, 2, 3, 4)),
    "trajectory.Ru": ("quad", "[0.5, 0.25]", (), _diag(0.5, 0.25)),
    "trajectory.Fx": ("quad", "[[2, 1, 0, 0], [1, 2, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]", (),
                      [[2.0, 1, 0, 0], [1, 2, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
    "trajectory.x_ref": ("quad", "[1, 0, 0, 0]", (), [1.0, 0, 0, 0]),
    "trajectory.u_ref": ("quad", "[0, 1]", (), [0.0, 1.0]),
    "trajectory.terminal_constraint": ("quad", "true", (), True),
    "noise.x0_mean": ("angles", "[0.01, 0, 0, 0]", (), [0.01, 0, 0, 0]),
    "noise.Sigma0": ("angles", "[1, 1, 1, 1]", (), _diag(1, 1, 1, 1)),
    "noise.Xi": ("angles", "[0, 0, 1, 1]", (), _diag(0, 0, 1, 1)),
    "noise.Theta": ("angles", "[4e-4, 4e-4]", (), _diag(4e-4, 4e-4)),
    "noise.Xi_convention": ("angles", "held_step_variance", (), "held_step_variance"),
    "cost.Q0": ("angles", "[1, 1, 1, 1]", (), _diag(1, 1, 1, 1)),
    "cost.R0": ("angles", "[0.2, 0.2]", (), _diag(0.2, 0.2)),
    "cost.F0": ("angles", "[0, 0, 0, 0]", (), _diag(0, 0, 0, 0)),
    "linearize.substeps": ("angles", "20", (), 20),
    "design.method": ("angles", "discrete", (), "discrete"),
    "design.rtol": ("angles", "1e-4", (), 1e-4),
    "design.estimator": ("angles", "current", (), "current"),
    "design.delay": ("angles", "0.005", (), 0.005),
    "design.hold": ("angles", "true", (), True),
    "analysis.window": ("angles", "6", (), 6),
    "analysis.rtol": ("angles", "1e-10", (), 1e-10),
    "simulation.runs": ("angles", "10", (), 10),
    "simulation.seed": ("angles", "7", (), 7),
    "simulation.store_runs": ("angles", "0", (), 0),
    "simulation.chunk_size": ("angles", "100", (), 100),
    "simulation.noise_substeps": ("angles", "2", (), 2),
    "simulation.workers": ("angles", "2", (), 2),
    "simulation.u_limit": ("angles", "[30, 10]", (), [30.0, 10.0]),
    "simulation.plant": ("angles", "{m2 = 25.0}", (), {"m2": 25.0}),
    "simulation.x0_mean": ("angles", "[0.01, 0, 0, 0]", (), [0.01, 0, 0, 0]),
    "simulation.Sigma0": ("angles", "[1, 1, 1, 1]", (), _diag(1, 1, 1, 1)),
    "simulation.Xi": ("angles", "[0, 0, 1, 1]", (), _diag(0, 0, 1, 1)),
    "simulation.Theta": ("angles", "[4e-4, 4e-4]", (), _diag(4e-4, 4e-4)),
    "simulation.engine": ("angles", "numpy", (), "numpy"),
    "simulation.max_diverged_fraction": ("angles", "0.1", (), 0.1),
    "budget.max_memory_gib": ("angles", "4", (), 4.0),
    "budget.max_seconds": ("angles", "60", (), 60.0),
}


def test_overrides_cover_every_key():
    assert set(OVERRIDES) == {f"{s}.{k}" for s, keys in KEYS.items() for k in keys}


@pytest.mark.parametrize("dotted", sorted(OVERRIDES))
def test_set_overrides_any_key(tmp_path, dotted):
    base, value, extra, expected = OVERRIDES[dotted]
    path = write(tmp_path, BASES[base]())
    result = invoke(path, *extra, f"{dotted}={value}")
    cfg = assert_ok(result)
    section, key = dotted.split(".")
    assert tomllib.loads(result.stdout)[section][key] == expected
    assert parse_config_text(cfg.to_toml()) == cfg


def test_set_model_parameters_and_nested_keys():
    cfg = assert_ok(invoke(ANGLES, "model.m2=30", "simulation.plant.m2=25.0", "simulation.plant.viscous=[0.1, 0.2]"))
    assert cfg.model.params["m2"] == 30.0
    assert cfg.simulation.plant == {"m2": 25.0, "viscous": [0.1, 0.2]}
    cfg = load_config(ANGLES, ["model.m2=30", "simulation.plant.m2=25.0"])
    assert cfg.simulation_plant().plant.params.m2 == 25.0
    assert cfg.design_model().plant.params.m2 == 30.0


def test_set_is_repeatable_and_the_last_wins():
    cfg = assert_ok(invoke(ANGLES, "simulation.seed=1", "design.method=emulated", "simulation.seed=2"))
    assert cfg.simulation.seed == 2 and cfg.design.method == "emulated"


def test_set_can_add_a_missing_section(tmp_path):
    path = write(tmp_path, apply(_read(ANGLES), {"design": DEL}))
    cfg = assert_ok(invoke(path, "design.method=discrete"))
    assert cfg.design.method == "discrete"


def test_set_user_model_kind_is_a_bare_word():
    assert parse_override("model.kind=my_pkg.models:factory") == (["model", "kind"], "my_pkg.models:factory")


@pytest.mark.parametrize(
    "text, path, value",
    [
        ("design.method=discrete", ["design", "method"], "discrete"),
        ("design.method = 'discrete'", ["design", "method"], "discrete"),
        ('design.method="discrete"', ["design", "method"], "discrete"),
        ("simulation.runs=10", ["simulation", "runs"], 10),
        ("trajectory.sample_time=1e-2", ["trajectory", "sample_time"], 0.01),
        ("trajectory.x_max=[inf, 1]", ["trajectory", "x_max"], [math.inf, 1]),
        ("trajectory.terminal_constraint=true", ["trajectory", "terminal_constraint"], True),
        ("simulation.plant.m2=2", ["simulation", "plant", "m2"], 2),
        ("simulation.plant={m2 = 2}", ["simulation", "plant"], {"m2": 2}),
        ("noise.Theta=[[1, 0], [0, 1]]", ["noise", "Theta"], [[1, 0], [0, 1]]),
        ("a.b=x=y", None, None),  # '=' in a value: not a bare word, not TOML
    ],
)
def test_parse_override(text, path, value):
    if path is None:
        with pytest.raises(ConfigError):
            parse_override(text)
    else:
        assert parse_override(text) == (path, value)


@pytest.mark.parametrize(
    "override, expected",
    [
        ("noise.Theta", "error: --set noise.Theta: expected section.key=VALUE"),
        ("=1", "error: --set =1: expected section.key=VALUE"),
        ("Theta=[1, 1]", "error: --set Theta=[1, 1]: expected a dotted key like noise.Theta, got 'Theta'"),
        ("noise..Theta=1", "error: --set noise..Theta=1: expected a dotted key like noise.Theta, got 'noise..Theta'"),
        ("noise.The ta=1", "error: --set noise.The ta=1: expected a dotted key like noise.Theta, got 'noise.The ta'"),
        ("noise.Theta=[1,", "error: --set noise.Theta=[1,: VALUE is not a TOML value ("),
        ("noise.Theta=", "error: --set noise.Theta=: VALUE is not a TOML value ("),
        ("noise.Theta=1 2", "error: --set noise.Theta=1 2: VALUE is not a TOML value ("),
        ("design.method='digital", "error: --set design.method='digital: VALUE is not a TOML value ("),
        ("noise.Theta=" + "9" * 5000, "error: --set noise.Theta=" + "9" * 5000 + ": VALUE is not a TOML value ("),
        ("noise.Theta.x=1", "error: --set noise.Theta.x=1: noise.Theta is not a table"),
    ],
)
def test_malformed_set(override, expected):
    assert_error(invoke(ANGLES, override), expected)


def test_set_errors_name_the_file_and_the_key():
    assert_error(
        invoke(ANGLES, "noise.Theta=[1e-4, -1e-3]"),
        f"error: {ANGLES}: noise.Theta (from --set): must be positive definite (smallest eigenvalue -0.001)",
    )
    assert_error(
        invoke(ANGLES, "noise.Thet=[1, 1]"),
        f"error: {ANGLES}: noise.Thet (from --set): unknown key 'Thet' (did you mean 'Theta'?)",
    )
    assert_error(
        invoke(ANGLES, "noisy.Theta=[1, 1]"),
        f"error: {ANGLES}: noisy (from --set): unknown key 'noisy' (did you mean 'noise'?)",
    )
    assert_error(
        invoke(ANGLES, "design.method=digitl"),
        f"error: {ANGLES}: design.method (from --set): expected one of 'digital', 'discrete', 'emulated', "
        "got 'digitl' (did you mean 'digital'?)",
    )
    assert_error(
        invoke(ANGLES, "simulation.seed=3", "noise.Xi=[1, 1, 1, -1]"),
        f"error: {ANGLES}: noise.Xi (from --set): must be positive semi-definite (smallest eigenvalue -1)",
    )


def test_an_error_in_the_file_is_not_blamed_on_set(tmp_path):
    path = write(tmp_path, apply(_read(ANGLES), {"noise.Xi": [1, 1, 1, -1]}))
    assert_error(
        invoke(path, "simulation.seed=3", "noise.Theta=[1, 1]"),
        f"error: {path}: noise.Xi: must be positive semi-definite (smallest eigenvalue -1)",
    )


# -- the file itself --------------------------------------------------------------------------


def test_missing_file(tmp_path):
    path = tmp_path / "nope.toml"
    assert_error(invoke(path), f"error: {path}: config file not found")


def test_directory(tmp_path):
    assert_error(invoke(tmp_path), f"error: {tmp_path}: is a directory, expected a TOML config file")


def test_not_utf8(tmp_path):
    path = write(tmp_path, b"[model]\nkind = \"two_link\"\n# caf\xe9\n")
    assert_error(invoke(path), f"error: {path}: not UTF-8 text (invalid continuation byte at byte 31)")


def test_a_utf8_byte_order_mark_is_accepted(tmp_path):
    """Windows editors save UTF-8 with a byte order mark; it is not part of the TOML."""
    plain = invoke(LTI_EXAMPLE)
    path = write(tmp_path, b"\xef\xbb\xbf" + LTI_EXAMPLE.read_bytes())
    with_bom = invoke(path)
    assert with_bom.exit_code == 0, with_bom.output
    assert with_bom.stdout == plain.stdout
    assert load_config(path) == load_config(LTI_EXAMPLE)


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root reads any file")
def test_unreadable_file(tmp_path):
    path = write(tmp_path, ANGLES.read_text())
    path.chmod(0)
    try:
        assert_error(invoke(path), f"error: {path}: cannot read: Permission denied")
    finally:
        path.chmod(0o644)


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("[model\nkind = 'lti'\n", "line 1"),
        ("[model]\nkind = \n", "line 2"),
        ("[model]\nkind = 'a'\nkind = 'b'\n", "line 3"),
        ("[noise]\nTheta = [1, 2\n", "Unclosed array"),
        ("x = 1\n[x]\n", "line 2"),
        ("[trajectory]\nsegments = " + "1" * 5000 + "\n", "4300 digits"),  # tomllib's ValueError
    ],
    ids=["unclosed-header", "missing-value", "duplicate-key", "unclosed-array", "redefined", "huge-integer"],
)
def test_invalid_toml(tmp_path, text, fragment):
    path = write(tmp_path, text)
    assert_error(invoke(path), f"error: {path}: not valid TOML: ", fragment)


def test_parse_config_text_errors_are_config_errors():
    with pytest.raises(ConfigError, match="artifact: not valid TOML"):
        parse_config_text("[model", source="artifact")
    with pytest.raises(ConfigError, match="artifact: not valid TOML"):
        parse_config_text("a = " + "7" * 5000, source="artifact")


# -- every check, as a mutation of a shipped config ----------------------------------------------

# (id, base, changes, error key, fragments after "error: <file>: <key>: ")
CASES: list[tuple[str, str, dict[str, Any], str, tuple[str, ...]]] = [
    # unknown sections and keys name the nearest known one
    ("unknown-section", "angles", {"noisee": {"Theta": [1, 1]}}, "noisee",
     ("unknown key 'noisee' (did you mean 'noise'?)",)),
    ("unknown-section-far", "angles", {"zzz": {"a": 1}}, "zzz",
     ("unknown key 'zzz' (known: model, output, trajectory, noise, cost, linearize, design, analysis, simulation, budget)",)),
    ("unknown-section-scalar", "angles", {"seed": 1}, "seed", ("unknown key 'seed'",)),
    ("unknown-key-noise", "angles", {"noise.Thta": [1, 1]}, "noise.Thta", ("unknown key 'Thta' (did you mean 'Theta'?)",)),
    ("unknown-key-trajectory", "angles", {"trajectory.segmnets": 20}, "trajectory.segmnets",
     ("unknown key 'segmnets' (did you mean 'segments'?)",)),
    ("unknown-key-cost", "angles", {"cost.R": [1, 1]}, "cost.R", ("unknown key 'R' (did you mean 'R0'?)",)),
    ("unknown-key-design", "angles", {"design.methd": "digital"}, "design.methd",
     ("unknown key 'methd' (did you mean 'method'?)",)),
    ("unknown-key-simulation", "angles", {"simulation.run": 10}, "simulation.run",
     ("unknown key 'run' (did you mean 'runs'?)",)),
    ("unknown-key-output", "angles", {"output.measure": ["theta1"]}, "output.measure",
     ("unknown key 'measure' (did you mean 'measured'?)",)),
    ("unknown-subtable", "angles", {"noise.extra": {"a": 1}}, "noise.extra", ("unknown key 'extra'",)),
    ("unknown-model-param", "angles", {"model.m22": 1.0}, "model.m22", ("unknown key 'm22' (did you mean 'm2'?)",)),
    ("unknown-model-param-far", "angles", {"model.zzz": 1.0}, "model.zzz", ("unknown key 'zzz' (known: I1_joint, I2,",)),
    ("unknown-lti-param", "lti", {"model.D": [[1]]}, "model.D", ("unknown key 'D' (known: A, B, C, input_names, input_units, output_names, output_units, state_names, state_units)",)),
    ("two-link-param-on-lti", "lti", {"model.m2": 1.0}, "model.m2", ("unknown key 'm2'",)),
    ("plant-unknown-key", "angles", {"simulation.plant": {"m22": 1.0}}, "simulation.plant.m22",
     ("unknown key 'm22' (did you mean 'm2'?)",)),
    # sections of the wrong type
    ("section-not-table", "angles", {"noise": 1}, "noise", ("expected a table [noise], got 1",)),
    ("model-not-table", "angles", {"model": "two_link"}, "model", ("expected a table [model], got string 'two_link'",)),
    ("output-not-table", "angles", {"output": ["theta1"]}, "output", ("expected a table [output], got array",)),
    ("design-not-table", "angles", {"design": "digital"}, "design", ("expected a table [design], got string 'digital'",)),
    ("simulation-not-table", "angles", {"simulation": True}, "simulation",
     ("expected a table [simulation], got boolean true",)),
    # strings from their choices
    ("method-choice", "angles", {"design.method": "digitl"}, "design.method",
     ("expected one of 'digital', 'discrete', 'emulated', got 'digitl' (did you mean 'digital'?)",)),
    ("objective-choice", "angles", {"trajectory.objective": "fast"}, "trajectory.objective",
     ("expected one of 'time', 'quadratic', 'hold', got 'fast'",)),
    ("objective-case", "angles", {"trajectory.objective": "Time"}, "trajectory.objective",
     ("got 'Time' (did you mean 'time'?)",)),
    # integers are integers, with lower bounds
    ("segments-float", "angles", {"trajectory.segments": 20.0}, "trajectory.segments", ("expected an integer, got 20.0",)),
    ("segments-zero", "angles", {"trajectory.segments": 0}, "trajectory.segments", ("must be at least 1, got 0",)),
    ("segments-negative", "angles", {"trajectory.segments": -3}, "trajectory.segments", ("must be at least 1, got -3",)),
    ("substeps-zero", "angles", {"trajectory.substeps": 0}, "trajectory.substeps", ("must be at least 1, got 0",)),
    ("max-segments-zero", "time_sample", {"trajectory.max_segments": 0}, "trajectory.max_segments",
     ("must be at least 1, got 0",)),
    ("starts-zero", "angles", {"trajectory.starts": 0}, "trajectory.starts", ("must be at least 1, got 0",)),
    ("runs-zero", "angles", {"simulation.runs": 0}, "simulation.runs", ("must be at least 1, got 0",)),
    ("seed-negative", "angles", {"simulation.seed": -1}, "simulation.seed", ("must be at least 0, got -1",)),
    ("store-runs-negative", "angles", {"simulation.store_runs": -1}, "simulation.store_runs",
     ("must be at least 0, got -1",)),
    ("chunk-size-zero", "angles", {"simulation.chunk_size": 0}, "simulation.chunk_size", ("must be at least 1, got 0",)),
    ("noise-substeps-zero", "angles", {"simulation.noise_substeps": 0}, "simulation.noise_substeps",
     ("must be at least 1, got 0",)),
    ("runs-beyond-64-bit", "angles", {"simulation.runs": 2**64}, "simulation.runs",
     ("must be a 64-bit integer, got an integer of 65 bits",)),
    ("seed-huge", "angles", {"simulation.seed": 10**400}, "simulation.seed",
     ("must be a 64-bit integer, got an integer of 1329 bits",)),
    # times positive and finite
    ("sample-time-zero", "time_sample", {"trajectory.sample_time": 0.0}, "trajectory.sample_time",
     ("must be positive, got 0.0",)),
    ("sample-time-negative", "time_sample", {"trajectory.sample_time": -0.05}, "trajectory.sample_time",
     ("must be positive, got -0.05",)),
    ("sample-time-int-zero", "time_sample", {"trajectory.sample_time": 0}, "trajectory.sample_time",
     ("must be positive, got 0",)),
    ("sample-time-inf", "time_sample", {"trajectory.sample_time": math.inf}, "trajectory.sample_time",
     ("must be finite, got inf",)),
    ("sample-time-nan", "time_sample", {"trajectory.sample_time": math.nan}, "trajectory.sample_time",
     ("must be finite, got nan",)),
    ("final-time-zero", "quad", {"trajectory.final_time": 0.0}, "trajectory.final_time", ("must be positive, got 0.0",)),
    ("final-time-negative", "quad", {"trajectory.final_time": -1.0}, "trajectory.final_time",
     ("must be positive, got -1.0",)),
    ("final-time-inf", "quad", {"trajectory.final_time": -math.inf}, "trajectory.final_time",
     ("must be finite, got -inf",)),
    ("final-time-huge-int", "quad", {"trajectory.final_time": 10**400}, "trajectory.final_time",
     ("must be finite, got an integer of 1329 bits",)),
    ("final-time-not-multiple", "quad_sample", {"trajectory.sample_time": 0.3}, "trajectory.sample_time",
     ("final_time 1.0 is not a whole number of sample times 0.3 (ratio 3.33333)",)),
    ("final-time-below-sample-time", "quad_sample", {"trajectory.sample_time": 2.0}, "trajectory.sample_time",
     ("not a whole number of sample times 2.0 (ratio 0.5)",)),
    ("sample-time-tiny", "quad_sample", {"trajectory.sample_time": 1e-320}, "trajectory.sample_time",
     ("not a whole number of sample times", "(ratio inf)")),
    # segments / sample_time
    ("segments-and-sample-time", "angles", {"trajectory.sample_time": 0.05}, "trajectory.segments",
     ("objective = 'time' needs exactly one of segments or sample_time, both are set",)),
    ("neither-segments-nor-sample-time", "angles", {"trajectory.segments": DEL}, "trajectory.segments",
     ("objective = 'time' needs exactly one of segments or sample_time, neither is set",)),
    ("quad-segments-and-sample-time", "quad", {"trajectory.sample_time": 0.05}, "trajectory.segments",
     ("objective = 'quadratic' needs exactly one of segments or sample_time, both are set",)),
    ("quad-neither", "quad", {"trajectory.segments": DEL}, "trajectory.segments",
     ("objective = 'quadratic' needs exactly one of segments or sample_time, neither is set",)),
    # objective-specific keys
    ("time-without-x-final", "angles", {"trajectory.x_final": DEL}, "trajectory.x_final",
     ("missing (required by objective = 'time')",)),
    ("time-with-final-time", "angles", {"trajectory.final_time": 1.0}, "trajectory.final_time",
     ("not used by objective = 'time'",)),
    ("time-with-Qx", "angles", {"trajectory.Qx": [1, 1, 1, 1]}, "trajectory.Qx", ("only used by objective = 'quadratic'",)),
    ("time-with-u-ref", "angles", {"trajectory.u_ref": [0, 0]}, "trajectory.u_ref", ("only used by objective = 'quadratic'",)),
    ("quad-without-final-time", "quad", {"trajectory.final_time": DEL}, "trajectory.final_time",
     ("missing (required by objective = 'quadratic', unless segments and sample_time are both given)",)),
    ("terminal-constraint-without-x-final", "quad", {"trajectory.x_final": DEL, "trajectory.terminal_constraint": True},
     "trajectory.x_final", ("missing (required by terminal_constraint = true)",)),
    # required keys
    ("missing-x-initial", "angles", {"trajectory.x_initial": DEL}, "trajectory.x_initial",
     ("missing (required: initial state x(t_0))",)),
    ("missing-u-max", "angles", {"trajectory.u_max": DEL}, "trajectory.u_max", ("missing (required: input bounds",)),
    ("missing-Sigma0", "angles", {"noise.Sigma0": DEL}, "noise.Sigma0", ("missing (required: covariance",)),
    ("missing-Theta", "angles", {"noise.Theta": DEL}, "noise.Theta", ("missing (required:",)),
    ("missing-R0", "angles", {"cost.R0": DEL}, "cost.R0", ("missing (required:",)),
    ("x0-mean-without-trajectory", "angles", {"trajectory": DEL, "noise.x0_mean": DEL}, "noise.x0_mean",
     ("missing (needed when there is no [trajectory] to take x_initial from)",)),
    # vectors: shapes, values
    ("x-final-short", "angles", {"trajectory.x_final": [2.5, 0.0, 0.0]}, "trajectory.x_final",
     ("expected an array of 4 numbers, got array of shape 3",)),
    ("x-final-nested", "angles", {"trajectory.x_final": [[2.5, 0.0], [0.0, 0.0]]}, "trajectory.x_final",
     ("expected an array of 4 numbers, got array of shape 2x2",)),
    ("x-initial-long", "lti", {"trajectory.x_initial": [0.0, 0.0, 0.0]}, "trajectory.x_initial",
     ("expected an array of 2 numbers, got array of shape 3",)),
    ("x-initial-strings", "angles", {"trajectory.x_initial": ["0", "0", "0", "0"]}, "trajectory.x_initial",
     ("expected an array of 4 numbers, got array of shape 4",)),
    ("x-initial-bools", "angles", {"trajectory.x_initial": [True, False, False, False]}, "trajectory.x_initial",
     ("expected an array of 4 numbers, got",)),
    ("x-initial-inf", "angles", {"trajectory.x_initial": [math.inf, 0, 0, 0]}, "trajectory.x_initial",
     ("entry 0 must be finite, got inf",)),
    ("x-final-nan", "angles", {"trajectory.x_final": [2.5, 0, math.nan, 0]}, "trajectory.x_final",
     ("entry 2 must be finite, got nan",)),
    ("x-initial-huge-int", "angles", {"trajectory.x_initial": [10**400, 0, 0, 0]}, "trajectory.x_initial",
     ("expected an array of 4 numbers, got array of 4 entries",)),
    ("x-min-nan", "angles", {"trajectory.x_min": [math.nan, -1, -1, -1]}, "trajectory.x_min",
     ("entry 0 must be finite, got nan",)),
    ("x-min-above-x-max", "angles", {"trajectory.x_min": [-1, 2, -1, -1], "trajectory.x_max": [1, 1, 1, 1]},
     "trajectory.x_min", ("entry 1 (2.0) is above x_max (1.0)",)),
    ("x-initial-outside-bounds", "angles", {"trajectory.x_min": [-1, 0.5, -1, -1]}, "trajectory.x_initial",
     ("entry 1 (0.0) violates the state bounds x_min/x_max ([0.5, inf])",)),
    ("u-max-zero", "angles", {"trajectory.u_max": [25.0, 0.0]}, "trajectory.u_max",
     ("every entry must be positive, entry 1 is 0.0",)),
    ("u-max-negative", "angles", {"trajectory.u_max": [-25.0, 9.0]}, "trajectory.u_max",
     ("every entry must be positive, entry 0 is -25.0",)),
    ("u-max-short", "angles", {"trajectory.u_max": [25.0]}, "trajectory.u_max",
     ("expected an array of 2 numbers, got array of shape 1",)),
    ("u-max-scalar", "lti", {"trajectory.u_max": 1.0}, "trajectory.u_max", ("expected an array of 1 numbers, got 1.0",)),
    ("u-limit-zero", "angles", {"simulation.u_limit": [0, 9]}, "simulation.u_limit",
     ("every entry must be positive, entry 0 is 0",)),
    ("x0-mean-long", "angles", {"noise.x0_mean": [0, 0, 0, 0, 0]}, "noise.x0_mean",
     ("expected an array of 4 numbers, got array of shape 5",)),
    # matrices: shapes, symmetry, definiteness, finiteness
    ("Q0-wrong-shape", "angles", {"cost.Q0": [[1, 0], [0, 1]]}, "cost.Q0",
     ("expected a 4x4 matrix (nested arrays) or a flat array of 4 numbers (its diagonal), got array of shape 2x2",)),
    ("Q0-rectangular", "angles", {"cost.Q0": [[1, 0, 0, 0], [0, 1, 0, 0]]}, "cost.Q0", ("got array of shape 2x4",)),
    ("Sigma0-diagonal-short", "angles", {"noise.Sigma0": [0.01, 0.01, 0.09]}, "noise.Sigma0",
     ("or a flat array of 4 numbers (its diagonal), got array of shape 3",)),
    ("R0-diagonal-long", "angles", {"cost.R0": [0.1, 0.1, 0.1]}, "cost.R0",
     ("expected a 2x2 matrix (nested arrays) or a flat array of 2 numbers (its diagonal), got array of shape 3",)),
    ("R0-ragged", "angles", {"cost.R0": [[0.1, 0.0], [0.1]]}, "cost.R0", ("got array of 2 entries",)),
    ("R0-3d", "angles", {"cost.R0": [[[0.1, 0.0], [0.0, 0.1]]]}, "cost.R0", ("got array of shape 1x2x2",)),
    ("R0-scalar", "lti", {"cost.R0": 0.1}, "cost.R0", ("expected a 1x1 matrix", "got 0.1")),
    ("R0-empty", "angles", {"cost.R0": []}, "cost.R0", ("got array of shape 0",)),
    ("Theta-p-from-measured", "full", {"noise.Theta": [1e-4, 1e-4]}, "noise.Theta",
     ("expected a 4x4 matrix", "got array of shape 2")),
    ("Theta-p-from-C", "c_output", {"noise.Theta": [1e-4, 1e-4, 1e-4]}, "noise.Theta",
     ("expected a 2x2 matrix", "got array of shape 3")),
    ("Sigma0-asymmetric", "angles",
     {"noise.Sigma0": [[1, 0.5, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}, "noise.Sigma0",
     ("must be symmetric, but entry [0, 1] is 0.5 and [1, 0] is 0",)),
    ("Q0-asymmetric-tiny", "angles",
     {"cost.Q0": [[1, 1e-9, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}, "cost.Q0",
     ("must be symmetric, but entry [0, 1] is 1e-09 and [1, 0] is 0",)),
    ("R0-asymmetric", "angles", {"cost.R0": [[1, 2], [3, 4]]}, "cost.R0",
     ("must be symmetric, but entry [0, 1] is 2 and [1, 0] is 3",)),
    ("Sigma0-not-psd", "angles", {"noise.Sigma0": [-0.001, 0.01, 0.09, 0.09]}, "noise.Sigma0",
     ("must be positive semi-definite (smallest eigenvalue -0.001)",)),
    ("Xi-not-psd", "angles", {"noise.Xi": [0.235, 0.563, 3.2, -0.001]}, "noise.Xi",
     ("must be positive semi-definite (smallest eigenvalue -0.001)",)),
    ("Q0-indefinite", "angles",
     {"cost.Q0": [[1, 2, 0, 0], [2, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}, "cost.Q0",
     ("must be positive semi-definite (smallest eigenvalue -1)",)),
    ("F0-not-psd", "angles", {"cost.F0": [100, 10, -1, 1]}, "cost.F0",
     ("must be positive semi-definite (smallest eigenvalue -1)",)),
    ("R0-not-pd", "angles", {"cost.R0": [0.1, -0.001]}, "cost.R0", ("must be positive definite (smallest eigenvalue -0.001)",)),
    ("R0-singular", "angles", {"cost.R0": [0.1, 0.0]}, "cost.R0", ("must be positive definite (smallest eigenvalue 0)",)),
    ("R0-indefinite", "angles", {"cost.R0": [[1, 2], [2, 1]]}, "cost.R0",
     ("must be positive definite (smallest eigenvalue -1)",)),
    ("Theta-not-pd", "angles", {"noise.Theta": [1e-4, -1e-3]}, "noise.Theta",
     ("must be positive definite (smallest eigenvalue -0.001)",)),
    ("Theta-singular", "full", {"noise.Theta": [1e-4, 1e-4, 0.0, 9e-2]}, "noise.Theta",
     ("must be positive definite (smallest eigenvalue 0)",)),
    ("Qx-not-psd", "quad", {"trajectory.Qx": [1, -1, 1, 1]}, "trajectory.Qx",
     ("must be positive semi-definite (smallest eigenvalue -1)",)),
    ("Ru-asymmetric", "quad", {"trajectory.Ru": [[1, 0], [1, 1]]}, "trajectory.Ru", ("must be symmetric",)),
    ("Fx-wrong-shape", "quad", {"trajectory.Fx": [1, 1]}, "trajectory.Fx", ("got array of shape 2",)),
    ("Q0-nan", "angles", {"cost.Q0": [10.0, math.nan, 0.1, 0.1]}, "cost.Q0",
     ("every entry must be finite, entry [1, 1] is nan",)),
    ("Xi-inf", "angles", {"noise.Xi": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, math.inf], [0, 0, math.inf, 1]]},
     "noise.Xi", ("every entry must be finite, entry [2, 3] is inf",)),
    ("R0-huge-int", "angles", {"cost.R0": [[10**400, 0], [0, 1]]}, "cost.R0", ("expected a 2x2 matrix",)),
    # output
    ("measured-unknown-state", "angles", {"output.measured": ["theta1", "Theta2"]}, "output.measured",
     ("unknown state 'Theta2' (did you mean 'theta2'?); the states are theta1, theta2, dtheta1, dtheta2",)),
    ("measured-unknown-state-lti", "lti", {"output.measured": ["position"]}, "output.measured",
     ("unknown state 'position'; the states are x1, x2",)),
    ("measured-twice", "angles", {"output.measured": ["theta1", "theta1"]}, "output.measured",
     ("lists a state twice: ['theta1', 'theta1']",)),
    ("measured-empty", "angles", {"output.measured": []}, "output.measured",
     ("expected a non-empty array of state names, got array of shape 0",)),
    ("measured-string", "angles", {"output.measured": "theta1"}, "output.measured",
     ("expected a non-empty array of state names, got string 'theta1'",)),
    ("measured-numbers", "angles", {"output.measured": [0, 1]}, "output.measured",
     ("expected a non-empty array of state names, got array of shape 2",)),
    ("measured-and-C", "angles", {"output.C": [[1, 0, 0, 0]]}, "output.measured", ("give either measured or C, not both",)),
    ("C-flat", "c_output", {"output.C": [1, 0, 0, 0]}, "output.C",
     ("expected a px4 matrix (nested arrays), got array of shape 4",)),
    ("C-wrong-columns", "c_output", {"output.C": [[1, 0, 0], [0, 1, 0]]}, "output.C",
     ("expected a 2x4 matrix (nested arrays), got array of shape 2x3",)),
    ("C-nan", "c_output", {"output.C": [[1, 0, 0, math.nan]]}, "output.C",
     ("every entry must be finite, entry [0, 3] is nan",)),
    # model kind
    ("kind-unknown", "angles", {"model.kind": "two_links"}, "model.kind",
     ("unknown model kind 'two_links': expected one of two_link, lti, urdf or 'package.module:factory' "
      "(did you mean 'two_link'?)",)),
    ("kind-no-attr", "angles", {"model.kind": "mymodule:"}, "model.kind", ("unknown model kind 'mymodule:'",)),
    ("kind-no-module", "angles", {"model.kind": ":factory"}, "model.kind", ("unknown model kind ':factory'",)),
    ("kind-not-importable", "angles", {"model.kind": "no_such_module_dlqg_xyz:factory"}, "model.kind",
     ("cannot import module 'no_such_module_dlqg_xyz' for 'no_such_module_dlqg_xyz:factory'",)),
    ("kind-relative", "angles", {"model.kind": ".relative:factory"}, "model.kind",
     ("cannot import module '.relative' for '.relative:factory': TypeError:",)),
    ("kind-not-string", "angles", {"model.kind": 2}, "model.kind", ("expected a string, got 2",)),
    ("kind-missing-attribute", "angles", {"model.kind": "math:no_such_factory"}, "model.kind",
     ("module 'math' has no attribute 'no_such_factory'",)),
    ("kind-not-a-model", "lti", {"model": {"kind": "builtins:dict"}}, "model.kind",
     ("builtins:dict does not meet the model protocol: missing n, m, p",)),
    # model parameters
    ("m2-negative", "angles", {"model.m2": -21.0}, "model.m2", ("must be positive, got -21.0",)),
    ("m2-zero", "angles", {"model.m2": 0}, "model.m2", ("must be positive, got 0",)),
    ("l1-string", "angles", {"model.l1": "0.4"}, "model.l1", ("expected a number, got string '0.4'",)),
    ("l1-nan", "angles", {"model.l1": math.nan}, "model.l1", ("must be finite, got nan",)),
    ("l1-huge-int", "angles", {"model.l1": 10**400}, "model.l1", ("must be finite, got an integer of 1329 bits",)),
    ("m1-lc1-negative", "angles", {"model.m1_lc1": -1.0}, "model.m1_lc1", ("must be non-negative, got -1.0",)),
    ("coulomb-negative", "angles", {"model.coulomb": [0.0, -1.0]}, "model.coulomb",
     ("entries must be non-negative, got [0.0, -1.0]",)),
    ("viscous-short", "angles", {"model.viscous": [0.0]}, "model.viscous",
     ("expected an array of 2 numbers, got array of shape 1",)),
    ("lti-missing-B", "lti", {"model.B": DEL}, "model.B", ("missing (the lti model needs A and B)",)),
    ("lti-A-not-square", "lti", {"model.A": [[0.0, 1.0]]}, "model.A",
     ("expected a 1x1 matrix (nested arrays) or a flat array of 1 numbers (its diagonal), got array of shape 1x2",)),
    ("lti-A-scalar", "lti", {"model.A": 0.0}, "model.A", ("expected a square matrix (nested arrays), got 0.0",)),
    ("lti-B-rows", "lti", {"model.B": [[0.0], [1.0], [2.0]]}, "model.B",
     ("expected a 2xm matrix (nested arrays), got array of shape 3x1",)),
    ("lti-B-flat", "lti", {"model.B": [0.0, 1.0]}, "model.B", ("expected a 2xm matrix (nested arrays), got array of shape 2",)),
    ("lti-C-columns", "lti", {"model.C": [[1.0, 0.0, 0.0]]}, "model.C",
     ("expected a 1x2 matrix (nested arrays), got array of shape 1x3",)),
    ("lti-A-inf", "lti", {"model.A": [[0.0, math.inf], [0.0, 0.0]]}, "model.A",
     ("every entry must be finite, entry [0, 1] is inf",)),
    # simulation.plant
    ("plant-not-table", "angles", {"simulation.plant": 21.0}, "simulation.plant", ("expected a table, got 21.0",)),
    ("plant-negative-mass", "angles", {"simulation.plant": {"m2": -1.0}}, "simulation.plant.m2",
     ("must be positive, got -1.0",)),
    ("plant-changes-n", "lti", {"simulation.plant": {"A": [[0.0]], "B": [[1.0]]}}, "simulation.plant",
     ("changes the plant's dimensions to n=1, m=1, p=1 (the design model has n=2, m=1, p=2)",)),
    ("plant-changes-p", "lti", {"output": DEL, "noise.Theta": [1e-4, 1e-4], "simulation.plant": {"C": [[1.0, 0.0]]}},
     "simulation.plant", ("changes the plant's dimensions to n=2, m=1, p=1 (the design model has n=2, m=1, p=2)",)),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_check(tmp_path, case):
    _, base, changes, key, fragments = case
    path = write(tmp_path, apply(BASES[base](), changes))
    line = assert_error(invoke(path), f"error: {path}: {key}: ", *fragments)
    # the library raises the same message
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert line == f"error: {' '.join(str(info.value).split())}"


def test_case_ids_are_unique():
    ids = [c[0] for c in CASES]
    assert len(ids) == len(set(ids))


def _set_form(case):
    """The case as one --set on its base config, when it is one TOML value."""
    _, base, changes, key, fragments = case
    if len(changes) != 1:
        return None
    (dotted, value), = changes.items()
    if value is DEL or "." not in dotted or isinstance(value, dict):
        return None
    return base, dotted, value, key, fragments


SET_CASES = [(c[0], f) for c in CASES if (f := _set_form(c)) is not None]


@pytest.mark.parametrize("case", [f for _, f in SET_CASES], ids=[i for i, _ in SET_CASES])
def test_check_through_set(tmp_path, case):
    base, dotted, value, key, fragments = case
    path = write(tmp_path, BASES[base]())
    result = invoke(path, f"{dotted}={toml_value(value)}")
    assert_error(result, f"error: {path}: {set_attribution(key, dotted)}: ", *fragments)


def test_set_form_of_a_case_is_the_same_check():
    base, dotted, value, _, _ = _set_form(next(c for c in CASES if c[0] == "R0-not-pd"))
    with pytest.raises(ConfigError, match=r"cost.R0 \(from --set\): must be positive definite"):
        load_config(ANGLES, [f"{dotted}={toml_value(value)}"])


# -- wrong type for every key kind -------------------------------------------------------------


def _all_keys() -> list[tuple[str, str]]:
    rows = [(f"{s}.{k}", spec.kind) for s, keys in KEYS.items() for k, spec in keys.items()]
    return rows + [("model.l1", "float+"), ("model.coulomb", "vec:2"), ("model.gravity", "float")]


# wrong value -> what the error says it found
WRONG = {
    "string": ("x", "got string 'x'"),
    "bool": (True, "got boolean true"),
    "float": (1.5, "got 1.5"),
    "table": ({"a": 1}, "got table"),
    "strings": (["a"], "got array of 1 entries"),
    "datetime": (__import__("datetime").date(2024, 1, 2), "got date"),
}


def _wrong_cases():
    for dotted, kind in _all_keys():
        for name, (value, found) in WRONG.items():
            base = kind.split(":")[0]
            if name == "float" and base in ("float", "float+"):
                continue  # valid
            if name == "string" and base == "str":
                continue  # the right type: a bad choice is tested in CASES
            if name == "table" and base == "table":
                continue  # a table of the wrong keys: tested as plant-unknown-key
            if name == "strings" and base == "names":
                found = "unknown state 'a'"
            if name == "bool" and base == "bool":
                value, found = "yes", "got string 'yes'"
            if name == "strings" and dotted == "output.C":
                found = "got array of 1 entries"
            yield pytest.param(dotted, value, found, id=f"{dotted}-{name}")


@pytest.mark.parametrize("dotted, value, found", list(_wrong_cases()))
@pytest.mark.slow
def test_wrong_type(tmp_path, dotted, value, found):
    data = BASES["c_output" if dotted == "output.C" else "angles"]()
    path = write(tmp_path, apply(data, {dotted: value}))
    section = dotted.split(".")[0]
    key = dotted
    if dotted == "simulation.plant" and isinstance(value, dict):
        key = "simulation.plant.a"
    line = assert_error(invoke(path), f"error: {path}: {key}: ", found)
    if "unknown" not in found:
        assert f"{key}: expected " in line or f"{key}: must be " in line, line
    assert section in line


# -- user models --------------------------------------------------------------------------------


@pytest.fixture
def fresh_module(tmp_path):
    """Make modules with unique names in tmp_path; forget them afterwards."""
    names: list[str] = []

    def make(source: str | Path, stem: str = "user_model") -> str:
        name = f"{stem}_{uuid.uuid4().hex[:12]}"
        target = tmp_path / f"{name}.py"
        if isinstance(source, Path):
            shutil.copy(source, target)
        else:
            target.write_text(textwrap.dedent(source))
        names.append(name)
        importlib.invalidate_caches()
        return name

    yield make
    for name in names:
        sys.modules.pop(name, None)


def test_user_model_next_to_the_config(tmp_path, fresh_module):
    mod = fresh_module(TESTS / "example_user_model.py", "pendulum")
    assert importlib.util.find_spec(mod) is None  # only the config's directory has it
    path = write(tmp_path, PENDULUM_CONFIG.format(kind=f"{mod}:pendulum"))
    cfg = assert_ok(invoke(path), base_dir=tmp_path)
    assert cfg == load_config(path)
    assert (cfg.n, cfg.m, cfg.p) == (2, 1, 1)
    assert cfg.model.kind == f"{mod}:pendulum"
    assert cfg.model.params == {"mass": 2.0, "length": 0.5, "damping": 0.05}
    plant = load_config(path).design_model()
    assert plant.plant.mass == 2.0 and plant.plant.gravity == 9.81
    # f: dtheta = omega, domega = (-m g l sin(theta) - d omega + u) / (m l^2)
    x, u = np.array([0.3, -0.2]), np.array([1.5])
    expected = (-2.0 * 9.81 * 0.5 * np.sin(0.3) + 0.05 * 0.2 + 1.5) / (2.0 * 0.25)
    np.testing.assert_allclose(plant.f(x, u, 0.0), [-0.2, expected])
    A = plant.dfdx(x, u, 0.0)
    np.testing.assert_allclose(A, [[0.0, 1.0], [-9.81 / 0.5 * np.cos(0.3), -0.05 / 0.5]])
    np.testing.assert_allclose(plant.dfdu(x, u, 0.0), [[0.0], [1 / 0.5]])
    # batch shapes
    assert plant.f(np.zeros((7, 2)), np.zeros((7, 1)), 0.0).shape == (7, 2)
    assert plant.dfdx(np.zeros((7, 2)), np.zeros((7, 1)), 0.0).shape == (7, 2, 2)
    # round trip
    assert parse_config_text(cfg.to_toml(), base_dir=tmp_path) == cfg


def test_user_model_on_sys_path(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(TESTS))
    path = write(tmp_path, PENDULUM_CONFIG.format(kind="example_user_model:pendulum"))
    cfg = assert_ok(invoke(path), path)
    plant = cfg.design_model().plant
    # the user's object, behind the guard that reports its exceptions as the model's
    assert type(plant).__name__ == "GuardedModel" and type(plant.wrapped).__name__ == "DampedPendulum"
    assert plant.length == 0.5
    # the class itself is a factory too
    cfg = assert_ok(invoke(path, "model.kind=example_user_model:DampedPendulum"))
    assert cfg.design_model().plant.mass == 2.0


def test_user_model_simulation_plant(tmp_path, fresh_module):
    mod = fresh_module(TESTS / "example_user_model.py", "pendulum")
    path = write(tmp_path, PENDULUM_CONFIG.format(kind=f"{mod}:pendulum"))
    cfg = assert_ok(invoke(path, "simulation.plant.mass=2.5"), base_dir=tmp_path)
    cfg = load_config(path, ["simulation.plant.mass=2.5"])
    assert cfg.simulation.plant == {"mass": 2.5}
    assert cfg.simulation_plant().plant.mass == 2.5 and cfg.design_model().plant.mass == 2.0
    assert_error(
        invoke(path, "simulation.plant.mass=-1.0"),
        f"error: {path}: simulation.plant (from --set): factory '{mod}:pendulum' failed: mass must be positive, got -1.0",
    )
    assert_error(
        invoke(path, "simulation.plant.masss=1.0"),
        f"error: {path}: simulation.plant (from --set): factory '{mod}:pendulum' rejected its parameters: ",
        "unexpected keyword argument 'masss'",
    )


BAD_FACTORIES = """
import numpy as np
from dlqg_cli.models import PlantModel


class Good(PlantModel):
    n, m, p = 2, 1, 1
    state_names = ("a", "b")
    state_units = ("", "")
    input_names = ("u",)
    input_units = ("",)
    output_names = ("y",)
    output_units = ("",)

    def f(self, x, u, t):
        x, u = np.asarray(x), np.asarray(u)
        return np.stack(np.broadcast_arrays(x[..., 1], u[..., 0]), axis=-1)

    def g(self, x, t):
        return np.asarray(x)[..., :1]


class NoUnits:
    n, m, p = 2, 1, 1
    state_names = ("a", "b")
    input_names = ("u",)
    output_names = ("y",)
    input_units = ("",)
    output_units = ("",)
    def f(self, x, u, t): return x
    def g(self, x, t): return x[:1]
    def dfdx(self, x, u, t): return np.eye(2)
    def dfdu(self, x, u, t): return np.ones((2, 1))
    def dgdx(self, x, t): return np.ones((1, 2))


class WrongF(Good):
    def f(self, x, u, t):
        return np.zeros(np.shape(x)[:-1] + (3,))


class WrongNames(Good):
    state_names = ("a",)


class ZeroInputs(Good):
    m = 0


class FloatDims(Good):
    n = 2.0


class Broken(Good):
    def f(self, x, u, t):
        return np.asarray(x) @ np.ones((3, 3))  # a shape bug: ValueError


class StrUnits(Good):
    output_units = 5


def missing_attribute():
    return NoUnits()


def wrong_f():
    return WrongF()


def wrong_names():
    return WrongNames()


def zero_inputs():
    return ZeroInputs()


def float_dims():
    return FloatDims()


def broken():
    return Broken()


def str_units():
    return StrUnits()


def strict(*, gain):
    return Good()


def explodes(**params):
    raise RuntimeError("the model server is down")


def key_error(**params):
    return {}["missing"]


not_callable = 42
"""


@pytest.mark.parametrize(
    "factory, params, key, fragments",
    [
        ("nope", {}, "model.kind", ("module '{mod}' has no attribute 'nope'",)),
        ("missing_attribute", {}, "model.kind", ("{mod}:missing_attribute does not meet the model protocol: "
                                                 "missing state_units",)),
        ("wrong_f", {}, "model.kind", ("{mod}:wrong_f: f returned shape (3,), expected (2,)",)),
        ("wrong_names", {}, "model.kind", ("{mod}:wrong_names: state_names has 1 entries, expected 2",)),
        ("zero_inputs", {}, "model.kind", ("{mod}:zero_inputs: m must be a positive integer, got 0",)),
        ("float_dims", {}, "model.kind", ("{mod}:float_dims: n must be a positive integer, got 2.0",)),
        ("broken", {}, "model.kind", ("{mod}:broken: evaluating the model at x = 0, u = 0 failed: ValueError: ",)),
        ("str_units", {}, "model.kind", ("{mod}:str_units does not meet the model protocol: "
                                         "object of type 'int' has no len()",)),
        ("strict", {}, "model", ("factory '{mod}:strict' rejected its parameters: ", "missing 1 required keyword-only "
                                                                                   "argument: 'gain'")),
        ("strict", {"gain": 1.0, "gian": 2.0}, "model", ("rejected its parameters: ",
                                                         "unexpected keyword argument 'gian'")),
        ("explodes", {}, "model", ("factory '{mod}:explodes' failed: RuntimeError: the model server is down",)),
        ("key_error", {}, "model", ("factory '{mod}:key_error' failed: KeyError: 'missing'",)),
        ("not_callable", {}, "model", ("factory '{mod}:not_callable' rejected its parameters: ",
                                       "'int' object is not callable")),
    ],
)
def test_bad_factories(tmp_path, fresh_module, factory, params, key, fragments):
    mod = fresh_module(BAD_FACTORIES, "bad_factories")
    data = {"model": {"kind": f"{mod}:{factory}", **params}}
    path = write(tmp_path, data)
    assert_error(invoke(path), f"error: {path}: {key}: ", *(f.format(mod=mod) for f in fragments))


def test_good_factory_in_the_bad_module(tmp_path, fresh_module):
    mod = fresh_module(BAD_FACTORIES, "bad_factories")
    path = write(tmp_path, {"model": {"kind": f"{mod}:strict", "gain": 1.0}})
    cfg = assert_ok(invoke(path), base_dir=tmp_path)
    assert cfg.model.params == {"gain": 1.0} and (cfg.n, cfg.m, cfg.p) == (2, 1, 1)


@pytest.mark.parametrize(
    "params, fragments",
    [
        ({"masss": 1.0}, ("rejected its parameters: ", "unexpected keyword argument 'masss'")),
        ({"mass": -1.0}, ("failed: mass must be positive, got -1.0",)),
        ({"mass": 0}, ("failed: mass must be positive, got 0",)),
        ({"mass": "heavy"}, ("failed: mass must be a finite number, got 'heavy'",)),
        ({"length": math.nan}, ("failed: length must be a finite number, got nan",)),
        ({"damping": -0.1}, ("failed: damping must be non-negative, got -0.1",)),
    ],
)
def test_user_model_rejected_parameters(tmp_path, fresh_module, params, fragments):
    mod = fresh_module(TESTS / "example_user_model.py", "pendulum")
    path = write(tmp_path, {"model": {"kind": f"{mod}:pendulum", **params}})
    assert_error(invoke(path), f"error: {path}: model: factory '{mod}:pendulum' ", *fragments)


def test_user_module_that_does_not_import(tmp_path, fresh_module):
    mod = fresh_module("def f(:\n", "syntax_error")
    path = write(tmp_path, {"model": {"kind": f"{mod}:f"}})
    assert_error(invoke(path), f"error: {path}: model.kind: cannot import module '{mod}' for '{mod}:f': SyntaxError: ")
    mod = fresh_module("raise RuntimeError('no licence')\n", "raises")
    path = write(tmp_path, {"model": {"kind": f"{mod}:f"}})
    assert_error(
        invoke(path),
        f"error: {path}: model.kind: cannot import module '{mod}' for '{mod}:f': RuntimeError: no licence",
    )


def test_user_model_only_found_next_to_its_config(tmp_path, fresh_module):
    mod = fresh_module(TESTS / "example_user_model.py", "pendulum")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    path = write(elsewhere, PENDULUM_CONFIG.format(kind=f"{mod}:pendulum"))
    assert_error(invoke(path), f"error: {path}: model.kind: cannot import module '{mod}'", "No module named")
    assert str(tmp_path) not in sys.path and str(elsewhere) not in sys.path  # the loader cleaned up


def test_parse_config_without_base_dir_cannot_see_the_module(tmp_path, fresh_module):
    mod = fresh_module(TESTS / "example_user_model.py", "pendulum")
    data = tomllib.loads(PENDULUM_CONFIG.format(kind=f"{mod}:pendulum"))
    with pytest.raises(ConfigError, match="cannot import module"):
        parse_config(data, source="x.toml")
    assert parse_config(data, source="x.toml", base_dir=tmp_path).n == 2


def test_config_names_the_sections_a_stage_will_miss(tmp_path):
    # an empty file is valid (every key has a default but these) and every stage but linearize refuses it
    empty = tmp_path / "empty.toml"
    empty.write_text("")
    r = invoke(empty)
    assert r.exit_code == 0 and "[model]" in r.stdout, r.output
    assert r.stderr == (f"warning: {empty}: no [trajectory], [noise], [cost]: optimize, design and simulate "
                        "will refuse it (dlqg run needs every section)\n")
    data = tomllib.loads(LTI_EXAMPLE.read_text())
    del data["trajectory"]  # a config for design and simulate of a trajectory made elsewhere
    partial = tmp_path / "partial.toml"
    partial.write_text(tomli_w.dumps(data))
    r = invoke(partial)
    assert r.exit_code == 0 and r.stderr.startswith("warning: ") and "no [trajectory]: optimize will" in r.stderr
    assert invoke(LTI_EXAMPLE).stderr == ""  # a complete config: nothing to say

