"""The stages as file-to-file functions: where artifacts meet the numerical core.

Each function takes a validated :class:`~dlqg_cli.config.Config`, reads its
input artifacts, checks that they fit the config, calls the pure numerical
function of its stage and writes one artifact atomically. None of them
prints; progress goes through an optional callback.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from .artifacts import Artifact, read_artifact, write_artifact
from .config import Config
from .errors import ArtifactError

__all__ = ["linearize_file", "read_input", "column_units"]

Progress = Callable[..., None] | None


def column_units(units: Sequence[str]) -> str:
    """One ``units`` attribute for a stacked vector: the unit, or one per column."""
    units = list(units)
    return units[0] if len(set(units)) == 1 else ", ".join(u or "-" for u in units)


def read_input(
    path: str | Path,
    stage: str,
    cfg: Config,
    require: Sequence[str],
    dims: str = "nmp",
) -> Artifact:
    """Read an input artifact and check that it was made for the config's model.

    ``dims`` lists which of n, m, p must agree (a trajectory has no outputs).
    """
    art = read_artifact(path, stage, require)
    have = {k: int(art.attr(k)) for k in dims}
    want = {k: getattr(cfg, k) for k in dims}
    if have != want:
        fmt = lambda d: ", ".join(f"{k}={v}" for k, v in d.items())  # noqa: E731
        raise ArtifactError(art.path, f"was made for a model with {fmt(have)}, but {cfg.source} has {fmt(want)}")
    if cfg.trajectory is not None and "substeps" in art.attrs:
        if int(art.attrs["substeps"]) != cfg.trajectory.substeps:
            raise ArtifactError(
                art.path,
                f"was made with substeps={art.attrs['substeps']}, but {cfg.source} has "
                f"trajectory.substeps={cfg.trajectory.substeps}: re-run the earlier stages",
            )
    return art


def linearize_file(cfg: Config, trajectory: str | Path, output: str | Path, *, command: str = "") -> Path:
    """``dlqg linearize``: A0, B0 on the design grid and C0 at the samples, along a trajectory.

    Parameters
    ----------
    cfg : Config
    trajectory : path
        An ``optimize`` artifact.
    output : path
        The ``linearize`` artifact to write.
    """
    from .linearize import linearize

    traj = read_input(trajectory, "optimize", cfg, ("t_samples", "u_nominal", "x_nodes"), dims="nm")
    model = cfg.design_model()
    s = int(traj.attr("substeps"))
    t, u, xn = traj["t_samples"], traj["u_nominal"], traj["x_nodes"]
    N = t.size - 1
    if u.shape != (N, cfg.m) or xn.shape != (N * s + 1, cfg.n):
        raise ArtifactError(traj.path, f"inconsistent shapes: t_samples {t.shape}, u_nominal {u.shape}, "
                                       f"x_nodes {xn.shape} with substeps={s}")
    lin = linearize(model, t, u, xn, s)
    su, iu, ou = model.state_units, model.input_units, model.output_units
    data = {
        "t_samples": t, "t_nodes": traj["t_nodes"] if "t_nodes" in traj else None,
        "u_nominal": u, "x_nominal": xn[::s], "x_nodes": xn, "y_nominal": lin.y_nominal,
        "t_grid": lin.t_grid, "x_grid": lin.x_grid, "A": lin.A, "B": lin.B, "C": lin.C,
    }
    units = {
        "t_samples": "s", "t_nodes": "s", "t_grid": "s", "u_nominal": column_units(iu),
        "x_nominal": column_units(su), "x_nodes": column_units(su), "x_grid": column_units(su),
        "y_nominal": column_units(ou),
    }
    return write_artifact(
        output, "linearize", {k: v for k, v in data.items() if v is not None},
        attrs=_names(model) | {"substeps": s, "sample_times_equidistant": bool(np.allclose(np.diff(t), np.diff(t)[0]))},
        units=units, config_toml=cfg.to_toml(), inputs=[traj], command=command,
        dims=(cfg.n, cfg.m, cfg.p),
    )


def _names(model: Any) -> dict[str, list[str]]:
    return {
        "state_names": list(model.state_names), "input_names": list(model.input_names),
        "output_names": list(model.output_names), "state_units": list(model.state_units),
        "input_units": list(model.input_units), "output_units": list(model.output_units),
    }
