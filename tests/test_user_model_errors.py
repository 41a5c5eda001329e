"""The model protocol misused: a user model that raises, returns NaN, the wrong shape, or casts to float.

Each is reported as the model's, in one line naming the model and the call
(exit 1 while running, exit 2 when the model is unusable at load), never as
a dlqg "internal error".
"""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import pytest
import numpy as np
from typer.testing import CliRunner

from dlqg_cli.cli import app

runner = CliRunner()

MODULE = textwrap.dedent('''
    import numpy as np
    from dlqg_cli.models import PlantModel

    FAIL_IN_SIMULATE = None  # an exception to raise from f for a batch of Monte-Carlo runs
    NAN_IN_SIMULATE = None  # for a batch of Monte-Carlo runs, f is NaN where |x1| exceeds this

    class Cart(PlantModel):
        """A unit mass pushed by a force; ``mode`` picks the defect."""

        n, m, p = 2, 1, 1
        state_names, state_units = ("x1", "x2"), ("m", "m/s")
        input_names, input_units = ("u1",), ("N",)
        output_names, output_units = ("x1",), ("m",)

        def __init__(self, mode="ok"):
            self.mode = mode
            if mode == "exit_in_factory":
                raise SystemExit(0)
            if mode == "shadow":
                self.g = 9.81  # an attribute named like the method

        def f(self, x, u, t):
            if self.mode == "cast":
                x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
            if self.mode == "nan":
                return np.full(np.broadcast_shapes(np.shape(x), np.shape(u)[:-1] + (2,)), np.nan)
            if self.mode == "scalar":
                return np.array([x[..., 1].sum(), u[..., 0].sum()])
            if self.mode == "raise_far" and np.any(np.abs(np.real(x[..., 0])) > 0.3):
                raise RuntimeError("lookup table ends at x1 = 0.3")
            if self.mode == "nan_far" or (NAN_IN_SIMULATE and np.ndim(x) >= 2 and np.shape(x)[0] >= 64):
                far = np.abs(np.real(x[..., 0])) > (0.3 if self.mode == "nan_far" else NAN_IN_SIMULATE)
                dx = np.stack(np.broadcast_arrays(x[..., 1], u[..., 0]), axis=-1)
                return np.where(far[..., None], np.nan, dx)
            if self.mode == "exit":
                raise SystemExit(0)
            if FAIL_IN_SIMULATE is not None and np.ndim(x) >= 2 and np.shape(x)[0] >= 64:
                raise FAIL_IN_SIMULATE
            dx = np.stack(np.broadcast_arrays(x[..., 1], u[..., 0]), axis=-1)
            return dx.tolist() if self.mode == "list" else dx

        def g(self, x, t):
            return np.asarray(x)[..., :1]

    def cart(**kw):
        return Cart(**kw)
''')

CONFIG = Path("configs/lti_double_integrator.toml").read_text().split("[output]", 1)[1]


@pytest.fixture
def user(tmp_path, monkeypatch):
    name = f"user_cart_{abs(hash(str(tmp_path))) % 10**8}"
    (tmp_path / f"{name}.py").write_text(MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))

    def config(mode: str) -> Path:
        path = tmp_path / f"{mode}.toml"
        path.write_text(f'[model]\nkind = "{name}:cart"\nmode = "{mode}"\n\n[output]' + CONFIG)
        return path

    yield config, name
    sys.modules.pop(name, None)


def _one_line(r, code: int, *needles: str) -> str:
    line = r.stderr.strip()
    assert r.exit_code == code, r.output
    assert len(line.splitlines()) == 1 and "Traceback" not in r.output and "internal error" not in line, r.output
    for needle in needles:
        assert needle in line, (needle, line)
    return line


def test_a_model_that_raises_is_reported_as_the_models(user, tmp_path):
    config, name = user
    r = runner.invoke(app, ["optimize", str(config("raise_far")), "-o", str(tmp_path / "t.h5")])
    _one_line(r, 1, f"the model {name}:cart raised in f(x, u, t)", "RuntimeError: lookup table ends at x1 = 0.3")
    assert not (tmp_path / "t.h5").exists()


def test_a_model_that_raises_in_simulate(user, tmp_path):
    config, name = user
    cfg = str(config("ok"))
    for args in (["optimize", cfg, "-o", str(tmp_path / "t.h5")],
                 ["linearize", cfg, str(tmp_path / "t.h5"), "-o", str(tmp_path / "l.h5")],
                 ["design", cfg, str(tmp_path / "l.h5"), "-o", str(tmp_path / "c.h5")]):
        assert runner.invoke(app, args).exit_code == 0
    for exc, needle in ((ZeroDivisionError("friction table is empty"), "ZeroDivisionError: friction table is empty"),
                        (SystemExit(0), "SystemExit: 0"),
                        (SystemExit("table missing"), "SystemExit: table missing")):
        sys.modules[name].FAIL_IN_SIMULATE = exc
        r = runner.invoke(app, ["simulate", cfg, str(tmp_path / "c.h5"), "-o", str(tmp_path / "s.h5"), "--runs", "64"])
        _one_line(r, 1, f"the model {name}:cart raised in f(x, u, t) (shape (64, 2)", needle)
        assert not (tmp_path / "s.h5").exists()
    # Ctrl-C inside the model is still Ctrl-C, not the model's error
    sys.modules[name].FAIL_IN_SIMULATE = KeyboardInterrupt()
    r = runner.invoke(app, ["simulate", cfg, str(tmp_path / "c.h5"), "-o", str(tmp_path / "s.h5"), "--runs", "64"])
    assert r.exit_code == 130 and r.stderr.strip() == "error: interrupted", r.output


def test_nan_from_a_model_on_the_nominal_path_names_the_model_and_the_state(user, tmp_path):
    config, name = user
    r = runner.invoke(app, ["optimize", str(config("nan_far")), "-o", str(tmp_path / "t.h5")])
    line = _one_line(r, 1, f"the model {name}:cart returned nan in f(x, u, t) at x = [", "expected finite numbers")
    assert "unreachable" not in line
    x1 = float(line.split("at x = [", 1)[1].split(",", 1)[0])
    assert abs(x1) > 0.3  # the state named is one where the model returns NaN
    assert not (tmp_path / "t.h5").exists()


def test_monte_carlo_runs_where_the_model_returns_nan_are_recorded_as_diverged(user, tmp_path):
    import h5py

    config, name = user
    cfg = str(config("ok"))
    for args in (["optimize", cfg, "-o", str(tmp_path / "t.h5")],
                 ["linearize", cfg, str(tmp_path / "t.h5"), "-o", str(tmp_path / "l.h5")],
                 ["design", cfg, str(tmp_path / "l.h5"), "-o", str(tmp_path / "c.h5")]):
        assert runner.invoke(app, args).exit_code == 0
    sys.modules[name].NAN_IN_SIMULATE = 1.04  # beyond the target x1 = 1 by a few noise standard deviations
    sim = ["simulate", cfg, str(tmp_path / "c.h5"), "-o", str(tmp_path / "s.h5"), "--runs", "128"]
    r = runner.invoke(app, sim + ["--set", "simulation.max_diverged_fraction=0.5"])
    assert r.exit_code == 0, r.output
    warned = [line for line in r.stderr.splitlines() if line.startswith("warning:")]
    assert len(warned) == 1, r.stderr
    assert "diverged (left the finite range): the statistics are over the other" in warned[0]
    assert f"the model {name}:cart returned nan in f(x, u, t) at x = [" in warned[0]
    with h5py.File(tmp_path / "s.h5") as f:
        gone, when = f["diverged/run"][()], f["diverged/t"][()]
        assert 0 < gone.size < 64 and f.attrs["diverged_runs"] == gone.size and f.attrs["runs"] == 128
        assert f["runs/cost"].shape == (128 - gone.size,) and np.all(when > 0)
    r = runner.invoke(app, ["report", str(tmp_path / "s.h5"), "-o", str(tmp_path / "report")])
    assert r.exit_code == 0, r.output
    assert f"| diverged runs (left out of the statistics) | {gone.size} of 128 |" in \
        (tmp_path / "report" / "summary.md").read_text()
    # beyond the allowed fraction (by default 1 %) the simulation fails, naming the model
    (tmp_path / "s.h5").unlink()
    r = runner.invoke(app, sim)
    _one_line(r, 1, "left the finite range", "more than simulation.max_diverged_fraction = 0.01",
              f"the model {name}:cart returned nan in f(x, u, t)")
    assert not (tmp_path / "s.h5").exists()


@pytest.mark.parametrize("mode", ["exit", "exit_in_factory"])
def test_a_model_that_calls_sys_exit_at_load_is_an_error(user, tmp_path, mode):
    config, name = user
    r = runner.invoke(app, ["optimize", str(config(mode)), "-o", str(tmp_path / "t.h5")])
    _one_line(r, 2, f"{name}:cart", "SystemExit: 0")
    assert not (tmp_path / "t.h5").exists()


@pytest.mark.parametrize("mode, needles", [
    ("cast", ("dfdx", "disagrees with central differences of f", "complex-step Jacobian is zero",
              "cast to float")),
    ("nan", ("f(x, u, t) returned [nan, nan]", "expected finite numbers")),
    ("scalar", ("f(x, u, t) is not vectorised", "expected (3, 2)")),
    ("shadow", ("g must be a method, but it is float 9.81", "shadow the method")),
    ("list", ("f(x, u, t) returned a list", "expected a numpy array of shape (2,)")),
])
def test_an_unusable_model_is_stopped_at_load(user, tmp_path, mode, needles):
    config, name = user
    r = runner.invoke(app, ["optimize", str(config(mode)), "-o", str(tmp_path / "t.h5")])
    _one_line(r, 2, "model.kind", f"{name}:cart", *needles)


def test_the_example_user_model_passes_the_load_check(monkeypatch):
    from dlqg_cli.models.registry import build_model

    monkeypatch.syspath_prepend(str(Path(__file__).parent))
    model = build_model("example_user_model:pendulum", {"mass": 1.0, "length": 0.5})
    assert model.wrapped.length == 0.5


def test_warnings_reach_stderr_as_one_line_each(tmp_path, monkeypatch):
    import warnings

    import numpy as np

    import dlqg_cli.pipeline as pipeline

    def noisy(cfg, output, **k):
        big = np.full((2, 2), 1e308)
        _ = big @ big  # numpy: "overflow encountered in matmul"
        warnings.warn("first line\nsecond line", UserWarning)
        raise pipeline.ConfigError("stop here")

    monkeypatch.setattr(pipeline, "optimize_file", noisy)
    r = runner.invoke(app, ["optimize", "configs/lti_double_integrator.toml", "-o", str(tmp_path / "t.h5")])
    lines = r.stderr.strip().splitlines()
    assert r.exit_code == 2 and lines[-1] == "error: stop here", r.stderr
    warned = lines[:-1]
    assert len(warned) == 2 and all(w.startswith("warning: ") for w in warned), r.stderr
    assert "RuntimeWarning: overflow encountered in matmul" in warned[0]
    assert "UserWarning: first line second line (test_user_model_errors.py:" in warned[1]
