"""The artifacts a report is made from: read, sorted by role, and checked before any file is written.

Every dataset and attribute a figure or a summary row uses is checked here, in
one place (shape against the artifact's own dimensions, finite values, at
least one run), so that a corrupt but well-formed artifact is an
:class:`~dlqg_cli.errors.ArtifactError` naming the file and the dataset (exit
3), never an exception from deep inside numpy or matplotlib.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ..artifacts import Artifact, read_artifact
from ..errors import ArtifactError, ConfigError

__all__ = ["ReportInputs", "collect_inputs", "check_same_run", "names", "units", "model_name"]

_STAGES = ("simulate", "design", "optimize", "linearize")


@dataclass
class ReportInputs:
    """The artifacts a report is made from, sorted by role."""

    closed: Artifact
    open: Artifact | None = None
    design: Artifact | None = None
    trajectory: Artifact | None = None

    @property
    def all(self) -> list[Artifact]:
        return [a for a in (self.closed, self.open, self.design, self.trajectory) if a is not None]


#: How a role reads in a message ("two closed artifacts" said nothing).
_ROLE_NAMES = {"closed": "closed-loop simulation", "open": "open-loop simulation",
               "design": "design", "trajectory": "trajectory"}


def collect_inputs(paths: Sequence[str | Path]) -> ReportInputs:
    """Read the artifacts, sort them by role and check what the report uses.

    Raises
    ------
    ArtifactError
        An artifact is unreadable, of a stage a report cannot use, or a
        dataset or attribute the report uses is missing, mis-shaped or not
        finite (the message names the file and the dataset).
    ConfigError
        No closed-loop simulation among them, or two of one role.
    """
    if not paths:
        raise ConfigError("give at least one closed-loop simulation artifact", key="report")
    roles: dict[str, Artifact] = {}
    for path in paths:
        art = read_artifact(path, _STAGES)
        if art.stage == "simulate":
            role = "open" if art.attrs.get("open_loop") else "closed"
        else:
            role = {"design": "design", "optimize": "trajectory", "linearize": None}[art.stage]
        if role is None:
            continue  # a linearization adds nothing the design does not carry
        if role in roles:
            raise ConfigError(f"two {_ROLE_NAMES[role]} artifacts: {roles[role].path} and {art.path}; "
                              "give one of each kind", key="report")
        roles[role] = art
    if "closed" not in roles:
        raise ConfigError("no closed-loop simulation artifact among the inputs (made by `dlqg simulate`)",
                          key="report")
    inputs = ReportInputs(**roles)
    _check_simulation(inputs.closed)
    if inputs.open is not None:
        _check_simulation(inputs.open)
    if inputs.design is not None:
        _check_design(inputs.design)
    if inputs.trajectory is not None:
        _dataset(inputs.trajectory, "x_nodes", (None, _dim(inputs.trajectory, "n")))
    return inputs


def check_same_run(inputs: ReportInputs) -> None:
    """Raise unless the artifacts belong to one run (by their sha256 provenance)."""
    c = inputs.closed
    if inputs.design is not None and inputs.design.sha256 not in c.attrs.get("input_sha256", []):
        raise ArtifactError(inputs.design.path, f"is not the design {c.path} was simulated with (sha256 differs)")
    if inputs.open is not None and inputs.open.attrs.get("input_sha256") != c.attrs.get("input_sha256"):
        raise ArtifactError(inputs.open.path, f"was simulated with another design than {c.path}")
    if inputs.trajectory is not None:
        same = inputs.trajectory["x_nodes"].shape == c["x_nodes"].shape and \
            np.array_equal(inputs.trajectory["x_nodes"], c["x_nodes"])
        if not same:
            raise ArtifactError(inputs.trajectory.path, f"is not the trajectory {c.path} was simulated about")


# -- names and labels ---------------------------------------------------------------


def names(art: Artifact, kind: str, count: int) -> list[str]:
    """``state_names`` etc. (checked to have ``count`` entries), or ``x1, x2, ...``."""
    return list(art.attrs.get(f"{kind}_names") or [f"{kind[0]}{i + 1}" for i in range(count)])


def units(art: Artifact, kind: str, count: int) -> list[str]:
    """``state_units`` etc. (checked to have ``count`` entries), or no units."""
    return list(art.attrs.get(f"{kind}_units") or [""] * count)


def model_name(art: Artifact) -> str:
    """What the plant is called in titles: the artifact's ``model_name``, else the config's ``[model] kind``."""
    name = art.attrs.get("model_name")
    if isinstance(name, str) and name.strip():
        return name.strip()
    import tomllib

    try:
        kind = tomllib.loads(art.config_toml).get("model", {}).get("kind")
    except (tomllib.TOMLDecodeError, ValueError, AttributeError):
        kind = None
    return str(kind) if isinstance(kind, str) and kind else "plant"


# -- checks ---------------------------------------------------------------------------


def _dim(art: Artifact, key: str) -> int:
    value = art.attr(key)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ArtifactError(art.path, f"attribute '{key}' must be a positive integer, got {value!r}")
    return int(value)


def _dataset(art: Artifact, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """The dataset, checked: real numbers of ``shape`` (``None``: any length), all finite."""
    value = art[name]
    if value.dtype.kind not in "biuf":
        raise ArtifactError(art.path, f"dataset '{name}' has dtype {value.dtype}, expected real numbers")
    if value.ndim != len(shape) or any(want is not None and have != want for have, want in zip(value.shape, shape)):
        want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise ArtifactError(art.path, f"dataset '{name}' has shape {value.shape}, expected {want}")
    if not np.all(np.isfinite(value)):
        raise ArtifactError(art.path, f"dataset '{name}' has non-finite entries")
    return value


def _increasing(art: Artifact, name: str) -> np.ndarray:
    t = _dataset(art, name, (None,))
    if t.size < 2 or not np.all(np.diff(t) > 0):
        raise ArtifactError(art.path, f"dataset '{name}' must hold at least two strictly increasing times")
    return t


def _check_names(art: Artifact, kind: str, count: int) -> None:
    for attr in (f"{kind}_names", f"{kind}_units"):
        value = art.attrs.get(attr)
        if value is None:
            continue
        if not isinstance(value, list) or len(value) != count or not all(isinstance(v, str) for v in value):
            raise ArtifactError(art.path, f"attribute '{attr}' must list {count} strings ({kind}s), got {value!r}")


def _check_simulation(art: Artifact) -> None:
    n, m = _dim(art, "n"), _dim(art, "m")
    _check_names(art, "state", n)
    _check_names(art, "input", m)
    _check_names(art, "output", _dim(art, "p"))
    K = _increasing(art, "t_samples").size  # N + 1 samples
    nodes = _increasing(art, "t_nodes").size
    _dataset(art, "x_nodes", (nodes, n))
    _dataset(art, "x_nominal", (K, n))
    _dataset(art, "u_nominal", (K - 1, m))
    _dataset(art, "dx_mean", (K, n))
    _dataset(art, "dx_second_moment", (K, n, n))
    cost = _dataset(art, "runs/cost", (None,))
    R = cost.size
    if R == 0:
        raise ArtifactError(art.path, "dataset 'runs/cost' holds no runs (a report needs at least one)")
    runs = art.attrs.get("runs")
    if runs is not None and (isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs != R):
        raise ArtifactError(art.path, f"attribute 'runs' is {runs!r}, but dataset 'runs/cost' holds {R} runs")
    _dataset(art, "runs/final_error", (R, n))
    _dataset(art, "runs/max_deviation", (R, n))
    _dataset(art, "runs/peak_input", (R, m))
    stored = _dataset(art, "stored/x", (None, nodes, n)).shape[0]
    if stored > R:
        raise ArtifactError(art.path, f"dataset 'stored/x' holds {stored} runs, more than the {R} simulated")
    _dataset(art, "stored/u", (stored, K - 1, m))
    for key in ("mean_cost", "cost_standard_error", "predicted_cost", "z_score"):
        value = art.attrs.get(key)
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float, np.number))):
            raise ArtifactError(art.path, f"attribute '{key}' must be a number, got {value!r}")
    if not np.isfinite(float(art.attr("mean_cost"))):
        raise ArtifactError(art.path, "attribute 'mean_cost' is not finite")
    bound = art.attrs.get("u_max")
    if bound is not None:
        b = np.asarray(bound)
        if b.dtype.kind not in "biuf" or b.shape != (m,):
            raise ArtifactError(art.path, f"attribute 'u_max' must hold {m} numbers, got {bound!r}")


def _check_design(art: Artifact) -> None:
    n, m, p = _dim(art, "n"), _dim(art, "m"), _dim(art, "p")
    for kind, count in (("state", n), ("input", m), ("output", p)):
        _check_names(art, kind, count)
    N = _increasing(art, "t_samples").size - 1
    _dataset(art, "L", (N, m, n))
    _dataset(art, "H", (N, n, p))
