"""The compensator as a MATLAB ``.mat`` file, time as the LAST index.

The arrays of :meth:`~.tables.ControllerTables.arrays`, the dimensions,
the sample time and a ``readme`` char variable stating the update law, in
MATLAB's layout: ``L`` is ``m x n x N`` and ``L(:,:,k)`` is ``L_{k-1}``;
vectors over time are ``dim x N`` (``t_samples`` is ``1 x (N+1)``);
constant vectors are columns. The names and units of the states, inputs and
outputs (``state_names``, ``state_units``, ...) are ``1 x n`` cell arrays of
char (``c.state_units{2}``), one entry per column, an empty char for no unit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..artifacts import atomic_path
from .tables import LABELS, TIME_FIRST, ControllerTables, readme_text

__all__ = ["mat_arrays", "write_mat"]


def _matlab_layout(name: str, a: NDArray) -> NDArray:
    a = np.asarray(a, dtype=float)
    if name in TIME_FIRST:
        if a.ndim == 1:
            return a.reshape(1, -1)  # a row over time
        return np.ascontiguousarray(np.moveaxis(a, 0, -1))
    if a.ndim == 1:
        return a.reshape(-1, 1)  # a column vector
    return a


def _cell(texts: list[str]) -> NDArray:
    """A ``1 x len`` cell array of char (an object array is what ``savemat`` writes as a cell)."""
    out = np.empty((1, len(texts)), dtype=object)
    for i, t in enumerate(texts):
        out[0, i] = str(t)
    return out


def mat_arrays(tables: ControllerTables) -> dict[str, object]:
    """The variables of the .mat file, in MATLAB's layout."""
    out: dict[str, object] = {k: _matlab_layout(k, v) for k, v in tables.arrays().items()}
    out |= {"N": float(tables.N), "n": float(tables.n), "m": float(tables.m), "p": float(tables.p),
            "sample_time": float(tables.sample_time), "readme": readme_text(tables, "matlab")}
    out |= {k: _cell(tables.names[k]) for k in LABELS if k in tables.names}
    if tables.timed:
        out["estimator"] = tables.estimator
    return out


def write_mat(tables: ControllerTables, path: str | Path) -> Path:
    """Write the .mat file atomically (MATLAB 5 format, uncompressed: exact doubles)."""
    from scipy.io import savemat

    path = Path(path)
    with atomic_path(path) as tmp:
        savemat(str(tmp), mat_arrays(tables), appendmat=False, format="5", oned_as="column")
    return path
