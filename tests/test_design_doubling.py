"""The design's step-doubling error estimate is conservative: never below the true error.

Truth: the same design on a 1280-substep Jacobian grid (its own error is
(80/1280)^4 = 1.5e-5 of the 80-substep one's, far below what is compared).
The IBM arm's bang-bang trajectory makes every interval time-varying.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dlqg_cli.config import load_config
from dlqg_cli.pipeline import design_file, linearize_file, optimize_file

pytestmark = pytest.mark.slow  # five linearize + design runs of the IBM arm
IBM = Path(__file__).resolve().parent.parent / "configs" / "ibm7535_angles.toml"
SUBSTEPS = (5, 10, 20, 80)
REFERENCE = 1280


@pytest.fixture(scope="module")
def designs(tmp_path_factory):
    d = tmp_path_factory.mktemp("doubling")
    traj, _ = optimize_file(load_config(IBM), d / "t.h5")
    out = {}
    for j in (*SUBSTEPS, REFERENCE):
        cfg = load_config(IBM, [f"linearize.substeps={j}"])
        lin = linearize_file(cfg, traj, d / f"l{j}.h5")
        out[j] = design_file(cfg, lin, d / f"c{j}.h5")[1]
    return out


def _relmax(a, b) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.mark.parametrize("j", SUBSTEPS)
def test_the_error_estimates_are_above_the_true_errors(designs, j):
    ref, dz = designs[REFERENCE], designs[j]
    true = {"expected_cost": abs(dz.expected_cost - ref.expected_cost) / abs(ref.expected_cost),
            "L": _relmax(dz.L, ref.L), "H": _relmax(dz.H, ref.H)}
    for what, err in true.items():
        est = dz.uncertainty[what]
        # above the truth (conservative), and not vacuous: measured 1.5-2.5 times it
        assert err <= est <= 4 * err, (j, what, est, err)
