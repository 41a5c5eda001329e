"""Monte-Carlo simulation of the nonlinear plant under the digital compensator (docs/mathematics.md 5.4, 6).

Each run draws ``x(t_0) ~ N(xbar_0, Sigma0)``; the compensator of docs/mathematics.md 5.4

    du_k        = -L_k dxhat_k                          (zero in open loop)
    u_k         = sat(u0_k + du_k)                      held on [t_k, t_{k+1})
    y_k         = g(x(t_k), t_k) + theta_k,   theta_k ~ N(0, Theta_k)
    dxhat_{k+1} = Phi_k dxhat_k + Gamma_k du_k + H_k (y_k - y0_k - C_k dxhat_k)
    dxhat_0     = xbar_0 - x0(t_0)

drives the *nonlinear* plant, integrated by RK4 (``substeps`` steps per
sampling interval, each cut into ``noise_substeps`` plant steps).

The process noise and its order
-------------------------------
*White noise of intensity Xi* (``Xi_convention = "intensity"``, the
default): after each plant RK4 step of length ``h`` an increment
``N(0, W_h)`` is added, with ``W_h = int_0^h exp(A s) Xi exp(A' s) ds`` and
``A`` the simulated plant's Jacobian along the nominal (averaged over the
step's ends; :func:`dlqg_cli.noise.step_covariance`). For a linear plant the
increments then have the exact covariance over any time-invariant interval,
and the Monte-Carlo mean converges to the exact expected cost up to RK4's own
error in propagating the state; a time-varying Jacobian leaves an O(h^3)
error per step (second order overall). The simpler ``N(0, Xi h)`` after each
step (Euler-Maruyama, first order) put the expected cost 2.7 % above the
truth on a lightly damped oscillator (omega = 10 rad/s, zeta = 0.02,
T = 0.3 s, 10 substeps, velocity-weighted cost); drawing ``w`` once and
splitting it around the step, ``RK4(x + w/2) + w/2``, is second order but
2.2 % below (its ``h^3`` term is large for an oscillator). This scheme:
-0.012 %, RK4's own error and the trapezoid rule (tests/test_simulate_noise.py
computes each scheme's expectation exactly). On the IBM example at a millionth
of the paper's noise: 8e-6.

*Noise held over each step* (``Xi_convention = "held_step_variance"``): a
draw ``xi ~ N(0, Xi)`` is held constant over each design RK4 step
(``h = T / substeps``; its ``noise_substeps`` plant steps share it) and RK4
integrates ``dx/dt = f(x, u, t) + xi``. This is the process itself, not an
approximation; the design uses the equivalent intensity ``Xi h``
(:func:`dlqg_cli.noise.design_intensity`).

What is measured
----------------
The deviations ``dx = x - x0`` are taken at the RK4 nodes of the *design*
grid (:func:`~dlqg_cli.integrate.node_times` with ``substeps``), where the
nominal ``x0`` is known exactly (``Compensator.x_nominal``); ``du = u - u0``
uses the input actually applied (after saturation). Per run:

* ``cost`` -- eq. 9, ``dx(t_f)' F0 dx(t_f) + int dx' Q0 dx + du' R0 du dt``.
  The input term is exact (``du`` is piecewise constant). The state term is
  the trapezoid rule on the design nodes; its bias on the *expected* cost is
  O(h^2) (``E[dx' Q0 dx]`` is smooth between samples): 3e-5 relative on the
  oscillator above (against Simpson's rule), far below any Monte-Carlo
  standard error. With ``noise_substeps > 1`` the state is still evaluated on
  the design nodes; the finer plant grid then differs from the design-grid
  nominal by the nominal's own RK4 error (below 1e-6 for the IBM example).
* ``final_error`` ``x(t_f) - x0(t_f)``; ``max_deviation`` the largest
  ``|dx_i|`` over all nodes (inter-sample included); ``peak_input`` the
  largest ``|u_i|``.

Over all runs: the mean and second moment of ``dx`` at the samples
``t_0 .. t_N`` (compare with the design's second-moment propagation), and
the mean and standard deviation of ``dx`` at every node.

Random numbers and reproducibility
----------------------------------
Runs are grouped in blocks of :data:`BLOCK_SIZE` (64) consecutive runs, each
with its own generator drawing a fixed sequence
(:meth:`~dlqg_cli.simulate.plan.Plan.generator`). A block always draws all 64
runs. Statistics over runs are summed per block and the block sums added in
block order. Hence, for either engine,

* the same seed gives bit-identical results,
* the result does not depend on ``chunk_size`` nor on ``workers``, and
* the first ``R`` runs of a larger simulation equal an ``R``-run simulation;
* a simulation can be split into ranges of blocks run anywhere
  (:func:`simulate_blocks`) and merged exactly (:func:`merge_blocks`).

Open and closed loop with the same seed see the same noise (common random
numbers), which makes their comparison sharper.

Engines
-------
``compiled`` (numba, :mod:`.compiled_engine`) for plants with compiled kernels
(the built-in models) and the built-in compensator; ``numpy``
(:mod:`.numpy_engine`) for any model and any
:class:`~.controller.SampleController`. Same random numbers, same arithmetic
per run: per-run costs agree to 1e-10 (tested).

Modules: :mod:`.inputs` (Compensator, Uncertainty, checks), :mod:`.plan`
(shared set-up, random-number layout), :mod:`.controller` (the per-sample
controller protocol), :mod:`.numpy_engine`, :mod:`.compiled_engine`,
:mod:`.result` (block results and their merge), :mod:`.run` (entry points).
"""

from .controller import LinearCompensator, SampleController
from .inputs import Compensator, Uncertainty, sqrt_psd
from .plan import BLOCK_SIZE
from .result import BlockResults, SimulationResult, merge_blocks
from .run import ENGINES, simulate, simulate_blocks

DEFAULT_CHUNK_SIZE = 4096
"""Upper bound of the numpy engine's runs per chunk."""

__all__ = [
    "BLOCK_SIZE",
    "DEFAULT_CHUNK_SIZE",
    "ENGINES",
    "BlockResults",
    "Compensator",
    "LinearCompensator",
    "SampleController",
    "SimulationResult",
    "Uncertainty",
    "merge_blocks",
    "simulate",
    "simulate_blocks",
    "sqrt_psd",
]


# calling this module runs the API's stage function of its name (dlqg_cli._stage_module)
import sys as _sys  # noqa: E402

from .._stage_module import StageModule as _StageModule  # noqa: E402

_sys.modules[__name__].__class__ = _StageModule
