"""The sweep's outputs: the ``sweep`` artifact, its markdown table and its figure.

One row of the artifact per point (in point order), one column per method
for the per-method results, and one dataset per swept key under ``grid/``.
Shards and merged sweeps use the same layout: :func:`read_sweep` turns an
artifact back into records, which is how ``sweep-merge`` joins shards.

Every sweep artifact records, when it is written, the digest of each dataset
(root attribute ``datasets_sha256``) and of each attribute its records depend
on (``attributes_sha256``: :data:`DIGESTED_ATTRIBUTES`), and :func:`read_sweep`
checks them: a value changed afterwards, even a finite, plausible one, is
refused naming the file and the dataset. The digest of a dataset is the
:func:`~dlqg_cli.artifacts.data_digest` of that dataset alone
(its name, dtype, shape and bytes), strings taken as numpy unicode so that
what is written and what is read back hash alike.
"""

from __future__ import annotations

import json
import math
from collections import Counter
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..artifacts import Artifact, artifact_bytes, atomic_paths, data_digest
from ..errors import ArtifactError
from .grid import Grid, toml_value
from .tasks import MethodResult

__all__ = ["SweepTable", "write_sweep", "read_sweep", "table_header", "table_rows", "summary_lines",
           "ChangedArtifactError", "DIGESTED_ATTRIBUTES", "digests", "check_digests", "value_digest"]

#: The root attributes the records depend on (not when, where or by which command the file was made).
DIGESTED_ATTRIBUTES = ("config_toml", "dlqg_version", "methods", "runs", "seed", "grid", "grid_keys", "shard",
                       "points_total")


class ChangedArtifactError(ArtifactError):
    """A sweep artifact's dataset or attribute no longer matches the digest recorded when it was written."""


@dataclass
class SweepTable:
    """The results of (a shard of) a sweep.

    Attributes
    ----------
    grid : Grid
    points : list of int
        The point numbers this table holds, increasing.
    methods : tuple of str
    results : dict
        :class:`MethodResult` by (point, method), for every pair.
    runs, seed : int
    config_toml : str
        The resolved base config (before the grid is applied).
    shard : (int, int)
        ``(I, K)``; ``(1, 1)`` for a whole sweep.
    """

    grid: Grid
    points: list[int]
    methods: tuple[str, ...]
    results: dict[tuple[int, str], MethodResult]
    runs: int
    seed: int
    config_toml: str
    shard: tuple[int, int] = (1, 1)
    #: Where it was read from or written to; None while only in memory.
    path: Path | None = field(default=None, compare=False)

    def rows(self) -> list[list[MethodResult]]:
        """The records point by point: one list per point, one :class:`MethodResult` per method."""
        return [[self.results[(i, m)] for m in self.methods] for i in self.points]

    def point_ok(self, i: int) -> bool:
        return any(self.results[(i, m)].ok for m in self.methods)

    @property
    def complete(self) -> bool:
        """Every point has a result from at least one method (what ``dlqg sweep`` exits 0 for)."""
        return all(self.point_ok(i) for i in self.points)

    def records(self) -> list[dict[str, Any]]:
        """One dict per (point, method), in point order: the swept keys' values, then ``method``,
        ``ok``, ``segments``, ``final_time``, ``predicted``, ``mc_mean``, ``mc_se``, ... (the
        :class:`MethodResult` fields; ``point`` is the point's number in the grid)."""
        out = []
        for row in self.rows():
            for r in row:
                out.append({**dict(zip(self.grid.keys, self.grid.point(r.point))), **r.to_json()})
        return out

    def to_dataframe(self) -> Any:
        """:meth:`records` as a ``pandas.DataFrame`` (pandas is not a dependency of dlqg: install it)."""
        try:
            import pandas
        except ImportError:
            raise ImportError("SweepTable.to_dataframe needs pandas (pip install pandas); "
                              "records() gives the same table as dicts") from None
        return pandas.DataFrame.from_records(self.records())

    def summary(self) -> list[str]:
        """How many results there are and why the others failed, as ``dlqg sweep`` prints it."""
        return summary_lines(self)

    def __repr__(self) -> str:
        where = f", path={str(self.path)!r}" if self.path is not None else ""
        shard = "" if self.shard == (1, 1) else f", shard={self.shard[0]}/{self.shard[1]}"
        failed = sum(1 for r in self.results.values() if not r.ok)
        return (f"SweepTable(keys={list(self.grid.keys)}, points={len(self.points)}, "
                f"methods={list(self.methods)}, runs={self.runs}, failed={failed}{shard}{where})")

    def to_artifact(self, path: str | Path, *, command: str = "", figure: bool = True) -> "SweepTable":
        """Write the sweep artifact at ``path`` and its ``.md`` table and ``.png`` figure beside it,
        together (:func:`write_sweep`; ``figure=False`` writes no figure).

        Returns
        -------
        SweepTable
            This table with :attr:`path` set.
        """
        write_sweep(self, path, command=command, figure=figure)
        return dataclasses.replace(self, path=Path(path))

    @classmethod
    def from_artifact(cls, path: str | Path) -> "SweepTable":
        """Read and check a sweep artifact (:func:`read_sweep`: its digests included)."""
        return read_sweep(path)[0]

    @classmethod
    def from_read(cls, art: Artifact) -> "SweepTable":
        """The table of a sweep :class:`~dlqg_cli.artifacts.Artifact` already read (its digests checked)."""
        return _table(art)


def _grid_column(values: list[Any]) -> np.ndarray:
    """A swept key's values as numbers where they are numbers (scalars or equal-length arrays), else TOML text."""
    def real(v: Any) -> bool:
        return isinstance(v, (int, float)) and not isinstance(v, bool)

    if all(real(v) for v in values):
        return np.array(values, dtype=float)
    if all(isinstance(v, list) and v and all(real(x) for x in v) for v in values) and len({len(v) for v in values}) == 1:
        return np.array(values, dtype=float)
    return np.array([toml_value(v) for v in values], dtype=str)


def write_sweep(table: SweepTable, output: str | Path, *, command: str = "", figure: bool = True,
                final: bool = False) -> dict[str, Path]:
    """Write ``output`` (the artifact), ``<stem>.md`` and ``<stem>.png`` beside it, together.

    The three are built under temporary names and renamed into place in one
    commit (:func:`~dlqg_cli.artifacts.atomic_paths`): an interrupt or a
    failure before it leaves the previous three, after it all three are new.
    A sweep of no points removes the previous figure; ``figure=False`` leaves
    the .png alone.
    ``final``: these are the command's last outputs (a signal during the
    commit is deferred).
    """
    output = Path(output)
    rows = table.rows()
    grab = lambda attr, dtype=float: np.array([[getattr(r, attr) for r in row] for row in rows],  # noqa: E731
                                              dtype=dtype).reshape(len(rows), len(table.methods))
    first = [next((r for r in row if r.segments), row[0]) for row in rows]  # point-level numbers
    data: dict[str, Any] = {
        "point": np.array(table.points, dtype=np.int64),
        "segments": np.array([r.segments for r in first], dtype=np.int64),
        "final_time": np.array([r.final_time for r in first], dtype=float),
        "predicted_cost": grab("predicted"), "mc_mean_cost": grab("mc_mean"), "mc_standard_error": grab("mc_se"),
        "ok": grab("ok", bool), "exit_code": grab("exit_code", np.int64), "stage": grab("stage", str),
        "reason": grab("reason", str), "seconds": grab("seconds"),
        # the worst window of the structure analysis (the same for every method designed at a point)
        "sigma_reachability": grab("sigma_reachability"), "sigma_reconstructibility": grab("sigma_reconstructibility"),
    }
    for a, key in enumerate(table.grid.keys):
        data[f"grid/{key}"] = _grid_column([table.grid.point(i)[a] for i in table.points])
    attrs = {"methods": list(table.methods), "runs": table.runs, "seed": table.seed, "grid": table.grid.to_json(),
             "grid_keys": list(table.grid.keys), "shard": f"{table.shard[0]}/{table.shard[1]}",
             "points_total": table.grid.size}
    units = {"final_time": "s", "seconds": "s", f"grid/{'trajectory.sample_time'}": "s"}
    datasets_sha256, attributes_sha256 = digests(data, attrs | {"config_toml": table.config_toml,
                                                                "dlqg_version": __version__})
    attrs |= {"datasets_sha256": datasets_sha256, "attributes_sha256": attributes_sha256}
    image = artifact_bytes("sweep", data, attrs=attrs, units={k: v for k, v in units.items() if k in data},
                           config_toml=table.config_toml, command=command)
    md, png = output.with_suffix(".md"), output.with_suffix(".png")
    drawn = figure and bool(table.points)  # (a shard of more shards than points has none)
    with atomic_paths([output, md, png] if figure else [output, md], final=final) as tmps:
        tmps[0].write_bytes(image)
        tmps[1].write_text(markdown(table))
        if drawn:
            from .figure import figure

            figure(table, tmps[2])
        elif figure:
            tmps[2].unlink()  # the previous sweep's figure is not this one's
    written = {"sweep": output, "table": md}
    if drawn:
        written["figure"] = png
    return written


def read_sweep(path: str | Path) -> tuple[SweepTable, Artifact]:
    """A sweep artifact back as a :class:`SweepTable` (exact: the records' floats as stored).

    Raises
    ------
    ArtifactError
        Naming the file: not a sweep artifact this dlqg reads, or one that
        records no digests (written by an older dlqg).
    ChangedArtifactError
        Naming the file and the dataset or attribute changed since it was written.
    """
    art = read_artifact_sweep(path)
    return _table(art), art


#: The datasets every sweep artifact has.
REQUIRED = ("point", "segments", "final_time", "predicted_cost", "mc_mean_cost", "mc_standard_error", "ok",
            "exit_code", "stage", "reason", "seconds")


def _table(art: Artifact) -> SweepTable:
    """The records of a sweep artifact read (its required datasets and digests checked)."""
    for name in REQUIRED:
        if name not in art:
            raise ArtifactError(art.path, f"missing dataset '{name}'")
    check_digests(art)
    try:
        grid = Grid.from_json(art.attr("grid"))
        methods = tuple(art.attr("methods"))
        shard = tuple(int(v) for v in str(art.attr("shard")).split("/"))
        points = [int(i) for i in art["point"]]
        results = {}
        for row, i in enumerate(points):
            for col, m in enumerate(methods):
                results[(i, m)] = MethodResult(
                    point=i, method=m, ok=bool(art["ok"][row, col]), stage=str(art["stage"][row, col]),
                    reason=str(art["reason"][row, col]), exit_code=int(art["exit_code"][row, col]),
                    segments=int(art["segments"][row]), final_time=float(art["final_time"][row]),
                    predicted=float(art["predicted_cost"][row, col]), mc_mean=float(art["mc_mean_cost"][row, col]),
                    mc_se=float(art["mc_standard_error"][row, col]), seconds=float(art["seconds"][row, col]),
                    **{k: float(art[k][row, col]) for k in ("sigma_reachability", "sigma_reconstructibility")
                       if k in art})
    except ArtifactError:
        raise
    except (ValueError, KeyError, IndexError, TypeError, json.JSONDecodeError) as exc:
        raise ArtifactError(art.path, f"not a sweep artifact this dlqg reads ({type(exc).__name__}: {exc})") from None
    return SweepTable(grid=grid, points=points, methods=methods, results=results, runs=int(art.attr("runs")),
                      seed=int(art.attr("seed")), config_toml=art.config_toml, shard=(shard[0], shard[1]),
                      path=art.path)


def read_artifact_sweep(path: str | Path) -> Artifact:
    from ..artifacts import read_artifact

    return read_artifact(path, "sweep", REQUIRED)


def _canonical(value: Any) -> np.ndarray:
    """A dataset as it hashes: strings as numpy unicode (h5py reads them back as objects)."""
    arr = np.asarray(value)
    return arr.astype(str) if arr.dtype.kind in "OU" else arr


def _attribute_text(value: Any) -> np.ndarray:
    """An attribute as it hashes: its JSON text (the same before writing and after reading back)."""
    plain = lambda v: v.item() if isinstance(v, np.generic) else v.tolist()  # noqa: E731
    return np.array(json.dumps(value, sort_keys=True, default=plain))


def value_digest(name: str, value: Any) -> str:
    """The sha256 of a JSON-able value (an attribute, a checkpoint record) under ``name``."""
    return data_digest({name: _attribute_text(value)})


def digests(data: dict[str, Any], attrs: dict[str, Any]) -> tuple[dict[str, str], dict[str, str]]:
    """The sha256 of every dataset and of each of :data:`DIGESTED_ATTRIBUTES` present, by name."""
    return ({name: data_digest({name: _canonical(v)}) for name, v in sorted(data.items())},
            {name: value_digest(name, attrs[name]) for name in DIGESTED_ATTRIBUTES if name in attrs})


def check_digests(art: Artifact) -> None:
    """Raise unless every dataset and digested attribute of ``art`` matches the digest recorded at writing."""
    recorded = {kind: art.attrs.get(f"{kind}_sha256") for kind in ("datasets", "attributes")}
    if all(v is None for v in recorded.values()):
        shard = art.attrs.get("shard", "I/K")
        raise ArtifactError(art.path, "records no digests of its results (written by an older dlqg), so a change "
                                      "to them could not be detected: re-run the `dlqg sweep` that made it "
                                      f"(shard {shard})")
    for kind, found in recorded.items():
        if not (isinstance(found, dict) and all(isinstance(v, str) for v in found.values())):
            what = "is missing" if found is None else "is not a table of digests"
            raise ChangedArtifactError(art.path, f"attribute '{kind}_sha256' {what} "
                                                 "(the file was changed after it was written)")
    now = dict(zip(("datasets", "attributes"), digests(art.data, art.attrs)))
    for kind, label in (("datasets", "dataset"), ("attributes", "attribute")):
        made, seen = recorded[kind], now[kind]
        for name in sorted(made.keys() | seen.keys()):
            if name not in seen:
                what = "is missing"
            elif name not in made:
                what = "has no recorded digest"
            elif seen[name] != made[name]:
                what = "does not match its recorded digest"
            else:
                continue
            raise ChangedArtifactError(art.path, f"{label} '{name}' {what} (the file was changed after it was written)")


def table_header(table: SweepTable) -> list[str]:
    return [*table.grid.keys, "N", "t_f [s]", "method", "predicted cost", "MC true cost ± SE",
            "worst sigma (reach, recon)", "status"]


def _status(r: MethodResult, reason: bool = True) -> str:
    if r.ok:
        return "ok"
    return f"failed in {r.stage} (exit {r.exit_code})" + (f": {r.reason}" if reason else "")


def table_rows(table: SweepTable, reasons: bool = True) -> list[list[str]]:
    """One row per (point, method): the swept values, N, t_f, the costs and the status (with the reason)."""
    out = []
    for row in table.rows():
        for r in row:
            values = [toml_value(v) for v in table.grid.point(r.point)]
            n = str(r.segments) if r.segments else ""
            tf = f"{r.final_time:.5g}" if math.isfinite(r.final_time) else ""
            pred = f"{r.predicted:.5g}" if math.isfinite(r.predicted) else ""
            mc = f"{r.mc_mean:.5g} ± {r.mc_se:.2g}" if r.ok else ""
            sigma = (f"{r.sigma_reachability:.2g}, {r.sigma_reconstructibility:.2g}"
                     if math.isfinite(r.sigma_reachability) else "")
            out.append([*values, n, tf, r.method, pred, mc, sigma, _status(r, reasons)])
    return out


def summary_lines(table: SweepTable) -> list[str]:
    """How many (point, method) results there are, and why the others failed (grouped)."""
    records = [r for row in table.rows() for r in row]
    failed = [r for r in records if not r.ok]
    empty = [i for i in table.points if not table.point_ok(i)]
    lines = [f"{len(records) - len(failed)} of {len(records)} (point, method) results; {len(failed)} failed"
             + (f"; {len(empty)} of {len(table.points)} points have no result" if empty else "")]
    why = Counter((r.stage, r.exit_code, r.reason) for r in failed)
    for (stage, code, reason), count in why.most_common():
        lines.append(f"{count} x failed in {stage} (exit {code}): {reason}")
    return lines


#: How a sweep's table begins: an existing .md beside -o that does not is the user's, never replaced.
TABLE_TITLE = "# Sweep of "


def markdown(table: SweepTable) -> str:
    """The table as markdown (nothing in it depends on timing: a resumed sweep writes the same bytes)."""
    header = table_header(table)
    shard = "" if table.shard == (1, 1) else f", shard {table.shard[0]}/{table.shard[1]}"
    lines = [f"{TABLE_TITLE}{', '.join(table.grid.keys)} ({table.runs} runs per point and method{shard})", "",
             "| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    lines += ["| " + " | ".join(c.replace("|", "\\|") for c in row) + " |" for row in table_rows(table)]
    lines += ["", *summary_lines(table)]
    return "\n".join(lines) + "\n"
