"""The export's part of a design for a computation delay or the current estimator (docs/mathematics.md 5.8).

:func:`timing_tables` reads the timed law's arrays from a design artifact into the fields
of :class:`~.tables.ControllerTables`; :func:`timed_readme` states the law for the .mat and
JSON files (the C is :mod:`.c99_timed`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .. import __version__
from ..artifacts import Artifact
from ..checks import frozen

if TYPE_CHECKING:
    from .tables import ControllerTables

__all__ = ["timing_tables", "timed_readme"]


def timing_tables(art: Artifact) -> dict:
    """The timed law's tables of a delayed or current-estimator design (empty for the paper's predictor).

    The fields are :func:`~dlqg_cli.stages.design.timing_fields`; their shapes and finiteness are
    the design schema's, checked when the artifact was read.
    """
    from ..stages.design import TIMING, timing_fields

    return {k: frozen(np.asarray(v, dtype=float)) if k in TIMING else v for k, v in timing_fields(art).items()}


def timed_readme(tables: ControllerTables, layout: str) -> str:
    """:func:`~.tables.readme_text` of the timed law (module docstring)."""
    if layout == "matlab":
        ix = lambda a, dims: f"{a}({dims}k)"  # noqa: E731
        loop = "for k = 1:N  (MATLAB index k is sample k-1 at time t_samples(k))"
        idx = "Time is the LAST index: L(:,:,k) is the gain of sample k-1; u_nominal(:,k), y_nominal(:,k)."
    else:
        ix = lambda a, dims: f"{a}[k]"  # noqa: E731
        loop = "for k = 0 .. N-1  (sample k at time t_samples[k])"
        idx = "Time is the FIRST index: L[k] is the m x n gain of sample k; u_nominal[k], y_nominal[k]."
    u0, y0 = ix("u_nominal", ":,"), ix("y_nominal", ":,")
    L, Lu, H, A, G1, G2, K, C = (ix(a, ":,:,") for a in ("L", "Lu", "H", "Phi_minus_HC", "Gamma1", "Gamma2", "K",
                                                          "C"))
    lines = [
        f"Digital LQG compensator exported by dlqg {__version__} from {tables.source.name} "
        f"(method {tables.method or '?'}, {tables.estimator} estimator, computation delay {tables.delay!r} s): "
        f"{tables.sampling_text()}, n = {tables.n} states, m = {tables.m} inputs, "
        f"p = {tables.p} outputs.",
        idx,
        "xhat is the predicted deviation dxhat_k of the state from its nominal x0(t_k); du_prev the deviation of "
        "the input written at the previous sample.",
        "state_names, state_units, input_names, ... (where the design has them): one entry per state, input "
        "or output, in the order of the rows; an empty unit is none.",
        f"Start: xhat = dxhat0, du_prev = 0 (the plant holds u_nominal of sample 0 until its first input).  {loop}:",
        "  y    = the measurement at t_k;   dy = y - " + y0,
        (f"  xu   = xhat + {K} * (dy - {C} * xhat);   the current estimate, with y_k" if tables.current else
         "  xu   = xhat;   the predictor: u_k does not use y_k"),
        f"  u    = {u0} - ({L} * xu + {Lu} * du_prev);",
    ]
    if tables.saturated:
        lines += ["  u    = min(max(u, -u_limit), u_limit);   saturation as configured (simulation.u_limit)"]
    lines += [
        f"  write u at t_k + delay ({tables.delay!r} s after the sample) and hold it until the next is written",
        f"  du   = u - {u0};",
        f"  xhat = {A} * xhat + {G1} * du_prev + {G2} * du + {H} * dy;   du_prev = du;   before t_k+1",
        "Phi_minus_HC = Phi - H C; Gamma1 + Gamma2 = Gamma (the input held on [t_k, t_k + delay) and on the "
        "rest of the interval). After the N samples the compensator ends.",
    ]
    return "\n".join(lines)
