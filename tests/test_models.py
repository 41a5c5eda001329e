"""Plant models: energy, equilibria and exact Jacobians checked against an independent method."""

from __future__ import annotations

import numpy as np
import pytest

from dlqg_cli.integrate import integrate_zoh
from dlqg_cli.models import LTI, LinearOutput, TwoLink, TwoLinkParams, check_model, complex_step_jacobian

RNG = np.random.default_rng(1)


def _energy_drift(model: TwoLink, x0: np.ndarray, T: float, steps: int) -> float:
    u = np.zeros((steps, 2))
    t = np.linspace(0.0, T, steps + 1)
    x = integrate_zoh(model.f, x0, u, t, substeps=1)
    E = model.kinetic_energy(x)
    return float(np.abs(E - E[0]).max() / E[0])


def test_kinetic_energy_conserved_without_input_gravity_or_friction():
    # With u = 0, g = 0 and no friction, (1/2) dth' M dth is a first integral;
    # the wrong sign of h dth1^2 (the seed's typo) makes the arm gain energy.
    model = TwoLink()
    x0 = np.array([0.3, -1.0, 2.0, -3.0])
    coarse = _energy_drift(model, x0, 2.0, 400)
    fine = _energy_drift(model, x0, 2.0, 800)
    assert fine < 1e-7  # RK4 energy error ~ h^4: 2.5e-3 s steps give well below 1e-7
    # the drift is integration error, not model error: it shrinks at 4th order
    assert 12 < coarse / fine < 20


def test_seed_typo_would_break_energy_conservation():
    class Typo(TwoLink):
        """T2 = -h dth1^2 as the seed prints it (docs/mathematics.md erratum 1)."""

        def f(self, x, u, t):
            out = super().f(x, u, t)
            P = self.params
            h = P.m2 * P.l1 * P.lc2 * np.sin(x[..., 1])
            M11, M12, M22 = self.mass_matrix(x[..., 1])
            det = M11 * M22 - M12**2
            extra = 2 * h * x[..., 2] ** 2  # -(T2_typo - T2) enters M^-1 (u - T)
            out[..., 2] += -M12 / det * extra
            out[..., 3] += M11 / det * extra
            return out

    x0 = np.array([0.3, -1.0, 2.0, -3.0])
    assert _energy_drift(Typo(), x0, 2.0, 800) > 1e-3  # 4 orders above the correct model


def test_hanging_arm_at_rest_stays_at_rest_with_gravity_and_friction():
    # Coulomb slope c/width = 100 N m s/rad keeps RK4 (h = 0.01 s) stable, see the model doc
    params = TwoLinkParams(gravity=9.81, m1_lc1=4.0, coulomb=(1.0, 0.5), viscous=(0.5, 0.2))
    model = TwoLink(params)
    down = np.array([-np.pi / 2, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(model.f(down, np.zeros(2), 0.0), 0.0, atol=1e-13)
    x = integrate_zoh(model.f, down, np.zeros((50, 2)), np.linspace(0, 5, 51))
    # cos(-pi/2) = 6e-17, not 0: the arm starts 1e-16 off equilibrium and, the
    # equilibrium being stable, stays within round-off of it
    np.testing.assert_allclose(x, np.broadcast_to(down, x.shape), atol=1e-12)
    # and gravity does pull a horizontal arm down
    level = np.array([0.0, 0.0, 0.0, 0.0])
    assert model.f(level, np.zeros(2), 0.0)[2] < 0


@pytest.mark.parametrize(
    "params",
    [TwoLinkParams(), TwoLinkParams(gravity=9.81, m1_lc1=3.0, coulomb=(1.0, 0.5), viscous=(0.3, 0.2), coulomb_width=0.1)],
    ids=["ibm7535", "gravity+friction"],
)
def test_two_link_analytic_jacobians_match_complex_step(params):
    model = TwoLink(params)
    x = RNG.normal(size=(7, 4))
    u = RNG.normal(size=(7, 2)) * 10
    A = model.dfdx(x, u, 0.0)
    B = model.dfdu(x, u, 0.0)
    A_cs = complex_step_jacobian(lambda xc: model.f(xc, u[:, None, :], 0.0), x)
    B_cs = complex_step_jacobian(lambda uc: model.f(x[:, None, :], uc, 0.0), u)
    # complex step is exact to round-off; entries are O(10-100), so 1e-12 relative
    scale = np.abs(A_cs).max()
    np.testing.assert_allclose(A, A_cs, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(B, B_cs, rtol=0, atol=1e-13)


def test_jacobians_match_central_differences():
    # an independent check of the complex-step helper itself
    model = TwoLink(TwoLinkParams(gravity=9.81, m1_lc1=3.0))
    x, u = RNG.normal(size=4), RNG.normal(size=2)
    eps = 1e-6
    fd = np.column_stack([(model.f(x + eps * e, u, 0) - model.f(x - eps * e, u, 0)) / (2 * eps) for e in np.eye(4)])
    # central differences: error ~ eps^2 f''' + round-off/eps ~ 1e-9
    np.testing.assert_allclose(model.dfdx(x, u, 0), fd, atol=1e-7)


def test_models_vectorise_over_any_batch_axes():
    model = TwoLink()
    x = RNG.normal(size=(3, 5, 4))
    u = RNG.normal(size=(3, 5, 2))
    f = model.f(x, u, 0.0)
    assert f.shape == (3, 5, 4)
    np.testing.assert_allclose(f[1, 2], model.f(x[1, 2], u[1, 2], 0.0))
    assert model.dfdx(x, u, 0.0).shape == (3, 5, 4, 4)
    assert model.dfdu(x, u, 0.0).shape == (3, 5, 4, 2)
    assert model.dgdx(x, 0.0).shape == (3, 5, 4, 4)


def test_two_link_on_python_floats_gives_the_compiled_kernels_bits():
    # f at one point on floats (the optimiser's numpy RK4, one trajectory at a time) rounds with
    # math's functions, libm's, as the compiled kernels do; numpy's tanh (the smooth Coulomb
    # sign) rounds otherwise, so the array f agrees to a few ulps
    from dlqg_cli.models.compiled import kernels_of

    model = TwoLink(TwoLinkParams(gravity=9.81, coulomb=(1.5, 0.7), viscous=(0.4, 0.2)))
    x = RNG.normal(size=(512, 4)) * 3
    u = RNG.normal(size=(512, 2)) * 10
    floats = np.array([model._f_floats(xi, ui) for xi, ui in zip(x.tolist(), u.tolist())])
    kernels = kernels_of(model)
    compiled = np.empty_like(floats)
    kernels.f(x, u, 0.0, kernels.f_params, compiled)
    assert np.array_equal(floats, compiled)
    np.testing.assert_allclose(model.f(x, u, 0.0), floats, rtol=1e-14, atol=1e-14 * np.max(np.abs(floats)))
    # math's functions refuse an overflowed angle: then numpy's NaN, as on arrays
    with np.errstate(invalid="ignore"):
        blown = model._f_floats([np.inf, 1.0, 0.0, 0.0], [0.0, 0.0])
        assert np.array_equal(blown, model.f(np.array([np.inf, 1.0, 0.0, 0.0]), np.zeros(2), 0.0), equal_nan=True)
    # the float variant rebinds np in accelerations alone: the functions it calls must not use numpy
    from dlqg_cli.models import two_link

    for fn in (two_link.mass_matrix, two_link.inverse_mass_matrix):
        assert "np" not in fn.__code__.co_names, fn.__name__


def test_lti_on_python_floats_sums_as_the_compiled_kernel():
    # one accumulator over A's row then B's, zeros included: the compiled kernel's bits
    from dlqg_cli.models.compiled import kernels_of

    rng = np.random.default_rng(5)
    A, B = rng.normal(size=(3, 3)), rng.normal(size=(3, 2))
    A[0, 1] = 0.0
    model = LTI(A, B)
    x, u = rng.normal(size=(300, 3)) * 1e3, rng.normal(size=(300, 2))
    floats = np.array([model._f_floats(xi, ui) for xi, ui in zip(x.tolist(), u.tolist())])
    kernels = kernels_of(model)
    compiled = np.empty_like(floats)
    kernels.f(x, u, 0.0, kernels.f_params, compiled)
    assert np.array_equal(floats, compiled)
    np.testing.assert_allclose(model.f(x, u, 0.0), floats, rtol=1e-12)
    # zeros included: A[0, 1] = 0 times an infinite x[1] is NaN, as in the kernel
    x_inf, point = np.array([[1.0, np.inf, 2.0]]), np.empty((1, 3))
    kernels.f(x_inf, u[:1], 0.0, kernels.f_params, point)
    assert np.isnan(point[0, 0]) and np.array_equal(model._f_floats(x_inf[0].tolist(), u[0].tolist()), point[0],
                                                    equal_nan=True)


def test_lti_and_linear_output():
    A = np.array([[0.0, 1.0], [-2.0, -0.3]])
    B = np.array([[0.0], [1.0]])
    model = LTI(A, B, [[1.0, 0.0]])
    x, u = RNG.normal(size=(4, 2)), RNG.normal(size=(4, 1))
    np.testing.assert_allclose(model.f(x, u, 0), x @ A.T + u @ B.T)
    np.testing.assert_array_equal(model.dfdx(x, u, 0)[2], A)
    assert check_model(model, "lti") is model
    sel = LinearOutput(TwoLink(), np.eye(4)[:2], ["theta1", "theta2"], ["rad", "rad"])
    assert sel.p == 2
    np.testing.assert_array_equal(sel.g(np.arange(4.0), 0), [0.0, 1.0])
    assert sel.dgdx(np.zeros((3, 4)), 0).shape == (3, 2, 4)


def test_check_model_names_what_is_missing():
    class Half:
        n, m, p = 2, 1, 1

    with pytest.raises(TypeError, match="missing .*state_names"):
        check_model(Half(), "my.mod:make")


# --------------------------------------------------------------------------- the user-model documentation
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def test_the_model_in_the_user_guide_passes_the_load_check():
    import re

    from dlqg_cli.models.guard import check_user_model

    code = re.findall(r"```python\n(.*?)\n```", (ROOT / "docs" / "models.md").read_text(), flags=re.S)
    assert len(code) == 1
    namespace: dict = {}
    exec(compile(code[0], "docs/models.md", "exec"), namespace)
    model = namespace["pendulum"](length=0.5)
    check_model(model, "docs/models.md")
    check_user_model(model, "docs/models.md")


@pytest.mark.slow
def test_the_shipped_example_model_runs_end_to_end(tmp_path):
    import subprocess
    import sys

    out = tmp_path / "pendulum"
    r = subprocess.run([sys.executable, "-m", "dlqg_cli", "run", str(ROOT / "configs" / "models" / "pendulum.toml"),
                        "-o", str(out), "--runs", "64"], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "warning" not in r.stderr.lower(), r.stderr
    for name in ("trajectory.h5", "linear.h5", "controller.h5", "simulation.h5", "summary.md"):
        assert (out / name).is_file(), name
