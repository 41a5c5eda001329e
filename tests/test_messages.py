"""Messages that misled: each says what is wrong in the user's terms."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from dlqg_cli.cli import app

runner = CliRunner()
LTI = "configs/lti_double_integrator.toml"


def test_a_1x1_matrix_that_is_not_positive_is_not_described_by_its_condition_number():
    from dlqg_cli.design import digital_regulator
    from dlqg_cli.errors import NumericalError

    def regulator_message(R: np.ndarray) -> str:
        """The regulator's error for a weight R on an input that moves nothing: Lambda_k = R at every k."""
        N, m = 5, R.shape[0]
        with pytest.raises(NumericalError) as err:
            digital_regulator(np.ones((N, 1, 1)), np.zeros((N, 1, m)), np.ones((N, 1, 1)), np.zeros((N, 1, m)),
                              np.broadcast_to(R, (N, m, m)), np.eye(1))
        return str(err.value)

    assert regulator_message(np.array([[-0.5]])) == "regulator: Lambda_k at k=4 is -0.5, not positive"
    msg = regulator_message(np.diag([2.0, -1e-3]))
    assert "not positive definite" in msg and "eigenvalues from -0.001 to 2" in msg


def test_model_C_together_with_output_measured_is_refused(tmp_path):
    cfg = tmp_path / "c.toml"
    text = open(LTI).read().replace("B = [[0.0],", "C = [[1.0, 0.0]]\nB = [[0.0],")
    cfg.write_text(text)
    r = runner.invoke(app, ["config", str(cfg)])
    assert r.exit_code == 2, r.output
    line = r.stderr.strip()
    assert "output.measured" in line and "model.C" in line and "not both" in line, line


def test_keys_that_only_steer_the_search_do_not_invalidate_later_artifacts(tmp_path):
    t, lin = tmp_path / "t.h5", tmp_path / "l.h5"
    assert runner.invoke(app, ["optimize", LTI, "-o", str(t)]).exit_code == 0
    steer = ["--set", "trajectory.starts=5", "--set", "trajectory.max_segments=50"]
    r = runner.invoke(app, ["linearize", LTI, str(t), "-o", str(lin), *steer])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["design", LTI, str(lin), "-o", str(tmp_path / "c.h5"), *steer])
    assert r.exit_code == 0, r.output
    # a key of the problem itself still does
    r = runner.invoke(app, ["linearize", LTI, str(t), "-o", str(lin), "--set", "trajectory.x_final=[2.0, 0.0]"])
    assert r.exit_code == 3 and "trajectory.x_final" in r.stderr, r.output


@pytest.mark.parametrize("raised, code, needle", [
    (np.linalg.LinAlgError("SVD did not converge"), 1, "error: numerical failure: LinAlgError: SVD did not converge"),
    (FloatingPointError("overflow in exp"), 1, "error: numerical failure: FloatingPointError: overflow in exp"),
    (MemoryError(), 1, "error: out of memory"),
    (ValueError("a bug"), 1, "error: internal error: ValueError: a bug"),  # a plain ValueError stays a bug
])
def test_numerical_library_failures_are_numerical_errors_not_internal_ones(tmp_path, monkeypatch, raised, code,
                                                                           needle):
    import dlqg_cli.pipeline as pipeline

    def fail(*a, **k):
        raise raised

    monkeypatch.setattr(pipeline, "optimize_file", fail)
    r = runner.invoke(app, ["optimize", LTI, "-o", str(tmp_path / "t.h5")])
    assert r.exit_code == code and r.stderr.strip().startswith(needle), r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_a_tiny_but_positive_weight_says_why_it_is_refused():
    r = runner.invoke(app, ["config", LTI, "--set", "cost.R0=[1e-300]"])
    assert r.exit_code == 2 and "smallest eigenvalue 1e-300, not above 1e-12" in r.stderr, r.stderr
