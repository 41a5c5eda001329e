"""The compiled (numba) kernels of the built-in models and the compiled Monte-Carlo loop.

The kernels compile the same elementwise functions the numpy methods evaluate,
so they must agree with them to round-off; the Jacobian kernels are checked
against central differences of the compiled ``f`` itself (independent of the
complex step the numpy tests use).
"""

from __future__ import annotations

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
    f, A, B = np.empty(k.n), np.empty((k.n, k.n)), np.empty((k.n, k.m))
    k.f(x, u, 0.0, k.f_params, f)
    k.dfdx(x, u, 0.0, k.f_params, A)
    k.dfdu(x, u, 0.0, k.f_params, B)
    y = np.empty(k.p)
    k.g(x, 0.0, k.g_params, y)
    return f, A, B, y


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
        out = np.empty(4)
        k.f(np.ascontiguousarray(xx), np.ascontiguousarray(uu), 0.0, k.f_params, out)
        return out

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
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from example_user_model import pendulum  # noqa: E402

    assert kernels_of(pendulum()) is None
    assert kernels_of(LinearOutput(pendulum(), np.eye(2)[:1], ["a"], ["rad"])) is None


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
