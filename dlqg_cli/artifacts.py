"""HDF5 artifacts: the one module that reads and writes the files stages pass on.

Every artifact carries, as root attributes (SPEC section 7):

``dlqg_stage``       the stage that wrote it (``optimize``, ``linearize``, ...)
``schema_version``   :data:`SCHEMA_VERSION`
``dlqg_version``     the package version
``created``          UTC time, ISO 8601
``config_toml``      the resolved config, as TOML text
``command``          the command line that made it (empty from the library)
``input_paths``, ``input_stages``, ``input_sha256``
                     one entry per input artifact: its path, stage and sha256
``n``, ``m``, ``p``  the model dimensions, checked against the config

Datasets are stacked along their first axis (time or run) and carry a
``units`` attribute where they have units; large ones are gzip-compressed.

Writes are atomic: the file is written under a temporary name in the target
directory and renamed into place, so a failure leaves the previous file
untouched and no temporary file behind.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import secrets
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import __version__
from .errors import ArtifactError, ConfigError

__all__ = [
    "SCHEMA_VERSION",
    "Artifact",
    "write_artifact",
    "read_artifact",
    "sha256_file",
    "atomic_path",
    "write_text_atomic",
]

# 2: the simulate artifact's x_nominal is at the samples (was: at the nodes), x_nodes added
SCHEMA_VERSION = 2
# Datasets above this many elements are gzip-compressed; below it the
# compression header costs more than it saves.
_COMPRESS_ABOVE = 4096
_RESERVED = {"dlqg_stage", "schema_version", "dlqg_version", "created", "config_toml", "command",
             "input_paths", "input_stages", "input_sha256"}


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
    units : dict of str to str
    sha256 : str
        Of the file's bytes, for the provenance of what is made from it.
    """

    path: Path
    stage: str
    attrs: dict[str, Any]
    data: dict[str, NDArray]
    units: dict[str, str] = field(default_factory=dict)
    sha256: str = ""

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


def write_artifact(
    path: str | Path,
    stage: str,
    data: Mapping[str, ArrayLike],
    *,
    attrs: Mapping[str, Any] | None = None,
    units: Mapping[str, str] | None = None,
    config_toml: str = "",
    inputs: Sequence[Artifact] = (),
    command: str = "",
    dims: tuple[int, int, int] | None = None,
) -> Path:
    """Write an artifact atomically.

    Parameters
    ----------
    path : str or Path
        Target file; its directory is created if needed.
    stage : str
        The stage name stored as ``dlqg_stage``.
    data : mapping of str to array_like
        Datasets; a ``/`` in a name makes groups.
    attrs : mapping, optional
        Extra root attributes; lists of non-numbers and dicts are stored as
        JSON strings and decoded on reading.
    units : mapping of str to str, optional
        ``units`` attribute of each named dataset.
    config_toml : str
        The resolved config.
    inputs : sequence of Artifact
        The artifacts this one was made from (their paths and sha256).
    command : str
        The command line, for provenance.
    dims : (n, m, p), optional
        Model dimensions, checked by readers against their config.

    Returns
    -------
    Path
        The path written.
    """
    import h5py

    path = Path(path)
    attrs = dict(attrs or {})
    clash = _RESERVED & attrs.keys()
    if clash:
        raise ValueError(f"reserved attribute names: {sorted(clash)}")
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs["dlqg_stage"] = stage
        f.attrs["schema_version"] = SCHEMA_VERSION
        f.attrs["dlqg_version"] = __version__
        f.attrs["created"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        f.attrs["config_toml"] = config_toml
        f.attrs["command"] = command
        f.attrs["input_paths"] = [str(a.path) for a in inputs] or [""]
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
            if units and units.get(name):
                ds.attrs["units"] = units[name]
    return path


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it into place on success.

    On any exception the temporary file is removed and ``path`` is left as
    it was. The directory is created if needed; failing to create it or to
    write is a :class:`ConfigError` naming ``path`` (a bad ``-o``).
    """
    if str(path).endswith(os.sep) or Path(path).is_dir():
        raise ConfigError("is a directory, expected a file name", source=str(path))
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp, fd = _create_temporary(path)
    except OSError as exc:
        raise ConfigError(f"cannot write here: {exc.strerror or exc}", source=str(path)) from None
    os.close(fd)
    try:
        yield tmp
        # the data must be on disk before the name is, or a crash can leave an empty file
        fd = os.open(tmp, os.O_RDWR)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
        _fsync_directory(path.parent)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise ConfigError(f"cannot write: {exc}", source=str(path)) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _create_temporary(path: Path) -> tuple[Path, int]:
    """A new hidden file beside ``path``, mode 0o666 less the umask (as open() would make it).

    mkstemp would make it 0600, and changing the umask to read it is not
    thread-safe; O_EXCL with a random name is what mkstemp does anyway.
    """
    for _ in range(100):
        tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}.tmp"
        try:
            return tmp, os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name beside {path}")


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
    if not path.exists():
        raise ArtifactError(path, "no such file")
    if path.is_dir():
        raise ArtifactError(path, "is a directory, expected an HDF5 artifact")
    try:
        if not h5py.is_hdf5(path):
            raise ArtifactError(path, "not an HDF5 file")
        data: dict[str, NDArray] = {}
        units: dict[str, str] = {}
        with h5py.File(path, "r") as f:
            attrs = {k: _decode_attr(v) for k, v in f.attrs.items()}
            found = attrs.get("dlqg_stage")
            if found is None:
                raise ArtifactError(path, "not a dlqg artifact (no dlqg_stage attribute)")
            if found not in stages:
                article = "an" if found[:1] in "aeiou" else "a"
                raise ArtifactError(
                    path,
                    f"is {article} '{found}' artifact, expected " + " or ".join(_stage_help(s) for s in stages),
                )
            version = attrs.get("schema_version")
            if not isinstance(version, int):
                raise ArtifactError(path, f"bad schema_version {version!r}")
            if version > SCHEMA_VERSION:
                raise ArtifactError(
                    path, f"schema version {version} is newer than this dlqg reads ({SCHEMA_VERSION}): upgrade dlqg"
                )
            if version < SCHEMA_VERSION:
                raise ArtifactError(
                    path, f"schema version {version} is older than this dlqg reads ({SCHEMA_VERSION}): re-run the stage"
                )

            def visit(name: str, obj: Any) -> None:
                if isinstance(obj, h5py.Dataset):
                    value = obj[()]
                    if obj.dtype.kind in "OS":
                        value = np.array(obj.asstr()[()])
                    data[name] = value
                    if "units" in obj.attrs:
                        units[name] = _decode_attr(obj.attrs["units"])

            f.visititems(visit)
    except ArtifactError:
        raise
    except (OSError, KeyError, RuntimeError, ValueError) as exc:
        raise ArtifactError(path, f"truncated or corrupt HDF5 file ({exc})") from None
    for name in require:
        if name not in data:
            raise ArtifactError(path, f"missing dataset '{name}'")
    return Artifact(path=path, stage=found, attrs=attrs, data=data, units=units, sha256=sha256_file(path))
