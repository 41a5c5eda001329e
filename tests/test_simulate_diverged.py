"""Monte-Carlo runs that diverge: recorded, left out of every statistic, the others unchanged.

The plant is the oscillator of sim_reference.py, made to return NaN beyond a
threshold of x1 that a few of the runs cross. Each run is independent of the
others, so a run that stays finite must give the very same numbers as in the
simulation of the clean plant: that is the reference.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from numba import njit

from dlqg_cli.errors import NumericalError
from dlqg_cli.models import PlantModel
from dlqg_cli.models.compiled import F_SIG, kernels_of, lti_f
from dlqg_cli.simulate import simulate

from sim_reference import Oscillator

RUNS = 256


class NanBeyond(PlantModel):
    """The oscillator, with f NaN where x1 > c (the state has left the model's domain)."""

    def __init__(self, lti, c):
        self.lti, self.c = lti, c
        self.n, self.m, self.p = lti.n, lti.m, lti.p
        for a in ("state_names", "input_names", "output_names", "state_units", "input_units", "output_units"):
            setattr(self, a, getattr(lti, a))

    def f(self, x, u, t):
        out = self.lti.f(x, u, t)
        return np.where((np.real(x[..., 0]) > self.c)[..., None], np.nan, out)

    def g(self, x, t):
        return self.lti.g(x, t)

    def dfdx(self, x, u, t):
        return self.lti.dfdx(x, u, t)

    def dfdu(self, x, u, t):
        return self.lti.dfdu(x, u, t)

    def dgdx(self, x, t):
        return self.lti.dgdx(x, t)


@njit(F_SIG, nogil=True, _nrt=False)
def _nan_beyond_f(x, u, t, params, out):
    lti_f(x, u, t, params, out)  # reads A and B from the front of params; c is the last entry
    for r in range(x.shape[0]):
        if x[r, 0] > params[params.size - 1]:
            for i in range(out.shape[1]):
                out[r, i] = np.nan


class NanBeyondCompiled(NanBeyond):
    def compiled_kernels(self):
        k = kernels_of(self.lti)
        return replace(k, f=_nan_beyond_f, f_params=np.r_[k.f_params, self.c])


@pytest.fixture(scope="module")
def osc():
    o = Oscillator()
    clean = simulate(o.model, o.comp, o.unc, o.Q0, o.R0, o.F0, runs=RUNS, seed=3, store_runs=RUNS, engine="numpy")
    # a threshold that about 3 % of the runs cross at some node
    peak = clean.x[:, :, 0].max(axis=1)
    c = float(np.quantile(peak, 0.97))
    return o, clean, c, np.flatnonzero(peak > c)


def _run(o, plant, **kw):
    return simulate(plant, o.comp, o.unc, o.Q0, o.R0, o.F0, runs=RUNS, seed=3, store_runs=RUNS, **kw)


def test_nothing_diverges_nothing_is_recorded(osc):
    _, clean, _, _ = osc
    assert clean.diverged_runs.size == 0 and clean.cost.size == RUNS


@pytest.mark.slow
def test_diverged_runs_are_recorded_and_left_out_of_the_statistics(osc):
    o, clean, c, crossing = osc
    with pytest.warns(RuntimeWarning, match=r"runs \(runs .* diverged .* over the other"):
        res = _run(o, NanBeyond(o.model, c), engine="numpy", max_diverged_fraction=0.1)
    gone = res.diverged_runs
    # every run crossing c at a node diverges (RK4's stages may cross between nodes: a few more may)
    assert set(crossing) <= set(gone) and gone.size < 0.1 * RUNS
    assert np.all(np.isin(res.diverged_t, o.t))
    keep = np.setdiff1d(np.arange(RUNS), gone)
    assert res.runs == RUNS and res.cost.size == keep.size
    # the other runs are those of the clean plant, bit for bit
    np.testing.assert_array_equal(res.cost, clean.cost[keep])
    np.testing.assert_array_equal(res.final_error, clean.final_error[keep])
    np.testing.assert_array_equal(res.x, clean.x[keep])
    # and the statistics are theirs (summed in another order: round-off only)
    dx = clean.x[keep] - o.comp.x_nominal
    np.testing.assert_allclose(res.dx_node_mean, dx.mean(axis=0), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(res.dx_node_std, dx.std(axis=0), rtol=1e-9, atol=1e-15)
    ds = dx[:, ::o.s]
    np.testing.assert_allclose(res.dx_second_moment, np.einsum("rki,rkj->kij", ds, ds) / keep.size,
                               rtol=1e-12, atol=1e-15)
    assert res.mean_cost == pytest.approx(float(np.mean(clean.cost[keep])), rel=1e-15)
    assert res.cost_standard_error == pytest.approx(float(np.std(clean.cost[keep], ddof=1) / np.sqrt(keep.size)),
                                                    rel=1e-12)


@pytest.mark.slow
def test_the_compiled_engine_records_the_same_runs(osc):
    o, clean, c, _ = osc
    with pytest.warns(RuntimeWarning, match="diverged"):
        numpy_res = _run(o, NanBeyond(o.model, c), engine="numpy", max_diverged_fraction=0.1)
        compiled = _run(o, NanBeyondCompiled(o.model, c), engine="compiled", max_diverged_fraction=0.1)
    assert compiled.engine == "compiled"
    np.testing.assert_array_equal(compiled.diverged_runs, numpy_res.diverged_runs)
    np.testing.assert_array_equal(compiled.diverged_t, numpy_res.diverged_t)
    np.testing.assert_allclose(compiled.cost, numpy_res.cost, rtol=1e-10)  # the engines agree to round-off
    np.testing.assert_allclose(compiled.dx_node_mean, numpy_res.dx_node_mean, rtol=1e-9, atol=1e-14)


@pytest.mark.slow
@pytest.mark.parametrize("fraction", [0.0, 0.01])
def test_more_diverged_runs_than_allowed_is_an_error(osc, fraction):
    o, _, c, _ = osc
    with pytest.raises(NumericalError, match=r"run \d+ left the finite range before t = .* diverged "
                                             r"\(\d+ of 256 runs diverged, more than "
                                             rf"simulation.max_diverged_fraction = {fraction:g}\)"):
        _run(o, NanBeyond(o.model, c), engine="numpy", max_diverged_fraction=fraction)


@pytest.mark.parametrize("value", [-0.1, 1.0, 2.0, "0.1", True])
def test_the_fraction_must_be_in_zero_one(osc, value):
    from pathlib import Path

    from dlqg_cli.config import load_config
    from dlqg_cli.errors import ConfigError

    o, _, _, _ = osc
    with pytest.raises(ConfigError, match="simulation.max_diverged_fraction"):
        _run(o, o.model, engine="numpy", max_diverged_fraction=value)
    if not isinstance(value, (str, bool)):
        config = Path(__file__).resolve().parents[1] / "configs" / "lti_double_integrator.toml"
        with pytest.raises(ConfigError, match=r"simulation.max_diverged_fraction .*expected a number in \[0, 1\)"):
            load_config(config, [f"simulation.max_diverged_fraction={value}"])
