"""The linearize stage: the Jacobians along the trajectory, its dataset table and the stage function."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .base import Data, StageResult, as_input, model_names
from .trajectory import NOMINAL, T_NODES, TIME, Y_NOMINAL, Trajectory

if TYPE_CHECKING:
    from ..config import Config

__all__ = ["Linearization", "DATASETS", "linearize"]

DATASETS: dict[str, Data] = {
    **TIME, **NOMINAL, **Y_NOMINAL, "t_nodes": Data(T_NODES.shape, optional=True, increasing=True, units="s",
                                                    description=T_NODES.description),
    # J rows: the N intervals, or with a computation delay the 2N parts of the switching grid
    "t_grid": Data(("J", "G"), units="s", description="times of each interval's Jacobian grid (nodes and midpoints)"),
    "x_grid": Data(("J", "G", "n"), units="state", description="the nominal state on the Jacobian grid"),
    "A": Data(("J", "G", "n", "n"), description="state Jacobian df/dx on the Jacobian grid"),
    "B": Data(("J", "G", "n", "m"), description="input Jacobian df/du on the Jacobian grid"),
    "C": Data(("N", "p", "n"), description="output Jacobian dg/dx at t_0 .. t_N-1"),
}

#: What the linearize stage needs of a trajectory.
NEEDS = ("t_samples", "u_nominal", "x_nodes")


class Linearization(StageResult):
    """The linearize stage's result: ``A``, ``B`` on the Jacobian grid and ``C`` at the samples.

    Datasets: those of :class:`~dlqg_cli.stages.trajectory.Trajectory`, and
    ``t_grid`` (J, G) s, ``x_grid`` (J, G, n), ``A`` (J, G, n, n),
    ``B`` (J, G, n, m), ``C`` (N, p, n); ``G = 2 j + 1`` grid points per
    interval (``j`` = attribute ``jacobian_substeps``). ``J = N``, or with a
    computation delay (attribute ``delay``, from ``design.delay``) ``2 N``: the
    parts ``[t_k, t_k + delay]``, ``[t_k + delay, t_k+1]`` of the switching grid,
    and ``x_nodes`` the nominal's response to the delayed input.
    """

    STAGE = "linearize"
    DATASETS = DATASETS


def linearize(cfg: "Config", traj: Trajectory, *, command: str = "") -> Linearization:
    """The linearize stage in memory: the model's Jacobians along ``traj``.

    Parameters
    ----------
    cfg : Config
        Must agree with the config ``traj`` was made with (keys it was given
        by ``--set`` are taken over, see :func:`dlqg_cli.stages.inputs.agree`).
    traj : Trajectory

    Returns
    -------
    Linearization

    Raises
    ------
    ArtifactError
        ``traj`` does not fit ``cfg``, or its shapes are inconsistent.
    """
    from ..budget import check_budget
    from ..config import check_delay
    from ..errors import ArtifactError
    from ..linearize import estimate_linearize
    from ..linearize import linearize as jacobians
    from .inputs import agree, provenance_attrs

    cfg = agree(traj, "optimize", cfg, NEEDS, dims="nm")
    model = cfg.design_model()
    s = int(traj.attr("substeps"))
    t, u, xn = traj["t_samples"], traj["u_nominal"], traj["x_nodes"]
    N = t.size - 1
    tau = cfg.design.delay
    # a delay doubles the Jacobian grid (two parts per interval)
    check_budget(estimate_linearize(N * (2 if tau else 1), cfg.linearize.substeps, cfg.n, cfg.m, cfg.p), cfg.budget)
    if u.shape != (N, cfg.m) or xn.shape != (N * s + 1, cfg.n):
        raise ArtifactError(traj.label, f"inconsistent shapes: t_samples {t.shape}, u_nominal {u.shape}, "
                                        f"x_nodes {xn.shape} with substeps={s}")
    check_delay(tau, t, cfg.design.method)  # a time-optimal T is known only now
    lin = jacobians(model, t, u, xn, s, cfg.linearize.substeps, delay=tau)
    if lin.x_nodes is not None:  # the response to the delayed input (docs/mathematics.md 5.8)
        xn = lin.x_nodes
    data = {
        "t_samples": t, "t_nodes": traj["t_nodes"] if "t_nodes" in traj else None,
        "u_nominal": u, "x_nominal": xn[::s], "x_nodes": xn, "y_nominal": lin.y_nominal,
        "t_grid": lin.t_grid, "x_grid": lin.x_grid, "A": lin.A, "B": lin.B, "C": lin.C,
    }
    data = {k: v for k, v in data.items() if v is not None}
    names = model_names(model)
    attrs = names | {"substeps": s, "jacobian_substeps": lin.substeps, "nominal_change": lin.nominal_change,
                     "sample_times_equidistant": bool(np.allclose(np.diff(t), np.diff(t)[0]))} \
        | ({"delay": tau} if tau else {}) | provenance_attrs(cfg)
    out = Linearization(data=data, attrs=attrs, units=Linearization.table_units(names, data),
                        config_toml=cfg.to_toml(), dims=(cfg.n, cfg.m, cfg.p),
                        descriptions=Linearization.table_descriptions(), inputs=(as_input(traj),),
                        command=command, core=lin)
    out.check_finite()
    return out
