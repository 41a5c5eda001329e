"""The plant-model protocol and the pieces every model shares.

A model is any object with dimensions ``n, m, p``, names and units of its
states, inputs and outputs, and the vectorised functions

* ``f(x, u, t)`` : ``x`` shape ``(..., n)``, ``u`` shape ``(..., m)`` -> ``(..., n)``
* ``g(x, t)``    : ``x`` shape ``(..., n)`` -> ``(..., p)``
* ``dfdx(x, u, t)`` -> ``(..., n, n)``, ``dfdu(x, u, t)`` -> ``(..., n, m)``,
  ``dgdx(x, t)`` -> ``(..., p, n)``

where ``...`` are any leading batch axes (the Monte-Carlo runs) and ``t`` is a
scalar or an array broadcastable to the batch shape (the linearize stage
evaluates a whole time grid at once). :class:`PlantModel` supplies complex-step Jacobians, exact to round-off
for any ``f`` written with analytic numpy operations, so a model need only
define ``f`` and ``g``.
"""

from __future__ import annotations

from typing import Protocol, Sequence, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "RowMap",
    "Model",
    "PlantModel",
    "LinearOutput",
    "complex_step_jacobian",
    "check_model",
]

# Complex-step derivative: f'(x) = Im f(x + i h) / h has no subtractive
# cancellation, so h can be tiny and the result is exact to round-off.
_COMPLEX_STEP = 1e-30


class RowMap:
    """``x -> x @ M.T`` on a batch of row vectors, summed in a fixed order.

    BLAS sums differently for different batch sizes (measured: ~1 ulp), which
    would make a run depend on the chunk it is simulated in. Here every output
    component is ``sum_j M[i, j] x[..., j]`` over the nonzero ``M[i, j]`` in
    increasing ``j``: elementwise numpy, the same bits for any batch.
    """

    def __init__(self, M: ArrayLike):
        M = np.asarray(M, dtype=float)
        self.shape = M.shape
        self.terms = [[(j, float(M[i, j])) for j in range(M.shape[1]) if M[i, j] != 0.0]
                      for i in range(M.shape[0])]

    def __call__(self, x: NDArray, out: NDArray | None = None) -> NDArray:
        if out is None:
            out = np.empty(x.shape[:-1] + (self.shape[0],), dtype=np.result_type(x, float))
        for i, terms in enumerate(self.terms):
            o = out[..., i]
            if not terms:
                o[...] = 0.0
                continue
            j, c = terms[0]
            np.multiply(x[..., j], c, out=o)
            for j, c in terms[1:]:
                o += c * x[..., j]
        return out



@runtime_checkable
class Model(Protocol):
    """What dlqg needs of a plant (see the module docstring for shapes)."""

    n: int
    m: int
    p: int
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    state_units: tuple[str, ...]
    input_units: tuple[str, ...]
    output_units: tuple[str, ...]

    def f(self, x: NDArray, u: NDArray, t: float) -> NDArray: ...

    def g(self, x: NDArray, t: float) -> NDArray: ...

    def dfdx(self, x: NDArray, u: NDArray, t: float) -> NDArray: ...

    def dfdu(self, x: NDArray, u: NDArray, t: float) -> NDArray: ...

    def dgdx(self, x: NDArray, t: float) -> NDArray: ...


def complex_step_jacobian(fun, z: ArrayLike) -> NDArray:
    """Jacobian of a vectorised ``fun`` at ``z`` by the complex step.

    Parameters
    ----------
    fun : callable
        Maps ``(..., k)`` to ``(..., r)`` and accepts complex input.
    z : array_like, shape (..., k)

    Returns
    -------
    J : ndarray, shape (..., r, k)
    """
    z = np.asarray(z, dtype=float)
    k = z.shape[-1]
    # One perturbed copy of z per direction: shape (..., k_dir, k).
    zc = z[..., None, :] + (1j * _COMPLEX_STEP) * np.eye(k)
    out = np.asarray(fun(zc))  # (..., k_dir, r)
    return np.swapaxes(out.imag / _COMPLEX_STEP, -1, -2)


class PlantModel:
    """Base class for models: names, units, and complex-step Jacobians.

    Subclasses set ``n, m, p`` and the names, and define ``f`` and ``g``;
    they may override the Jacobians with analytic ones.
    """

    n: int
    m: int
    p: int
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    state_units: tuple[str, ...]
    input_units: tuple[str, ...]
    output_units: tuple[str, ...]

    def f(self, x: NDArray, u: NDArray, t: float) -> NDArray:  # pragma: no cover - abstract
        raise NotImplementedError

    def g(self, x: NDArray, t: float) -> NDArray:  # pragma: no cover - abstract
        raise NotImplementedError

    def dfdx(self, x: NDArray, u: NDArray, t: float) -> NDArray:
        u = np.asarray(u, dtype=float)
        return complex_step_jacobian(lambda xc: self.f(xc, u[..., None, :], t), x)

    def dfdu(self, x: NDArray, u: NDArray, t: float) -> NDArray:
        x = np.asarray(x, dtype=float)
        return complex_step_jacobian(lambda uc: self.f(x[..., None, :], uc, t), u)

    def dgdx(self, x: NDArray, t: float) -> NDArray:
        return complex_step_jacobian(lambda xc: self.g(xc, t), x)


class LinearOutput(PlantModel):
    """A model whose output is replaced by the linear map ``y = C x``.

    Used for the ``[output]`` config section: it selects or combines states
    of any model without touching its dynamics.

    Parameters
    ----------
    plant : Model
    C : array_like, shape (p, n)
    output_names, output_units : sequence of str, length p
    """

    def __init__(
        self,
        plant: Model,
        C: ArrayLike,
        output_names: Sequence[str],
        output_units: Sequence[str],
    ):
        C = np.array(C, dtype=float)
        if C.ndim != 2 or C.shape[1] != plant.n:
            raise ValueError(f"C must have shape (p, {plant.n}), got {C.shape}")
        C.setflags(write=False)
        self.plant = plant
        self.C = C
        self._g = RowMap(C)
        self.n, self.m, self.p = plant.n, plant.m, C.shape[0]
        self.state_names, self.state_units = plant.state_names, plant.state_units
        self.input_names, self.input_units = plant.input_names, plant.input_units
        self.output_names = tuple(output_names)
        self.output_units = tuple(output_units)

    def f(self, x, u, t):
        return self.plant.f(x, u, t)

    def dfdx(self, x, u, t):
        return self.plant.dfdx(x, u, t)

    def dfdu(self, x, u, t):
        return self.plant.dfdu(x, u, t)

    def g(self, x, t):
        return self._g(np.asarray(x))

    def dgdx(self, x, t):
        x = np.asarray(x)
        return np.broadcast_to(self.C, x.shape[:-1] + self.C.shape)


def check_model(model: object, origin: str, evaluate: bool = True) -> Model:
    """Check that *model* meets the protocol; raise ``TypeError`` naming what is missing.

    The dimensions are checked by evaluating ``f``, ``g`` and the Jacobians
    once at zero (unless ``evaluate`` is false: attributes only), so a model
    with inconsistent shapes fails here, not deep in a later stage.
    """
    missing = [a for a in Model.__annotations__ if not hasattr(model, a)]
    missing += [a for a in ("f", "g", "dfdx", "dfdu", "dgdx") if not hasattr(model, a)]
    if missing:
        raise TypeError(f"{origin} does not meet the model protocol: missing {', '.join(missing)}")
    for a in ("f", "g", "dfdx", "dfdu", "dgdx"):
        value = getattr(model, a)
        if not callable(value):
            raise TypeError(f"{origin}: {a} must be a method, but it is {type(value).__name__} {value!r:.40} "
                            f"(does an attribute named {a} shadow the method?)")
    n, m, p = model.n, model.m, model.p  # type: ignore[attr-defined]
    for name, dim in (("n", n), ("m", m), ("p", p)):
        if not isinstance(dim, (int, np.integer)) or dim < 1:
            raise TypeError(f"{origin}: {name} must be a positive integer, got {dim!r}")
    for attr, dim in (("state", n), ("input", m), ("output", p)):
        for what in ("names", "units"):
            seq = getattr(model, f"{attr}_{what}")
            if len(seq) != dim:
                raise TypeError(f"{origin}: {attr}_{what} has {len(seq)} entries, expected {dim}")
    if not evaluate:
        return model  # type: ignore[return-value]
    x, u = np.zeros(n), np.zeros(m)
    expected = {
        "f": (model.f(x, u, 0.0), (n,)),  # type: ignore[attr-defined]
        "g": (model.g(x, 0.0), (p,)),  # type: ignore[attr-defined]
        "dfdx": (model.dfdx(x, u, 0.0), (n, n)),  # type: ignore[attr-defined]
        "dfdu": (model.dfdu(x, u, 0.0), (n, m)),  # type: ignore[attr-defined]
        "dgdx": (model.dgdx(x, 0.0), (p, n)),  # type: ignore[attr-defined]
    }
    for name, (value, shape) in expected.items():
        if np.shape(value) != shape:
            raise TypeError(f"{origin}: {name} returned shape {np.shape(value)}, expected {shape}")
    return model  # type: ignore[return-value]
