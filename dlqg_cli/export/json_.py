"""The compensator as JSON, for any other language: the .mat file's content, time FIRST.

The same arrays as :mod:`.matlab` (:meth:`~.tables.ControllerTables.arrays`)
as nested lists in the artifact's layout, ``L[k][i][j]`` (what C, Python and
most languages index), with the dimensions, the sample time, the names and
units, and a ``readme`` stating the update law. Floats are written as their
shortest exact decimal, so they read back to the same doubles.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..artifacts import write_text_atomic
from .tables import LABELS, ControllerTables, readme_text

__all__ = ["json_document", "write_json"]


def json_document(tables: ControllerTables) -> dict[str, object]:
    """The JSON content: the same arrays as the .mat file, time first, as nested lists."""
    doc: dict[str, object] = {
        "format": "dlqg-controller", "format_version": 1, "layout": "time-first",
        "readme": readme_text(tables, "time-first"),
        "N": tables.N, "n": tables.n, "m": tables.m, "p": tables.p, "sample_time": tables.sample_time,
    }
    doc |= {k: np.asarray(v, dtype=float).tolist() for k, v in tables.arrays().items()}
    doc |= {k: list(tables.names[k]) for k in LABELS if k in tables.names}
    if tables.timed:
        doc["estimator"] = tables.estimator
    return doc


def write_json(tables: ControllerTables, path: str | Path) -> Path:
    """Write the JSON file atomically; floats are written as their shortest exact decimal."""
    return write_text_atomic(path, json.dumps(json_document(tables), indent=1, allow_nan=False) + "\n")
