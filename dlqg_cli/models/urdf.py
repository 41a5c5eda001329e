"""A rigid fixed-base manipulator read from its URDF (``[model] kind = "urdf"``).

Pinocchio reads the URDF (it merges links attached by fixed joints into one
body) and locks the joints that are not actuated at their zero position
(``pinocchio.buildReducedModel``: a locked joint becomes a fixed joint, its
child's inertia moves to the parent body). The actuated joints are every
revolute, continuous and prismatic joint unless ``joints`` names some, and
are listed in tree order (parents first, the order of the URDF file).

State ``x = (q_<joint>..., v_<joint>...)``, input ``u = (tau_<joint>...)``,
in rad, rad/s, N m for revolute and continuous joints (the angle of a
continuous joint is not wrapped) and m, m/s, N for prismatic ones.

    M(q) dv/dt = tau - viscous v - coulomb tanh(v / coulomb_width) - b(q, v)

``M`` includes the ``armature`` (rotor inertia referred to the joint) on
its diagonal, ``b`` the Coriolis, centrifugal and gravity efforts. Friction
defaults to the URDF's ``<dynamics damping="viscous" friction="coulomb"/>``
and has the smooth sign of :mod:`~dlqg_cli.models.two_link` (same width,
same stiffness caveat).

``f``, ``dfdx`` and ``dfdu`` are the compiled kernels of
:mod:`~dlqg_cli.models.tree_kernels` (RNEA, CRBA and Cholesky, exact
complex-step derivatives), built from the Pinocchio model's joint placements,
axes, inertias and parents, evaluated over all leading axes at once and the
same ones the compiled Monte-Carlo uses. When the model is built they are
checked against Pinocchio's own ``aba`` and ``computeABADerivatives`` at
random states (:meth:`URDFModel.pinocchio_f`, ...), which remain available
as an independent reference.

Pinocchio (``pip install 'dlqg-cli[robots]'``) is imported only when a URDF
model is built; this module imports neither it nor numba.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from ..checks import as_float, as_vector, describe
from ..errors import ConfigError, ModelError
from .base import PlantModel
from .urdf_file import read_urdf, stderr_captured

__all__ = ["PARAMETERS", "resolve_params", "merge_overrides", "build", "URDFModel", "load_pinocchio"]

PARAMETERS = ("urdf", "joints", "gravity", "viscous", "coulomb", "coulomb_width", "armature", "link_masses")
"""The keys of a ``kind = "urdf"`` [model] table."""

INSTALL_HINT = "install the robots extra: pip install 'dlqg-cli[robots]'"

_CHECK_RTOL = 1e-9  # the kernels agree with Pinocchio to ~1e-14; more is a modelling error, not round-off


def load_pinocchio():
    """``import pinocchio``, or a ConfigError saying how to install it."""
    try:
        import pinocchio
    except ImportError:
        raise ConfigError(f"model.kind = 'urdf' needs Pinocchio: {INSTALL_HINT}", key="model.kind") from None
    return pinocchio


# -- the [model] table ---------------------------------------------------------------
def resolve_params(raw: Mapping[str, Any], prefix: str = "model") -> dict[str, Any]:
    """Check the types of a urdf [model] table and fill in defaults (lengths are checked by :func:`build`).

    Returns TOML-writable values; absent per-joint lists stay absent (the URDF's values apply).
    """
    if "urdf" not in raw:
        raise ConfigError("missing (the path of the robot's URDF file, relative to the config file)",
                          key=f"{prefix}.urdf")
    out: dict[str, Any] = {}
    if not isinstance(raw["urdf"], str) or not raw["urdf"]:
        raise ConfigError(f"expected a file path, got {describe(raw['urdf'])}", key=f"{prefix}.urdf")
    out["urdf"] = raw["urdf"]
    if "joints" in raw:
        j = raw["joints"]
        if not isinstance(j, list) or not j or not all(isinstance(s, str) and s for s in j):
            raise ConfigError(f"expected a non-empty array of joint names, got {describe(j)}", key=f"{prefix}.joints")
        if len(set(j)) != len(j):
            raise ConfigError(f"lists a joint twice: {j}", key=f"{prefix}.joints")
        out["joints"] = list(j)
    out["gravity"] = as_vector(raw.get("gravity", [0.0, 0.0, -9.81]), f"{prefix}.gravity", 3).tolist()
    out["coulomb_width"] = as_float(raw.get("coulomb_width", 0.01), f"{prefix}.coulomb_width", positive=True)
    for key in ("viscous", "coulomb", "armature"):
        if key in raw:
            value = raw[key]
            if isinstance(value, dict) and value:  # joint name = value: the others keep theirs
                out[key] = {j: as_float(v, f"{prefix}.{key}.{j}", nonnegative=True) for j, v in value.items()}
                continue
            if not isinstance(value, list) or not value:
                raise ConfigError(f"expected an array of numbers, one per actuated joint, or a table of joint "
                                  f"name = number, got {describe(value)}", key=f"{prefix}.{key}")
            vec = as_vector(value, f"{prefix}.{key}", len(value))
            if (vec < 0).any():
                raise ConfigError(f"entries must be non-negative, got {vec.tolist()}", key=f"{prefix}.{key}")
            out[key] = vec.tolist()
    if "link_masses" in raw:
        lm = raw["link_masses"]
        if not isinstance(lm, dict) or not lm:
            raise ConfigError(f"expected a table of link name = mass in kg, got {describe(lm)}",
                              key=f"{prefix}.link_masses")
        out["link_masses"] = {k: as_float(v, f"{prefix}.link_masses.{k}", positive=True) for k, v in lm.items()}
    return out


def merge_overrides(params: Mapping[str, Any], overrides: Mapping[str, Any],
                    joint_names: Sequence[str]) -> dict[str, Any]:
    """Resolved ``params`` with resolved ``overrides`` (``[simulation.plant]``) on top.

    A per-joint table in ``overrides`` changes the named joints only: the others keep
    ``params``' value (a list, by ``joint_names``, or a table), else the URDF's.
    """
    out = {**params, **overrides}
    for key in ("viscous", "coulomb", "armature"):
        base, top = params.get(key), overrides.get(key)
        if isinstance(top, Mapping) and base is not None:
            if not isinstance(base, Mapping):
                base = dict(zip(joint_names, base))
            out[key] = {**base, **top}
    return out


def build(params: Mapping[str, Any], search_dir: Path | None = None) -> "URDFModel":
    """The model of resolved *params*; ``urdf`` is relative to *search_dir* (the config's directory)."""
    path = Path(params["urdf"])
    if not path.is_absolute() and search_dir is not None:
        path = Path(search_dir) / path
    return URDFModel(path, joints=params.get("joints"), gravity=params.get("gravity", (0.0, 0.0, -9.81)),
                     viscous=params.get("viscous"), coulomb=params.get("coulomb"),
                     armature=params.get("armature"), coulomb_width=params.get("coulomb_width", 0.01),
                     link_masses=params.get("link_masses"), shown_path=params["urdf"])


def _unit(joint_type: str) -> tuple[str, str, str]:
    return ("m", "m/s", "N") if joint_type == "prismatic" else ("rad", "rad/s", "N m")


class URDFModel(PlantModel):
    """A fixed-base rigid manipulator from a URDF, vectorised over leading axes.

    Parameters
    ----------
    path : path-like
        The URDF file.
    joints : sequence of str, optional
        Actuated joints, in tree order (default: every movable joint); the
        others are locked at zero.
    gravity : array_like, shape (3,)
        In the base frame, m/s^2.
    viscous, coulomb, armature : sequence of float (one per actuated joint) or mapping of joint name to float, optional
        N m s/rad (N s/m), N m (N), kg m^2 (kg); default (and for the joints
        a mapping does not name) the URDF's ``damping``, ``friction`` and no armature.
    coulomb_width : float
        Velocity scale of the smooth sign, rad/s (m/s).
    link_masses : mapping of str to float, optional
        New masses of named links (their rotational inertia scaled alike).
    shown_path : str, optional
        The path as the config wrote it, for error messages.

    Attributes
    ----------
    urdf_sha256 : str
        The sha256 (hex) of the file's bytes as read (before ``link_masses``).
    """

    time_invariant = True

    def __init__(self, path, joints: Sequence[str] | None = None, gravity=(0.0, 0.0, -9.81),
                 viscous=None, coulomb=None, armature=None, coulomb_width: float = 0.01,
                 link_masses: Mapping[str, float] | None = None, shown_path: str | None = None):
        pin = load_pinocchio()
        path = Path(path)
        shown = shown_path or str(path)
        text, root, self.urdf_sha256 = read_urdf(path, shown, link_masses)
        try:
            with stderr_captured() as said:
                full = pin.buildModelFromXML(text)
        except Exception as exc:  # the URDF parser's own words (it writes them to stderr), in one line
            first = said[0].removeprefix("Error:").split(". ")[0].strip() if said else ""
            msg = first or " ".join(str(exc).split()) or type(exc).__name__
            raise ConfigError(f"Pinocchio cannot read {shown}: {msg}", key="model.urdf") from None
        types = {j.get("name"): j.get("type") for j in root.findall("joint")}
        movable = [full.names[i] for i in range(1, full.njoints)]
        if not movable:
            raise ConfigError(f"{shown} has no revolute, continuous or prismatic joint", key="model.urdf")
        if joints is None:
            chosen = list(movable)
        else:
            chosen = list(joints)
            for name in chosen:
                if name not in movable:
                    why = "is fixed" if types.get(name) == "fixed" else "does not exist"
                    raise ConfigError(f"joint {name!r} {why} in {shown}; its movable joints are "
                                      f"{', '.join(movable)}", key="model.joints")
            in_tree_order = [n for n in movable if n in chosen]
            if in_tree_order != chosen:
                raise ConfigError(f"list the joints in tree order (parents first): {in_tree_order}",
                                  key="model.joints")
        locked = [i for i in range(1, full.njoints) if full.names[i] not in chosen]
        model = pin.buildReducedModel(full, locked, pin.neutral(full)) if locked else full
        nb = model.njoints - 1
        if model.nv != nb:  # pragma: no cover - every URDF joint Pinocchio makes is 1-DoF
            raise ConfigError(f"{shown}: only 1-DoF joints are supported", key="model.urdf")
        model.gravity = pin.Motion(np.asarray(gravity, dtype=float), np.zeros(3))
        names = [model.names[i] for i in range(1, model.njoints)]

        def per_joint(value, key, default):
            if value is None:
                return np.array(default, dtype=float)
            if isinstance(value, Mapping):  # named joints; the others keep the default
                v = np.array(default, dtype=float)
                for name, x in value.items():
                    if name not in names:
                        raise ConfigError(f"{name!r} is not an actuated joint; they are {', '.join(names)}",
                                          key=f"model.{key}.{name}")
                    v[names.index(name)] = x
                return v
            v = np.asarray(value, dtype=float)
            if v.shape != (nb,):
                raise ConfigError(f"expected {nb} entries, one per actuated joint ({', '.join(names)}), "
                                  f"got {len(v)}", key=f"model.{key}")
            return v

        idx_v = [model.joints[i].idx_v for i in range(1, model.njoints)]
        self.viscous = per_joint(viscous, "viscous", np.asarray(model.damping)[idx_v])
        self.coulomb = per_joint(coulomb, "coulomb", np.asarray(model.friction)[idx_v])
        self.armature = per_joint(armature, "armature", np.zeros(nb))
        self.coulomb_width = float(coulomb_width)
        self.gravity = np.array(gravity, dtype=float)
        model.armature = self.armature.copy()
        self.path = path
        self.pin_model = model
        self._pin = pin
        self._pin_data = model.createData()
        self.joint_names = tuple(names)
        self._continuous = [model.joints[i].nq == 2 for i in range(1, model.njoints)]
        self._idx_q = [model.joints[i].idx_q for i in range(1, model.njoints)]

        units = [_unit(types.get(n, "revolute")) for n in names]
        self.n, self.m = 2 * nb, nb
        self.p = self.n
        self.state_names = tuple(f"q_{n}" for n in names) + tuple(f"v_{n}" for n in names)
        self.state_units = tuple(u[0] for u in units) + tuple(u[1] for u in units)
        self.input_names = tuple(f"tau_{n}" for n in names)
        self.input_units = tuple(u[2] for u in units)
        self.output_names, self.output_units = self.state_names, self.state_units

        from . import tree_kernels  # imports numba; compiled once, then loaded from numba's cache

        self._k = tree_kernels
        self.param_vector = self._tree_params(shown)
        self._shown = shown
        self._check_mass(shown)
        self._check_kernels()

    # -- the tree, from the Pinocchio model -----------------------------------------
    def _tree_params(self, shown: str) -> NDArray:
        from .tree_kernels import tree_params

        pin, model = self._pin, self.pin_model
        data = model.createData()
        q0 = pin.neutral(model)
        pin.computeJointJacobians(model, data, q0)
        parents, kinds, axes, Rs, ps, ms, hs, Ios = [], [], [], [], [], [], [], []
        for i in range(1, model.njoints):
            # (linear, angular); a robot of one joint gets its 6 x 1 Jacobian as a vector
            S = np.reshape(pin.getJointJacobian(model, data, i, pin.LOCAL), (6, model.nv))[:, model.joints[i].idx_v]
            lin, ang = S[:3], S[3:]
            if np.linalg.norm(ang) > 0 and np.linalg.norm(lin) == 0:
                kinds.append(0)
                axes.append(ang / np.linalg.norm(ang))
            elif np.linalg.norm(lin) > 0 and np.linalg.norm(ang) == 0:
                kinds.append(1)
                axes.append(lin / np.linalg.norm(lin))
            else:  # pragma: no cover - helical joints are not in URDF
                raise ConfigError(f"{shown}: joint {model.names[i]!r} ({model.joints[i].shortname()}) "
                                  f"is neither a rotation nor a translation", key="model.urdf")
            parents.append(model.parents[i] - 1)
            M = model.jointPlacements[i]
            Rs.append(np.array(M.rotation))
            ps.append(np.array(M.translation))
            Y = model.inertias[i]
            m, c, Ic = float(Y.mass), np.array(Y.lever), np.array(Y.inertia)
            ms.append(m)
            hs.append(m * c)
            Ios.append(Ic + m * (c @ c * np.eye(3) - np.outer(c, c)))
        return tree_params(parents, kinds, np.array(axes), Rs, ps, ms, hs, Ios,
                           self.viscous, self.coulomb, self.armature, self.gravity, self.coulomb_width)

    def _check_mass(self, shown: str) -> None:
        """A ConfigError if ``M(q)`` is singular (a joint moves no mass) at zero or random positions."""
        rng = np.random.default_rng(0)
        for k in range(4):
            theta = np.zeros(self.m) if k == 0 else rng.uniform(-math.pi, math.pi, self.m)
            M = self.mass_matrix(theta)
            eig, vec = np.linalg.eigh(M)
            if not eig[0] > 1e-12 * max(eig[-1], 1e-300):
                worst = [self.joint_names[i] for i in np.flatnonzero(np.abs(vec[:, 0]) > 0.1)]
                raise ConfigError(f"{shown}: the joint-space inertia is singular at q = {theta.round(3).tolist()}: "
                                  f"joint {', '.join(worst)} moves no mass (a zero-mass chain)", key="model.urdf")

    def _check_kernels(self) -> None:
        rng = np.random.default_rng(1)
        x = rng.uniform(-2, 2, (3, self.n))
        u = rng.uniform(-1, 1, (3, self.m))
        for name, mine, ref in (("f", self.f, self.pinocchio_f), ("dfdx", self.dfdx, self.pinocchio_dfdx),
                                ("dfdu", self.dfdu, self.pinocchio_dfdu)):
            with np.errstate(all="ignore"):  # extreme parameters overflow both alike (equal_nan below)
                a, b = mine(x, u, 0.0), ref(x, u, 0.0)
                finite = np.abs(b[np.isfinite(b)])
                scale = max(1.0, float(finite.max()) if finite.size else 1.0)
                close = np.allclose(a, b, rtol=_CHECK_RTOL, atol=_CHECK_RTOL * scale, equal_nan=True)
            if not close:
                raise ModelError(f"{self._shown}: the compiled tree dynamics ({name}) disagree with Pinocchio's "
                                 f"by {np.abs(a - b).max():.3g}: this URDF has a feature they do not model")

    # -- Pinocchio, row by row: the reference ----------------------------------------
    def _q_pin(self, theta: NDArray) -> NDArray:
        q = np.empty(self.pin_model.nq)
        for i, (cont, iq) in enumerate(zip(self._continuous, self._idx_q)):
            if cont:
                q[iq], q[iq + 1] = math.cos(theta[i]), math.sin(theta[i])
            else:
                q[iq] = theta[i]
        return q

    def _rows(self, x, u):
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        X = np.broadcast_to(x, shape + (self.n,)).reshape(-1, self.n)
        U = np.broadcast_to(u, shape + (self.m,)).reshape(-1, self.m)
        return shape, X, U

    def _effort(self, v, u):
        tau = u - self.viscous * v
        slope = self.viscous.copy()
        if (self.coulomb != 0).any():
            s = np.tanh(v / self.coulomb_width)
            tau = tau - self.coulomb * s
            slope = slope + self.coulomb / self.coulomb_width * (1 - s * s)
        return tau, slope

    def mass_matrix(self, theta: NDArray) -> NDArray:
        """``M(q)`` by Pinocchio's CRBA (armature included), shape (m, m), at one position ``theta`` (m,)."""
        M = self._pin.crba(self.pin_model, self._pin_data, self._q_pin(np.asarray(theta, dtype=float)))
        return np.triu(M) + np.triu(M, 1).T

    def kinetic_energy(self, x: NDArray) -> NDArray:
        """``(1/2) v' M(q) v``, J, by Pinocchio, shape (...)."""
        x = np.asarray(x, dtype=float)
        X = x.reshape(-1, self.n)
        nb = self.m
        out = np.array([0.5 * r[nb:] @ self.mass_matrix(r[:nb]) @ r[nb:] for r in X])
        return out.reshape(x.shape[:-1])

    def pinocchio_f(self, x, u, t):
        """``f`` by Pinocchio's ABA, one row at a time."""
        pin, model, data, nb = self._pin, self.pin_model, self._pin_data, self.m
        shape, X, U = self._rows(x, u)
        out = np.empty((X.shape[0], self.n))
        for r in range(X.shape[0]):
            v = X[r, nb:]
            tau, _ = self._effort(v, U[r])
            out[r, :nb] = v
            out[r, nb:] = pin.aba(model, data, self._q_pin(X[r, :nb]), v, tau)
        return out.reshape(shape + (self.n,))

    def _pin_derivatives(self, x, u):
        pin, model, data, nb = self._pin, self.pin_model, self._pin_data, self.m
        shape, X, U = self._rows(x, u)
        A = np.zeros((X.shape[0], self.n, self.n))
        B = np.zeros((X.shape[0], self.n, self.m))
        A[:, :nb, nb:] = np.eye(nb)
        for r in range(X.shape[0]):
            v = X[r, nb:]
            tau, slope = self._effort(v, U[r])
            dq, dv, Minv = pin.computeABADerivatives(model, data, self._q_pin(X[r, :nb]), v, tau)
            Minv = np.triu(Minv) + np.triu(Minv, 1).T
            A[r, nb:, :nb] = dq
            A[r, nb:, nb:] = dv - Minv * slope  # d(tau)/dv = -diag(slope)
            B[r, nb:] = Minv
        return shape, A, B

    def pinocchio_dfdx(self, x, u, t):
        """``dfdx`` by Pinocchio's analytic ABA derivatives, one row at a time."""
        shape, A, _ = self._pin_derivatives(x, u)
        return A.reshape(shape + (self.n, self.n))

    def pinocchio_dfdu(self, x, u, t):
        """``dfdu`` by Pinocchio's analytic ABA derivatives, one row at a time."""
        shape, _, B = self._pin_derivatives(x, u)
        return B.reshape(shape + (self.n, self.m))

    # -- the protocol: the compiled kernels over all rows ------------------------------
    def _call(self, kernel, x, u, trailing):
        shape, X, U = self._rows(x, u)
        X, U = np.array(X, order="C"), np.array(U, order="C")  # writable: numba's signature wants it
        out = np.empty((X.shape[0],) + trailing)
        kernel(X, U, 0.0, self.param_vector, out)
        return out.reshape(shape + trailing)

    def f(self, x: NDArray, u: NDArray, t: float) -> NDArray:
        return self._call(self._k.tree_f, x, u, (self.n,))

    def dfdx(self, x: NDArray, u: NDArray, t: float) -> NDArray:
        return self._call(self._k.tree_dfdx, x, u, (self.n, self.n))

    def dfdu(self, x: NDArray, u: NDArray, t: float) -> NDArray:
        return self._call(self._k.tree_dfdu, x, u, (self.n, self.m))

    def g(self, x: NDArray, t: float) -> NDArray:
        return np.array(x, dtype=float, copy=True)

    def dgdx(self, x: NDArray, t: float) -> NDArray:
        x = np.asarray(x)
        return np.broadcast_to(np.eye(self.n), x.shape[:-1] + (self.n, self.n)).copy()

    def compiled_kernels(self):
        """The :class:`~dlqg_cli.models.compiled.ModelKernels` of this robot."""
        from .compiled import ModelKernels, identity_g

        k = self._k
        return ModelKernels(self.n, self.m, self.p, k.tree_f, identity_g, k.tree_dfdx, k.tree_dfdu,
                            np.array(self.param_vector), np.zeros(1))
