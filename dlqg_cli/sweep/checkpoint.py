"""Checkpoints: every finished (point, method) on disk beside the output, atomically.

The checkpoint of ``sweep.h5`` is the directory ``sweep.h5.checkpoint/``: a
``manifest.json`` saying what sweep it belongs to (the resolved config, the
grid, runs, seed and the dlqg version) and one ``p<point>.<method>.json`` per
finished (point, method), each written under a temporary name and renamed
into place, so a ``kill -9`` at any moment leaves whole records only. Each
record carries the digest of its result (as a sweep artifact does of its
datasets), so one changed on disk later, say in a CI cache, is refused rather
than resumed from. Floats
are stored by ``repr``, which round-trips exactly: a resumed sweep's table
is bit-identical to an uninterrupted one. The directory is removed once the
sweep's artifact is written.
"""

from __future__ import annotations

import json
import shutil
import tomllib
from pathlib import Path
from typing import Any, Iterator

from .. import __version__
from ..artifacts import write_text_atomic
from ..errors import ArtifactError, ConfigError
from .output import ChangedArtifactError, value_digest
from .tasks import MethodResult

__all__ = ["Checkpoint", "checkpoint_dir"]


def checkpoint_dir(output: Path) -> Path:
    """Where the checkpoint of ``output`` lives."""
    return output.with_name(output.name + ".checkpoint")


def _flatten(table: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(table, dict):
        return {prefix: table}
    out: dict[str, Any] = {}
    for key, value in table.items():
        out |= _flatten(value, f"{prefix}.{key}" if prefix else key)
    return out


class Checkpoint:
    """The checkpoint directory of one sweep output.

    Parameters
    ----------
    output : Path
        The sweep artifact the checkpoint belongs to.
    identity : dict
        ``config_toml``, ``grid``, ``runs``, ``seed`` and ``model_files`` (the sha256 of the
        files the model reads, a URDF): what the records' numbers depend on (with the dlqg
        version, added here).
    """

    def __init__(self, output: Path, identity: dict[str, Any]):
        self.path = checkpoint_dir(output)
        self.identity = dict(identity) | {"dlqg_version": __version__}

    @property
    def manifest(self) -> Path:
        return self.path / "manifest.json"

    def exists(self) -> bool:
        return self.path.exists()

    def check(self) -> None:
        """Refuse a checkpoint made by another sweep (exit 3, naming it and what differs)."""
        try:
            made = json.loads(self.manifest.read_text())
        except FileNotFoundError:
            raise ArtifactError(self.path, "is not a sweep checkpoint (no manifest.json): remove it") from None
        except (OSError, ValueError) as exc:
            raise ArtifactError(self.manifest, f"unreadable checkpoint manifest ({exc})") from None
        self.check_identity(made, self.path)

    def check_identity(self, made: dict[str, Any], where: Path) -> None:
        """Refuse the results at ``where`` (this checkpoint, or a finished sweep artifact) if their
        identity ``made`` (``config_toml``, ``grid``, ``runs``, ``seed``, ``dlqg_version``) is not
        this sweep's: exit 3, naming what differs."""
        if made.get("dlqg_version") != self.identity["dlqg_version"]:
            raise ArtifactError(where, f"was made by dlqg {made.get('dlqg_version')}, this is dlqg "
                                       f"{__version__}: its numbers may differ; remove it to start afresh")
        for key in ("runs", "seed", "grid"):
            if made.get(key) != self.identity[key]:
                what = {"grid": "another grid"}.get(key, f"{key} = {made.get(key)}")
                raise ArtifactError(where, f"was made with {what}, but this sweep has "
                                           f"{'its own' if key == 'grid' else self.identity[key]}: "
                                           "remove it or run the sweep it belongs to")
        if made.get("config_toml") != self.identity["config_toml"]:
            raise ArtifactError(where, "was made under another config" + self._config_difference(made)
                                + ": remove it or run the sweep it belongs to")
        ours = self.identity.get("model_files", {})
        for name, digest in sorted((made.get("model_files") or {}).items()):  # a finished sweep records none
            if ours.get(name, digest) != digest:
                raise ArtifactError(where, f"was made from {name} with sha256 {digest[:12]}, but that file now "
                                           f"has sha256 {ours[name][:12]} (it changed since): remove it to start "
                                           "afresh")

    def _config_difference(self, made: dict[str, Any]) -> str:
        try:
            a = _flatten(tomllib.loads(made.get("config_toml", "")))
            b = _flatten(tomllib.loads(self.identity["config_toml"]))
        except (tomllib.TOMLDecodeError, ValueError):
            return ""
        for key in sorted(a.keys() | b.keys()):
            if a.get(key) != b.get(key):
                return f" ({key} = {a.get(key)!r}, now {b.get(key)!r})"
        return ""

    def start(self) -> None:
        """Create the directory and its manifest (refuses to reuse a foreign one: see :meth:`check`)."""
        if self.exists() and (self.manifest.exists() or self.load()):
            self.check()
            return
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"cannot create the checkpoint directory: {exc.strerror or exc}",
                              source=str(self.path)) from None
        write_text_atomic(self.manifest, json.dumps(self.identity, indent=1, sort_keys=True) + "\n")

    def record_path(self, point: int, method: str) -> Path:
        return self.path / f"p{point:06d}.{method}.json"

    def save(self, result: MethodResult) -> None:
        """Store one finished (point, method) atomically."""
        record = result.to_json()
        write_text_atomic(self.record_path(result.point, result.method),
                          json.dumps({"result": record, "sha256": value_digest("result", record)}) + "\n")

    def load(self) -> dict[tuple[int, str], MethodResult]:
        """Every record; temporary files of a killed writer are removed, never read."""
        found: dict[tuple[int, str], MethodResult] = {}
        for path in self._files():
            if path.name.startswith("."):
                path.unlink(missing_ok=True)  # the half-written temporary of a kill -9
                continue
            if not (path.name.startswith("p") and path.suffix == ".json"):
                continue
            try:
                saved = json.loads(path.read_text())
                if not (isinstance(saved, dict) and "sha256" in saved):
                    raise ArtifactError(path, "checkpoint record without a digest (written by an older dlqg): "
                                              "remove it to recompute it")
                if value_digest("result", saved["result"]) != saved["sha256"]:
                    raise ChangedArtifactError(path, "checkpoint record does not match its recorded digest (the "
                                                     "file was changed after it was written): remove it to "
                                                     "recompute it")
                r = MethodResult.from_json(saved["result"])
            except (OSError, ValueError, KeyError, TypeError) as exc:
                raise ArtifactError(path, f"corrupt checkpoint record ({exc}): remove it to recompute it") from None
            found[(r.point, r.method)] = r
        return found

    def _files(self) -> Iterator[Path]:
        try:
            yield from sorted(self.path.iterdir())
        except FileNotFoundError:
            return

    def remove(self) -> None:
        """Delete the checkpoint (once the sweep artifact holds every record)."""
        shutil.rmtree(self.path, ignore_errors=True)

    def remove_unless_more(self, kept: set[tuple[int, str]]) -> int:
        """Delete the checkpoint if the artifact just written (records ``kept``) holds all of its records;
        else keep it whole (a resumed shard or subset of methods must not lose the others) and return
        how many records it holds beyond ``kept``."""
        try:
            others = sum(1 for key in self.load() if key not in kept)
        except ArtifactError:
            others = 0  # a corrupt record of this run's: the artifact has them all
        if not others:
            self.remove()
        return others
