"""The shared RK4 zero-order-hold integrator: order of convergence and exactness on LTI plants."""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from dlqg_cli.integrate import integrate_zoh, node_times, rk4_floats, rk4_stages
from dlqg_cli.models import LTI


def _riccati_rhs(x, u, t):
    # dx/dt = u - x^2 with constant u = c^2 has x(t) = c tanh(c t + atanh(x0/c))
    return u - x**2


def _exact(x0, c, t):
    return c * np.tanh(c * t + np.arctanh(x0 / c))


def test_fourth_order_convergence_on_a_smooth_nonlinear_problem():
    x0, c, T = 0.2, 1.5, 2.0
    errors = []
    for s in (4, 8, 16, 32):
        t = np.linspace(0.0, T, 5)  # 4 sampling intervals, u held at c^2
        x = integrate_zoh(_riccati_rhs, [x0], np.full((4, 1), c**2), t, substeps=s)
        errors.append(abs(x[-1, 0] - _exact(x0, c, T)))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    # classical RK4: global error ~ h^4, so halving h divides it by ~16; the
    # observed order approaches 4 from above as the h^5 term fades
    assert np.all(orders > 3.9) and abs(orders[-1] - 4.0) < 0.1, orders


def test_lti_agrees_with_the_matrix_exponential_to_1e_10():
    rng = np.random.default_rng(3)
    n, m, N = 3, 2, 6
    A = rng.normal(size=(n, n))
    B = rng.normal(size=(n, m))
    plant = LTI(A, B)
    t = np.cumsum(np.r_[0.0, rng.uniform(0.05, 0.15, N)])  # non-equidistant samples
    u = rng.normal(size=(N, m))
    x0 = rng.normal(size=n)
    x = integrate_zoh(plant.f, x0, u, t, substeps=60)
    # exact ZOH transition: expm of [[A, B], [0, 0]] T (the lqrd/c2d construction)
    ref = [x0]
    for k in range(N):
        E = expm(np.block([[A, B], [np.zeros((m, n + m))]]) * (t[k + 1] - t[k]))
        ref.append(E[:n, :n] @ ref[-1] + E[:n, n:] @ u[k])
    # 60 RK4 steps per interval: measured error ~3e-11 (20 steps give 2.6e-9,
    # i.e. the h^4 law), so 1e-10 holds with margin and would catch an O(h^3) bug
    np.testing.assert_allclose(x[::60], np.array(ref), rtol=0, atol=1e-10)


def test_batch_axes_and_node_times():
    plant = LTI([[0.0, 1.0], [-1.0, 0.0]], [[0.0], [1.0]])
    t = np.array([0.0, 0.1, 0.3])
    x0 = np.array([[1.0, 0.0], [0.0, 1.0], [2.0, 2.0]])
    u = np.zeros((3, 2, 1))
    x = integrate_zoh(plant.f, x0, u, t, substeps=4)
    assert x.shape == (3, 9, 2)
    single = integrate_zoh(plant.f, x0[2], u[2], t, substeps=4)
    np.testing.assert_array_equal(x[2], single)  # same arithmetic, same bits
    tn = node_times(t, 4)
    assert tn.shape == (9,) and tn[4] == 0.1 and tn[-1] == 0.3
    np.testing.assert_allclose(np.diff(tn), np.r_[[0.025] * 4, [0.05] * 4])


def test_rk4_on_python_floats_gives_the_bits_of_the_numpy_step():
    # the same operations in the same order on IEEE doubles: one trajectory, step by step,
    # on lists of floats and on arrays, bit for bit (here a van der Pol oscillator)
    def f_array(x, u, t):
        return np.array([x[1], 2.5 * (1 - x[0] * x[0]) * x[1] - x[0] + u[0]])

    def f_floats(x, u):
        return x[1], 2.5 * (1 - x[0] * x[0]) * x[1] - x[0] + u[0]

    x_a, x_f, u = np.array([1.3, -0.2]), [1.3, -0.2], np.array([0.7])
    for step in range(200):
        h = 0.01 * (1 + 0.5 * np.sin(step))
        x_a, points_a, slopes_a = rk4_stages(f_array, x_a, u, h, 0.0, 0.0, 0.0)
        x_f, points_f, slopes_f = rk4_floats(f_floats, x_f, u.tolist(), h)
        assert np.array_equal(x_a, x_f)
        assert np.array_equal(points_a, points_f) and np.array_equal(slopes_a, slopes_f)
