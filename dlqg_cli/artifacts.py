"""HDF5 artifacts: the one module that reads and writes the files stages pass on.

Every artifact carries, as root attributes (docs/mathematics.md, section 7):

``dlqg_stage``       the stage that wrote it (``optimize``, ``linearize``, ...)
``schema_version``   :data:`SCHEMA_VERSION`
``dlqg_version``     the package version
``created``          UTC time, ISO 8601
``config_toml``      the resolved config, as TOML text
``command``          the command line that made it (empty from the library)
``input_paths``, ``input_stages``, ``input_sha256``
                     one entry per input artifact: its path, stage and sha256
``n``, ``m``, ``p``  the model dimensions, checked against the config

Datasets are stacked along their first axis (time or run); large ones are
gzip-compressed. Those with units carry a ``units`` attribute: an array of
strings (HDF5 variable-length UTF-8), one unit per column, i.e. per entry of
the last axis (``x_nominal`` (N+1, n): n units, ``""`` for none), or a single
unit that holds for every entry (``t_samples``: ``["s"]``). A unit may hold
any text, commas included.

Writes are atomic: the file is written under a temporary name in the target
directory and renamed into place, so a failure leaves the previous file
untouched and no temporary file behind. Temporary names say who wrote them,
``.<target>.dlqg-<pid>-<hex>.tmp``: one left by a killed writer (its pid no
longer runs) is removed by the next write of the same target.

:func:`check_output` is the one check of a command's ``-o`` before any work:
not one of its inputs (through symlinks and hard links), not a directory or
a device, in a directory that can be written.
"""

from __future__ import annotations

import contextvars
import datetime as _dt
import hashlib
import io
import json
import os
import re
import secrets
import stat
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import __version__
from .errors import ArtifactError, ConfigError
from .interrupt import committing, forget

__all__ = [
    "SCHEMA_VERSION",
    "Artifact",
    "write_artifact",
    "read_artifact",
    "sha256_file",
    "data_digest",
    "atomic_path",
    "atomic_paths",
    "artifact_bytes",
    "write_text_atomic",
    "check_output",
    "temporary_name",
    "is_temporary_of",
    "remove_stale_temporaries",
    "recorded_as",
]

# 2: the simulate artifact's x_nominal is at the samples (was: at the nodes), x_nodes added
SCHEMA_VERSION = 2
# Datasets above this many elements are gzip-compressed; below it the
# compression header costs more than it saves.
_COMPRESS_ABOVE = 4096
_RESERVED = {"dlqg_stage", "schema_version", "dlqg_version", "created", "config_toml", "command",
             "input_paths", "input_stages", "input_sha256"}


# (real directory, directory to record instead) while `dlqg run` builds in a temporary one
_RECORDED_AS: contextvars.ContextVar[tuple[Path, Path] | None] = contextvars.ContextVar("recorded_as", default=None)


@contextmanager
def recorded_as(real: str | Path, shown: str | Path) -> Iterator[None]:
    """Record input paths under ``real`` as under ``shown`` in what is written meanwhile.

    ``dlqg run`` writes into a temporary directory that is renamed when the
    run is complete; the provenance must name where the inputs will be.
    """
    token = _RECORDED_AS.set((Path(real), Path(shown)))
    try:
        yield
    finally:
        _RECORDED_AS.reset(token)


def _recorded_path(path: Path) -> str:
    alias = _RECORDED_AS.get()
    if alias is not None and path.is_relative_to(alias[0]):
        return str(alias[1] / path.relative_to(alias[0]))
    return str(path)


def data_digest(data: Mapping[str, ArrayLike]) -> str:
    """sha256 of an artifact's numbers: every dataset's name, dtype, shape and bytes, in name order.

    Unlike the file's sha256 it leaves out when and where the file was
    written (``created``, input paths), so an identical re-run has an
    identical digest. The report names its inputs by it; a sweep artifact
    records it for each of its datasets and checks them when read.

    Parameters
    ----------
    data : mapping of str to array_like
        Datasets by name (``Artifact.data``, or one dataset alone).
    """
    h = hashlib.sha256()
    for name in sorted(data):
        value = np.ascontiguousarray(data[name])
        h.update(json.dumps([name, value.dtype.str, list(value.shape)]).encode())
        h.update(value.tobytes())
    return h.hexdigest()


def sha256_file(path: str | Path) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass
class Artifact:
    """An artifact read into memory.

    Attributes
    ----------
    path : Path
    stage : str
    attrs : dict
        Root attributes (strings, numbers, arrays; JSON-encoded values decoded).
    data : dict of str to ndarray
        Every dataset, by its path inside the file (``"runs/cost"``).
    units : dict of str to list of str
        The ``units`` of each dataset that has them: one per column (entry
        of the last axis), or one for every entry (:meth:`column_units`).
    sha256 : str
        Of the file's bytes, for the provenance of what is made from it.
    """

    path: Path
    stage: str
    attrs: dict[str, Any]
    data: dict[str, NDArray]
    units: dict[str, list[str]] = field(default_factory=dict)
    sha256: str = ""

    def column_units(self, name: str) -> list[str]:
        """The unit of each column (entry of the last axis) of dataset ``name``; ``""`` for none."""
        arr = self[name]
        cols = arr.shape[-1] if arr.ndim else 1
        units = self.units.get(name) or [""]
        return list(units) * cols if len(units) == 1 else list(units)

    def __getitem__(self, name: str) -> NDArray:
        try:
            return self.data[name]
        except KeyError:
            raise ArtifactError(self.path, f"missing dataset '{name}'") from None

    def __contains__(self, name: str) -> bool:
        return name in self.data

    def attr(self, name: str) -> Any:
        """A root attribute, or an ArtifactError naming the file."""
        try:
            return self.attrs[name]
        except KeyError:
            raise ArtifactError(self.path, f"missing attribute '{name}'") from None

    @property
    def config_toml(self) -> str:
        return str(self.attrs.get("config_toml", ""))


def _attr_value(value: Any) -> Any:
    if isinstance(value, (list, tuple)) and value and all(isinstance(v, str) for v in value):
        return list(value)  # h5py stores a list of str as a native string array
    if isinstance(value, (dict, list, tuple)) and not _is_flat_numeric(value):
        return "json:" + json.dumps(value, default=_json_default)
    if isinstance(value, (bool, np.bool_)):
        return np.bool_(value)
    return value


def as_read_attr(value: Any) -> Any:
    """``value`` as :func:`read_artifact` returns the attribute written from it."""
    stored = _attr_value(value)
    if isinstance(stored, str) and stored.startswith("json:"):
        return json.loads(stored[5:])
    if isinstance(stored, (list, tuple)) and not all(isinstance(v, str) for v in stored):
        return np.asarray(stored)
    return _decode_attr(stored)


def _is_flat_numeric(value: Any) -> bool:
    return isinstance(value, (list, tuple)) and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
    ) and len(value) > 0


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"cannot store {type(obj).__name__} in an attribute")


def _decode_attr(value: Any) -> Any:
    if isinstance(value, bytes):
        value = value.decode()
    if isinstance(value, str) and value.startswith("json:"):
        return json.loads(value[5:])
    if isinstance(value, np.ndarray) and value.dtype.kind in "OSU":
        return [v.decode() if isinstance(v, bytes) else str(v) for v in value.tolist()]
    if isinstance(value, np.generic):
        return value.item()
    return value


def write_artifact(path: str | Path, stage: str, data: Mapping[str, ArrayLike], **kw: Any) -> Path:
    """Write an artifact atomically (the parameters are those of :func:`artifact_bytes`).

    Returns
    -------
    Path
        The path written.

    Raises
    ------
    NumericalError
        A dataset or attribute the stage's schema wants finite is not: nothing is written.
    ConfigError
        The file cannot be written (a full disk, the file size limit): the old one is kept.
    """
    path = Path(path)
    image = artifact_bytes(stage, data, **kw)
    with atomic_path(path) as tmp, open(tmp, "wb") as out:
        out.write(image)
    return path


def artifact_bytes(
    stage: str,
    data: Mapping[str, ArrayLike],
    *,
    attrs: Mapping[str, Any] | None = None,
    units: Mapping[str, str | Sequence[str]] | None = None,
    config_toml: str = "",
    inputs: Sequence[Artifact] = (),
    command: str = "",
    dims: tuple[int, int, int] | None = None,
    descriptions: Mapping[str, str] | None = None,
) -> Path:
    """An artifact's file, as bytes: built in memory, written by the caller.

    Parameters
    ----------
    stage : str
        The stage name stored as ``dlqg_stage``.
    data : mapping of str to array_like
        Datasets; a ``/`` in a name makes groups.
    attrs : mapping, optional
        Extra root attributes; lists of non-numbers and dicts are stored as
        JSON strings and decoded on reading.
    units : mapping of str to (str or sequence of str), optional
        ``units`` of each named dataset: one unit for every entry (a str), or
        one per column (a sequence as long as the dataset's last axis).
        Stored as an array of strings either way; no units (``""``, or only
        empty strings) store no attribute.
    config_toml : str
        The resolved config.
    inputs : sequence of Artifact
        The artifacts this one was made from (their paths and sha256).
    command : str
        The command line, for provenance.
    dims : (n, m, p), optional
        Model dimensions, checked by readers against their config.
    descriptions : mapping of str to str, optional
        ``description`` attribute of each named dataset: what it is.

    Returns
    -------
    bytes
        The HDF5 file.

    Raises
    ------
    NumericalError
        A dataset or attribute the stage's schema wants finite is not
        (:func:`~dlqg_cli.schema.check_finite_output`).
    """
    import h5py

    attrs = dict(attrs or {})
    clash = _RESERVED & attrs.keys()
    if clash:
        raise ValueError(f"reserved attribute names: {sorted(clash)}")
    from .schema import check_finite_output

    check_finite_output(stage, data, attrs)
    # Built in memory, to be written as plain bytes: HDF5 failing to write (a full disk, EFBIG under `ulimit -f`)
    # leaves its objects undisposable, and the interpreter crashes at exit; a failed os.write is one OSError.
    image = io.BytesIO()
    with h5py.File(image, "w") as f:
        f.attrs["dlqg_stage"] = stage
        f.attrs["schema_version"] = SCHEMA_VERSION
        f.attrs["dlqg_version"] = __version__
        f.attrs["created"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        f.attrs["config_toml"] = config_toml
        f.attrs["command"] = command
        f.attrs["input_paths"] = [_recorded_path(a.path) for a in inputs] or [""]
        f.attrs["input_stages"] = [a.stage for a in inputs] or [""]
        f.attrs["input_sha256"] = [a.sha256 for a in inputs] or [""]
        if dims is not None:
            f.attrs["n"], f.attrs["m"], f.attrs["p"] = dims
        for key, value in attrs.items():
            if value is not None:
                f.attrs[key] = _attr_value(value)
        for name, value in data.items():
            arr = np.asarray(value)
            if arr.dtype.kind == "U":
                arr = arr.astype(h5py.string_dtype())
            elif arr.dtype.kind not in "biuf":
                raise TypeError(f"dataset {name!r}: cannot store dtype {arr.dtype}")
            big = arr.size > _COMPRESS_ABOVE and arr.ndim > 0
            ds = f.create_dataset(name, data=arr, compression="gzip" if big else None, shuffle=big)
            unit = _units_attribute(name, arr, units.get(name) if units else None)
            if unit is not None:
                ds.attrs.create("units", unit, dtype=h5py.string_dtype())
            if descriptions and descriptions.get(name):
                ds.attrs["description"] = descriptions[name]
        _attach_dimensions(f, stage, attrs)
    return image.getvalue()


def _attach_dimensions(f: Any, stage: str, attrs: Mapping[str, Any]) -> None:
    """Name every axis of every dataset by an HDF5 dimension scale, with its coordinate.

    netCDF readers (``xarray.open_dataset(path, engine="h5netcdf")``) then see named
    dimensions (:func:`~dlqg_cli.schema.dimension_names`) whose coordinates are the
    sampling instants, the node times, the state, input and output names, ... The
    coordinates are root datasets named after their dimension
    (:data:`~dlqg_cli.schema.COORDINATES`, or ``<dataset>_dim<i>`` for an axis the schema
    does not name: :func:`~dlqg_cli.schema.is_coordinate`); :func:`read_artifact` leaves
    them out of :attr:`Artifact.data`, which holds what the stage wrote.
    """
    import h5py

    from .schema import COORDINATES, dimension_names

    datasets: list[Any] = []
    f.visititems(lambda name, obj: datasets.append(obj) if isinstance(obj, h5py.Dataset) else None)
    scales: dict[str, Any] = {}
    for ds in datasets:
        name = ds.name.lstrip("/")
        delayed = isinstance(attrs.get("delay"), (int, float)) and attrs.get("delay", 0) > 0
        for axis, dim in enumerate(dimension_names(stage, name, ds.shape, delayed)):
            scale = scales.get(dim)
            if scale is not None and scale.shape != (ds.shape[axis],):  # never for a valid artifact
                dim = f"{name.replace('/', '_')}_dim{axis}"
                scale = None
            if scale is None:
                if dim in f and f[dim].shape == (ds.shape[axis],):  # a dataset of the stage's own (the sweep's point)
                    scale = f[dim]
                else:
                    values = _coordinate(f, dim, ds.shape[axis], attrs)
                    scale = f.create_dataset(dim, data=values)
                    scale.attrs["description"] = COORDINATES.get(dim, f"index along axis {axis} of {name}")
                    if values.dtype.kind == "f":  # the times
                        scale.attrs.create("units", np.array(["s"], dtype=object), dtype=h5py.string_dtype())
                scale.make_scale(dim)
                scales[dim] = scale
            if scale.name != ds.name:  # (a coordinate of the stage's own is its dimension's scale)
                ds.dims[axis].attach_scale(scale)


def _coordinate(f: Any, dim: str, size: int, attrs: Mapping[str, Any]) -> NDArray:
    """The values of dimension ``dim`` (of ``size``): times, names, else 0 .. size - 1."""
    import h5py

    t = np.asarray(f["t_samples"][()]) if "t_samples" in f else None
    names = {"state": "state_names", "input": "input_names", "output": "output_names", "method": "methods"}
    values: Any = None
    from .schema import COORDINATE_DATASETS

    if dim in COORDINATE_DATASETS and COORDINATE_DATASETS[dim] in f:
        values = f[COORDINATE_DATASETS[dim]][()]
    elif dim == "sample":
        values = t
    elif dim == "interval" and t is not None:
        values = t[:-1]
    elif dim == "subinterval" and "t_grid" in f:
        values = f["t_grid"][:, 0]
    elif dim == "node":
        if "t_nodes" in f:
            values = f["t_nodes"][()]
        elif t is not None and "substeps" in attrs:
            s = int(attrs["substeps"])
            frac = np.arange(s) / s
            values = np.append((t[:-1, None] + frac * np.diff(t)[:, None]).ravel(), t[-1])
    elif dim.removesuffix("_col") in ("augmented", "cost_variable"):
        state, inputs = attrs.get("state_names"), attrs.get("input_names")
        if state is not None and inputs is not None:
            held = [f"{u} (held)" for u in map(str, inputs)]
            more = list(map(str, inputs)) if dim.startswith("cost_variable") else []
            values = np.array([*map(str, state), *held, *more], dtype=object)
            if values.size == size:
                return values.astype(h5py.string_dtype())
    elif dim.removesuffix("_col") in names:
        values = attrs.get(names[dim.removesuffix("_col")])
        if values is not None:
            values = np.array([str(v) for v in values], dtype=object)
            if values.size == size:
                return values.astype(h5py.string_dtype())
    values = None if values is None else np.asarray(values)
    if values is None or values.shape != (size,):
        return np.arange(size, dtype=np.int64)
    return values


def _units_attribute(name: str, arr: NDArray, unit: str | Sequence[str] | None) -> NDArray | None:
    """The ``units`` attribute of dataset ``name``: a 1-D array of str, or None for no units."""
    if unit is None:
        return None
    texts = [unit] if isinstance(unit, str) else [str(u) for u in unit]
    if not any(texts):
        return None
    cols = arr.shape[-1] if arr.ndim else 1
    if len(texts) not in (1, cols):
        raise ValueError(f"dataset {name!r}: {len(texts)} units for {cols} columns (give 1 or {cols})")
    return np.array(texts, dtype=object)


def _read_units(path: Path, name: str, value: Any) -> list[str]:
    """A ``units`` attribute as a list of str (a scalar string is one unit, for every entry)."""
    if isinstance(value, bytes):
        value = value.decode()
    if isinstance(value, str):
        return [value]
    if isinstance(value, np.ndarray) and value.ndim == 1 and value.dtype.kind in "OSU":
        out = [v.decode() if isinstance(v, bytes) else v for v in value.tolist()]
        if all(isinstance(u, str) for u in out):
            return out
    raise ArtifactError(path, f"dataset '{name}' has a 'units' attribute of {type(value).__name__}, "
                              "expected an array of strings")


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it into place on success.

    On any exception the temporary file is removed and ``path`` is left as
    it was. The directory is created if needed; failing to create it or to
    write is a :class:`ConfigError` naming ``path`` (a bad ``-o``).
    Temporaries of ``path`` left by writers that no longer run are removed.
    """
    check_output(path)  # before Path(): "dir/" keeps the slash that says a directory
    path = Path(path)
    tmp = _temporary_for(path)
    try:
        yield tmp
        _fsync_file(tmp)  # the data must be on disk before the name is, or a crash can leave an empty file
        with committing(path):  # not after a Ctrl-C, even one the code it landed in swallowed
            os.replace(tmp, path)
        _fsync_directory(path.parent)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise ConfigError(_write_failure(exc), source=_recorded_path(path)) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextmanager
def atomic_paths(paths: Sequence[str | Path], *, final: bool = False) -> Iterator[list[Path]]:
    """Yield a temporary beside each of ``paths``; rename them into place together on success.

    The outputs of one command are replaced together or not at all: the
    renames are one commit (:func:`dlqg_cli.interrupt.committing`), not begun
    after a Ctrl-C or SIGTERM and not interrupted between two of them;
    ``final`` says these are the command's last outputs (a signal during the
    commit is then deferred, not raised). A temporary the caller removed
    removes its target instead: an output of the last run that this one
    does not make (the sweep of no point draws no figure).
    On any exception every temporary is removed and the targets are left as
    they were; failing to write is a :class:`ConfigError` naming the target.
    """
    paths = [Path(p) for p in paths]
    tmps: list[Path] = []
    try:
        for path in paths:
            check_output(path)
            tmps.append(_temporary_for(path))
        shown = paths[0]
        try:
            yield list(tmps)
            for path, tmp in zip(paths, tmps):
                shown = path
                if tmp.exists():
                    _fsync_file(tmp)
            with committing(*paths, final=final):
                for path, tmp in zip(paths, tmps):
                    if tmp.exists():
                        os.replace(tmp, path)
                    else:
                        path.unlink(missing_ok=True)
            for directory in {p.parent for p in paths}:
                _fsync_directory(directory)
        except OSError as exc:
            raise ConfigError(_write_failure(exc), source=_recorded_path(shown)) from None
    finally:
        for tmp in tmps:
            tmp.unlink(missing_ok=True)
        forget(*tmps)  # written into by atomic_path (a figure), but only the targets are outputs


def _temporary_for(path: Path) -> Path:
    """A new temporary beside ``path`` (closed), its directory made and the stale temporaries of
    ``path`` removed; failing is a :class:`ConfigError` naming ``path``."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_temporaries(path)
        tmp, fd = _create_temporary(path)
    except OSError as exc:
        raise ConfigError(f"cannot write here: {exc.strerror or exc}", source=str(path)) from None
    os.close(fd)
    return tmp


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDWR)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_failure(exc: OSError) -> str:
    """One line for a failed write: what the system said, and that nothing was replaced."""
    import errno

    what = exc.strerror or str(exc)
    if exc.errno == errno.EFBIG:
        what += " (the file size limit, `ulimit -f`)"
    return f"cannot write: {what}; nothing was replaced"


def temporary_name(path: str | Path, pid: int | None = None) -> str:
    """A fresh temporary name for ``path``: ``.<name>.dlqg-<pid>-<hex>.tmp``.

    The pid lets a later writer tell a leftover of a killed process from a
    write in progress.
    """
    pid = os.getpid() if pid is None else pid
    return f".{Path(path).name}.dlqg-{pid}-{secrets.token_hex(4)}.tmp"


def _temporary_pattern(path: Path) -> re.Pattern[str]:
    return re.compile(re.escape(f".{path.name}.dlqg-") + r"(\d+)-[0-9a-f]+\.tmp")


def is_temporary_of(name: str, path: str | Path) -> bool:
    """Whether the file name ``name`` is a temporary that :func:`temporary_name` made for ``path``."""
    return _temporary_pattern(Path(path)).fullmatch(name) is not None


def _pid_alive(pid: int) -> bool:
    """Whether process ``pid`` still runs: a zombie (killed, its parent gone, not yet reaped) does not.

    A container whose init does not reap orphans keeps a killed worker as a
    zombie for ever, and ``kill(pid, 0)`` succeeds on a zombie.
    """
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    except OverflowError:
        return False
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read()
    except OSError:  # no /proc (not Linux), or it ended meanwhile: trust kill()
        return True
    state = stat[stat.rfind(b")") + 2 : stat.rfind(b")") + 3]  # the name may hold spaces and ')'
    return state not in (b"Z", b"X")


def remove_stale_temporaries(path: str | Path) -> list[Path]:
    """Remove the temporaries of ``path`` whose writer no longer runs.

    Only names made by :func:`temporary_name` for this very target are
    touched; a file or a directory (``dlqg run`` builds one) alike. Returns
    what was removed.
    """
    import shutil

    path = Path(path)
    pattern = _temporary_pattern(path)
    removed = []
    try:
        entries = list(os.scandir(path.parent))
    except OSError:
        return removed
    for entry in entries:
        match = pattern.fullmatch(entry.name)
        if match is None or _pid_alive(int(match.group(1))):
            continue
        try:
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(entry.path)
            else:
                os.unlink(entry.path)
            removed.append(Path(entry.path))
        except OSError:  # another writer removed it first, or it is not ours to remove
            pass
    return removed


def _create_temporary(path: Path) -> tuple[Path, int]:
    """A new hidden file beside ``path``, mode 0o666 less the umask (as open() would make it).

    mkstemp would make it 0600, and changing the umask to read it is not
    thread-safe; O_EXCL with a random name is what mkstemp does anyway.
    """
    for _ in range(100):
        tmp = path.parent / temporary_name(path)
        try:
            return tmp, os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name beside {path}")


def _ends_with_separator(text: str) -> bool:
    return text.endswith(os.sep) or bool(os.altsep and text.endswith(os.altsep))


def check_output(
    output: str | Path,
    inputs: Iterable[str | Path] = (),
    *,
    kind: str = "file",
    suggest: str = "",
) -> Path:
    """Check a command's output path before any work is done.

    Parameters
    ----------
    output : str or Path
        What ``-o`` named.
    inputs : iterable of path
        The command's inputs (its config, its artifacts). ``output`` must not
        be any of them, compared by device and inode, so a symlink or a hard
        link to an input is caught too.
    kind : {"file", "directory"}
        What the command writes at ``output``.
    suggest : str
        For ``kind="file"``: the file name to suggest when ``output`` ends in
        a slash (a directory), e.g. ``"trajectory.h5"``.

    Returns
    -------
    Path

    Raises
    ------
    ConfigError
        Naming ``output``: it ends with a slash (a file is written; ``-o
        DIR/`` is refused, not guessed), it is an input, it exists and is not
        a regular file (a directory, a device, a FIFO, a socket: a rename
        would replace it), or its directory cannot be written.
    """
    text = str(output)
    if not text.strip():
        raise ConfigError(f"empty, expected a {kind} name", key="-o")
    path = Path(output)
    if kind == "file" and _ends_with_separator(text):
        hint = f" (e.g. -o {text}{suggest})" if suggest else ""
        raise ConfigError(f"ends with '{os.sep}' so names a directory, expected a file name{hint}", source=text)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise ConfigError(f"cannot write here: {exc.strerror or exc}", source=text) from None
    if st is not None:
        for inp in inputs:
            try:
                ist = os.stat(inp)
            except OSError:
                continue
            if (ist.st_dev, ist.st_ino) == (st.st_dev, st.st_ino):
                raise ConfigError(f"is also an input of this command ({inp}): writing it would destroy it",
                                  source=text)
        if kind == "file" and stat.S_ISDIR(st.st_mode):
            raise ConfigError("is a directory, expected a file name", source=text)
        if kind == "directory" and not stat.S_ISDIR(st.st_mode):
            raise ConfigError("exists and is not a directory, expected a directory for the results",
                              source=text)
        if kind == "file" and not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"exists and is not a regular file ({_file_type(st.st_mode)}): "
                              "refusing to replace it", source=text)
    _check_directory_writable(path.parent, text)  # a file, or a directory swapped in, is made there
    return path


def _file_type(mode: int) -> str:
    for test, name in ((stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def _check_directory_writable(directory: Path, shown: str) -> None:
    """Raise unless a file can be created in ``directory`` (or where it would be made).

    The nearest existing ancestor must be a directory in which a file can be
    created: probed by creating and removing one, which (unlike os.access)
    also holds for root and for read-only file systems.
    """
    probe = directory
    while True:
        try:
            st = os.stat(probe)
            break
        except FileNotFoundError:
            if probe.parent == probe:
                raise ConfigError("cannot write here: no existing parent directory", source=shown) from None
            probe = probe.parent
        except OSError as exc:
            raise ConfigError(f"cannot write here: {exc.strerror or exc}", source=shown) from None
    if not stat.S_ISDIR(st.st_mode):
        raise ConfigError(f"cannot write here: {probe} is not a directory", source=shown)
    name = probe / temporary_name("probe")
    try:
        fd = os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError as exc:
        raise ConfigError(f"cannot write here: {probe}: {exc.strerror or exc}", source=shown) from None
    os.close(fd)
    try:
        os.unlink(name)
    except OSError:
        pass


def _fsync_directory(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # not every platform opens directories
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write a text file atomically (see :func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def _stage_help(stage: str) -> str:
    return f"'{stage}' (made by `dlqg {stage}`)"


def _input_mode(path: Path) -> int:
    """The file type of an input, through symlinks; an error naming what is wrong if there is none."""
    import errno

    try:
        return os.stat(path).st_mode
    except FileNotFoundError:
        if path.is_symlink():
            raise ArtifactError(path, f"is a symbolic link to {os.readlink(path)}, which does not exist") from None
        raise ArtifactError(path, "no such file") from None
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise ArtifactError(path, "is a loop of symbolic links (each points on to the next), not a file") from None
        raise ArtifactError(path, f"cannot be read: {exc.strerror or exc}") from None


def read_artifact(
    path: str | Path,
    stage: str | Iterable[str],
    require: Sequence[str] = (),
) -> Artifact:
    """Read and check an artifact.

    Parameters
    ----------
    path : str or Path
    stage : str or iterable of str
        The stage(s) accepted.
    require : sequence of str
        Datasets that must be present.

    Raises
    ------
    ArtifactError
        Naming the file: missing, not HDF5, truncated, not a dlqg artifact,
        wrong stage, other schema version, or a required dataset missing.
    """
    import h5py

    path = Path(path)
    stages = (stage,) if isinstance(stage, str) else tuple(stage)
    mode = _input_mode(path)
    if stat.S_ISDIR(mode):
        raise ArtifactError(path, "is a directory, expected an HDF5 artifact")
    if not stat.S_ISREG(mode):  # opening a FIFO would block
        raise ArtifactError(path, "is not a regular file (a device, FIFO or socket), expected an HDF5 artifact")
    try:
        if not h5py.is_hdf5(path):
            raise ArtifactError(path, "not an HDF5 file")
        data: dict[str, NDArray] = {}
        units: dict[str, str] = {}
        with h5py.File(path, "r") as f:
            attrs = {}
            for k, v in f.attrs.items():
                try:
                    attrs[k] = _decode_attr(v)
                except (ValueError, UnicodeDecodeError) as exc:  # a "json:" value that is not JSON
                    raise ArtifactError(path, f"attribute '{k}' cannot be decoded ({exc})") from None
            found = attrs.get("dlqg_stage")
            if found is None:
                raise ArtifactError(path, "not a dlqg artifact (no dlqg_stage attribute)")
            if not isinstance(found, str):
                raise ArtifactError(path, f"attribute 'dlqg_stage' is {found!r}, expected a stage name")
            if found not in stages:
                article = "an" if found[:1] in "aeiou" else "a"
                raise ArtifactError(
                    path,
                    f"is {article} '{found}' artifact, expected " + " or ".join(_stage_help(s) for s in stages),
                )
            version = attrs.get("schema_version")
            if not isinstance(version, int) or isinstance(version, bool):
                raise ArtifactError(path, f"attribute 'schema_version' is {version!r}, expected an integer")
            if version > SCHEMA_VERSION:
                raise ArtifactError(
                    path, f"attribute 'schema_version' is {version}, newer than this dlqg reads ({SCHEMA_VERSION}): upgrade dlqg"
                )
            if version < SCHEMA_VERSION:
                raise ArtifactError(
                    path, f"attribute 'schema_version' is {version}, older than this dlqg reads ({SCHEMA_VERSION}): re-run the stage"
                )

            from .schema import is_coordinate

            def visit(name: str, obj: Any) -> None:
                if isinstance(obj, h5py.Dataset) and is_coordinate(name) and h5py.h5ds.is_scale(obj.id):
                    return  # a coordinate of the named dimensions (_attach_dimensions), not the stage's data
                if isinstance(obj, h5py.Dataset):
                    value = obj[()]
                    if obj.dtype.kind in "OS":
                        value = np.array(obj.asstr()[()])
                    data[name] = value
                    if "units" in obj.attrs:
                        units[name] = _read_units(path, name, obj.attrs["units"])

            f.visititems(visit)
    except ArtifactError:
        raise
    except (OSError, KeyError, RuntimeError, ValueError) as exc:
        raise ArtifactError(path, f"truncated or corrupt HDF5 file ({exc})") from None
    for name in require:
        if name not in data:
            raise ArtifactError(path, f"missing dataset '{name}'")
    from .schema import validate

    validate(path, found, attrs, data, units)
    return Artifact(path=path, stage=found, attrs=attrs, data=data, units=units, sha256=sha256_file(path))
