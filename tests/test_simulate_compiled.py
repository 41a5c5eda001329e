"""The compiled (numba) kernels of the built-in models and the compiled Monte-Carlo loop.

The kernels compile the same elementwise functions the numpy methods evaluate,
so they must agree with them to round-off; the Jacobian kernels are checked
against central differences of the compiled ``f`` itself (independent of the
complex step the numpy tests use).
"""

from __future__ import annotations

import pickle
import subprocess
import sys

import numpy as np
import pytest

from dlqg_cli.models import LTI, LinearOutput, TwoLink, TwoLinkParams, complex_step_jacobian
from dlqg_cli.models.compiled import kernels_of

RNG = np.random.default_rng(20261216)
PARAMS = [TwoLinkParams(),
          TwoLinkParams(gravity=9.81, m1_lc1=3.0, coulomb=(1.0, 0.5), viscous=(0.3, 0.2), coulomb_width=0.1)]


def _call(k, x, u):
    """The kernels at one state (a batch of one row)."""
    x, u = np.array(x, dtype=float)[None], np.array(u, dtype=float)[None]
    f, A, B = np.empty((1, k.n)), np.empty((1, k.n, k.n)), np.empty((1, k.n, k.m))
    k.f(x, u, 0.0, k.f_params, f)
    k.dfdx(x, u, 0.0, k.f_params, A)
    k.dfdu(x, u, 0.0, k.f_params, B)
    y = np.empty((1, k.p))
    k.g(x, 0.0, k.g_params, y)
    return f[0], A[0], B[0], y[0]


@pytest.mark.parametrize("params", PARAMS, ids=["ibm7535", "gravity+friction"])
def test_two_link_kernels_equal_the_numpy_model(params):
    model = TwoLink(params)
    k = kernels_of(model)
    for _ in range(20):
        x, u = RNG.normal(size=4) * [2, 2, 5, 5], RNG.normal(size=2) * 10
        f, A, B, y = _call(k, x, u)
        # the same operations in the same order; only libm's sin/cos may differ from
        # numpy's by an ulp, and entries are O(1-100): 1e-12 absolute
        np.testing.assert_allclose(f, model.f(x, u, 0.0), rtol=0, atol=1e-12)
        np.testing.assert_allclose(A, model.dfdx(x, u, 0.0), rtol=0, atol=1e-12)
        np.testing.assert_allclose(B, model.dfdu(x, u, 0.0), rtol=0, atol=1e-12)
        np.testing.assert_array_equal(y, x)
        # and the numpy f the kernels share agrees with its own complex-step Jacobian
        A_cs = complex_step_jacobian(lambda xc: model.f(xc, u, 0.0), x)
        np.testing.assert_allclose(A, A_cs, rtol=0, atol=1e-12 * np.abs(A_cs).max())


@pytest.mark.parametrize("params", PARAMS, ids=["ibm7535", "gravity+friction"])
def test_two_link_jacobian_kernels_match_central_differences_of_the_f_kernel(params):
    k = kernels_of(TwoLink(params))
    x, u = RNG.normal(size=4), RNG.normal(size=2) * 5
    f0, A, B, _ = _call(k, x, u)
    eps = 1e-6

    def fk(xx, uu):
        return _call(k, xx, uu)[0]

    fdx = np.column_stack([(fk(x + eps * e, u) - fk(x - eps * e, u)) / (2 * eps) for e in np.eye(4)])
    fdu = np.column_stack([(fk(x, u + eps * e) - fk(x, u - eps * e)) / (2 * eps) for e in np.eye(2)])
    # central differences: truncation eps^2 f''' ~ 1e-10 (f''' is O(100) with the friction's
    # 1/width^2), round-off 1e-16 |f| / eps ~ 1e-9: 1e-7 is safe and still catches any wrong entry
    np.testing.assert_allclose(A, fdx, rtol=0, atol=1e-7 * max(1.0, np.abs(A).max()))
    np.testing.assert_allclose(B, fdu, rtol=0, atol=1e-7)


def test_lti_and_linear_output_kernels():
    A = np.array([[0.0, 1.0, 0.0], [-2.0, -0.3, 0.5], [0.1, 0.0, -1.0]])
    Bm = np.array([[0.0, 1.0], [1.0, 0.0], [0.5, -0.5]])
    C = np.array([[1.0, 0.0, 2.0]])
    lti = LTI(A, Bm, C)
    k = kernels_of(lti)
    x, u = RNG.normal(size=3), RNG.normal(size=2)
    f, dA, dB, y = _call(k, x, u)
    # three-term sums in another order than BLAS: 1e-15 relative
    np.testing.assert_allclose(f, A @ x + Bm @ u, rtol=1e-14, atol=1e-15)
    np.testing.assert_array_equal(dA, A)
    np.testing.assert_array_equal(dB, Bm)
    np.testing.assert_allclose(y, C @ x, rtol=1e-14)
    # LinearOutput keeps the plant's dynamics and replaces the output
    wrapped = LinearOutput(TwoLink(), np.eye(4)[:2], ["a", "b"], ["rad", "rad"])
    kw = kernels_of(wrapped)
    x4, u2 = RNG.normal(size=4), RNG.normal(size=2)
    f, _, _, y = _call(kw, x4, u2)
    assert kw.p == 2 and y.shape == (2,)
    np.testing.assert_array_equal(y, x4[:2])
    np.testing.assert_allclose(f, TwoLink().f(x4, u2, 0.0), rtol=0, atol=1e-12)


def test_user_model_without_kernels_keeps_the_numpy_path():
    from example_user_model import pendulum

    assert kernels_of(pendulum()) is None
    assert kernels_of(LinearOutput(pendulum(), np.eye(2)[:1], ["a"], ["rad"])) is None


@pytest.mark.slow
def test_numba_loads_only_where_a_compiled_loop_runs():
    # `dlqg --help` and the numpy stages must not pay numba's ~0.7 s start-up
    code = (
        "import sys; from typer.testing import CliRunner; from dlqg_cli.cli import app; "
        "r = CliRunner().invoke(app, ['--help']); assert r.exit_code == 0; a = 'numba' in sys.modules; "
        "import dlqg_cli.models, dlqg_cli.pipeline, dlqg_cli.simulate; "
        "dlqg_cli.models.TwoLink().f(__import__('numpy').zeros(4), __import__('numpy').zeros(2), 0.0); "
        "print(a, 'numba' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


# --------------------------------------------------------------------------- the compiled engine
from dlqg_cli.integrate import rk4_step  # noqa: E402
from dlqg_cli.models.compiled import rk4_step_kernel  # noqa: E402
from dlqg_cli.simulate import (  # noqa: E402
    BLOCK_SIZE, LinearCompensator, Uncertainty, merge_blocks, simulate, simulate_blocks,
)


def test_rk4_kernel_is_the_numpy_rk4():
    model = TwoLink(PARAMS[1])
    k = kernels_of(model)
    x, u = RNG.normal(size=(5, 4)), RNG.normal(size=(5, 2)) * 5
    c = RNG.normal(size=(5, 4))
    out = np.empty_like(x)
    work = [np.empty_like(x) for _ in range(5)]
    rk4_step_kernel(k.f, k.f_params, x, u, 0.3, 0.01, c, *work, out)
    want = rk4_step(lambda xx, uu, t: model.f(xx, uu, t) + c, x, u, 0.3, 0.01)
    # the same operations in the same order; libm vs numpy sin/cos: an ulp
    np.testing.assert_allclose(out, want, rtol=1e-14, atol=1e-14)


@pytest.fixture(scope="module")
def ibm_setup():
    from test_simulate import ibm_problem

    prob = ibm_problem()
    d = prob.design()
    return prob, prob.compensator(d), prob.uncertainty()


def _run(prob, comp, unc, **kw):
    return simulate(prob.model, comp, unc, prob.Q0, prob.R0, prob.F0, **kw)


@pytest.mark.parametrize("convention,q", [("intensity", 1), ("held_step_variance", 1), ("intensity", 2),
                                          ("held_step_variance", 3)])
def test_compiled_engine_reproduces_the_numpy_engine(ibm_setup, convention, q):
    prob, comp, unc = ibm_setup
    unc = Uncertainty(unc.x0_mean, unc.Sigma0, unc.Xi if convention == "intensity" else 0.007 * unc.Xi,
                      unc.Theta, convention)
    kw = {"runs": 150, "seed": 3, "store_runs": 70, "u_limit": [22.0, 8.0], "noise_substeps": q}
    a = _run(prob, comp, unc, engine="numpy", **kw)
    b = _run(prob, comp, unc, engine="compiled", **kw)
    assert (a.engine, b.engine) == ("numpy", "compiled")
    # same random numbers, same arithmetic per run, sums in another order: 1e-10 relative
    # (the bound; 1e-15 observed)
    np.testing.assert_allclose(b.cost, a.cost, rtol=1e-10)
    for name in ("final_error", "max_deviation", "peak_input", "x", "u", "y", "xhat",
                 "dx_mean", "dx_second_moment", "dx_node_mean", "dx_node_std"):
        ref = getattr(a, name)
        np.testing.assert_allclose(getattr(b, name), ref, rtol=1e-10, atol=1e-10 * np.abs(ref).max(),
                                   err_msg=name)
    opened = [_run(prob, comp, unc, engine=e, open_loop=True, runs=64, seed=1) for e in ("numpy", "compiled")]
    np.testing.assert_allclose(opened[1].cost, opened[0].cost, rtol=1e-10)


def test_compiled_engine_is_chunk_and_worker_independent(ibm_setup):
    prob, comp, unc = ibm_setup
    ref = _run(prob, comp, unc, runs=200, seed=12, store_runs=70)
    for kw in ({"chunk_size": 64}, {"chunk_size": 100, "workers": 2}, {"chunk_size": 4096}):
        other = _run(prob, comp, unc, runs=200, seed=12, store_runs=70, **kw)
        for name in ("cost", "x", "xhat", "dx_second_moment", "dx_node_std"):
            np.testing.assert_array_equal(getattr(other, name), getattr(ref, name), err_msg=f"{name} {kw}")
    head = _run(prob, comp, unc, runs=70, seed=12, store_runs=70)
    np.testing.assert_array_equal(head.cost, ref.cost[:70])
    np.testing.assert_array_equal(head.x, ref.x)


@pytest.mark.parametrize("engine", ["compiled", "numpy"])
def test_block_ranges_merge_to_the_whole_simulation(ibm_setup, engine):
    prob, comp, unc = ibm_setup
    kw = {"runs": 300, "seed": 4, "store_runs": 100, "engine": engine}
    whole = _run(prob, comp, unc, **kw)
    nblocks = -(-300 // BLOCK_SIZE)
    parts = [simulate_blocks(prob.model, comp, unc, prob.Q0, prob.R0, prob.F0, blocks=r, **kw)
             for r in (range(3, nblocks), range(0, 1), range(1, 3))]  # any order
    parts = [pickle.loads(pickle.dumps(p)) for p in parts]  # as a Dask worker returns them
    merged = merge_blocks(parts)
    for name in ("cost", "final_error", "x", "u", "xhat", "dx_mean", "dx_second_moment", "dx_node_std"):
        np.testing.assert_array_equal(getattr(merged, name), getattr(whole, name), err_msg=name)
    with pytest.raises(ValueError, match="block 1 is missing"):
        merge_blocks([parts[0], parts[1]])
    with pytest.raises(ValueError, match="repeated"):
        merge_blocks(parts + [parts[1]])
    with pytest.raises(ValueError, match="non-empty range"):
        simulate_blocks(prob.model, comp, unc, prob.Q0, prob.R0, prob.F0, blocks=range(4, 9), **kw)


class _Recording:
    """An external controller: the built-in compensator behind the protocol, counting calls."""

    def __init__(self, comp):
        self.inner = LinearCompensator(comp)
        self.calls = {"input": 0, "update": 0}

    def start(self, runs):
        return self.inner.start(runs)

    def input(self, k, state):
        self.calls["input"] += 1
        return self.inner.input(k, state)

    def estimate(self, k, state):
        return self.inner.estimate(k, state)

    def update(self, k, state, y, u):
        self.calls["update"] += 1
        return self.inner.update(k, state, y, u)


def test_external_controller_reproduces_the_builtin_compensator(ibm_setup):
    prob, comp, unc = ibm_setup
    ext = _Recording(comp)
    a = _run(prob, comp, unc, runs=100, seed=6, controller=ext, chunk_size=64)
    b = _run(prob, comp, unc, runs=100, seed=6)  # compiled engine, built-in compensator
    assert a.engine == "numpy" and ext.calls == {"input": 2 * 20, "update": 2 * 20}
    # export's C controller must meet 1e-9 against `dlqg simulate`: this path gives 1e-15
    np.testing.assert_allclose(a.cost, b.cost, rtol=1e-10)
    np.testing.assert_allclose(a.xhat, b.xhat, rtol=1e-10, atol=1e-12)


def test_engine_choice_errors_name_the_key(ibm_setup):
    from dlqg_cli.errors import ConfigError

    prob, comp, unc = ibm_setup
    with pytest.raises(ConfigError, match="expected one of") as err:
        _run(prob, comp, unc, runs=1, seed=0, engine="fast")
    assert err.value.key == "simulation.engine"
    with pytest.raises(ConfigError, match="numpy engine only") as err:
        _run(prob, comp, unc, runs=1, seed=0, engine="compiled", controller=LinearCompensator(comp))
    assert err.value.key == "simulation.engine"

    class UserPlant:
        """The IBM plant as a user's own class would give it: the same functions, no compiled kernels."""

        def __init__(self, plant):
            self.plant = plant

        def __getattr__(self, name):
            return getattr(self.plant, name)

    user = UserPlant(prob.model)
    with pytest.raises(ConfigError, match="no compiled kernels") as err:
        simulate(user, comp, unc, prob.Q0, prob.R0, prob.F0, runs=1, seed=0, engine="compiled")
    assert err.value.key == "simulation.engine"
    a = simulate(user, comp, unc, prob.Q0, prob.R0, prob.F0, runs=4, seed=0)  # engine "auto"
    assert a.engine == "numpy"  # a user model runs on numpy
    np.testing.assert_array_equal(a.cost, _run(prob, comp, unc, runs=4, seed=0, engine="numpy").cost)
