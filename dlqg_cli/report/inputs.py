"""The artifacts a report is made from: read, sorted by role, and checked before any file is written.

Every dataset and attribute a figure or a summary row uses is checked when it
is read, by the stage's schema (:mod:`dlqg_cli.schema`: shape against the
artifact's own dimensions, finite values, at least one run), so that a corrupt
but well-formed artifact is an :class:`~dlqg_cli.errors.ArtifactError` naming
the file and the dataset (exit 3), never an exception from deep inside numpy
or matplotlib.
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


def collect_inputs(paths: Sequence[str | Path | Artifact]) -> ReportInputs:
    """Read the artifacts (or take them, read already), sort them by role and check what the report uses.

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
        art = path if isinstance(path, Artifact) else read_artifact(path, _STAGES)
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
    return inputs


def check_same_run(inputs: ReportInputs) -> None:
    """Raise unless the artifacts belong to one run (by their sha256 provenance)."""
    c = inputs.closed
    if inputs.design is not None and inputs.design.sha256 not in c.attrs.get("input_sha256", []):
        raise ArtifactError(inputs.design.path, f"is not the design {c.path} was simulated with (sha256 differs)")
    if inputs.open is not None and inputs.open.attrs.get("input_sha256") != c.attrs.get("input_sha256"):
        raise ArtifactError(inputs.open.path, f"was simulated with another design than {c.path}")
    if inputs.trajectory is not None:
        tr = inputs.trajectory
        if c.attrs.get("delay"):  # the nominal is the plan's response to the delayed input: the plan must agree
            same = all(tr[k].shape == c[k].shape and np.array_equal(tr[k], c[k]) for k in ("t_samples", "u_nominal")) \
                and np.array_equal(tr["x_nodes"][0], c["x_nodes"][0])
        else:
            same = tr["x_nodes"].shape == c["x_nodes"].shape and np.array_equal(tr["x_nodes"], c["x_nodes"])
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
