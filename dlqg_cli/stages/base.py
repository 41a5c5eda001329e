"""What every stage result shares: its dataset table, and reading and writing itself as an artifact."""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Mapping, Sequence

from numpy.typing import NDArray

__all__ = ["Data", "StageResult", "Input", "column_units"]

#: The unit kinds of :attr:`Data.units` that stand for the model's per-column units.
_MODEL_UNITS = {"state": "state_units", "input": "input_units", "output": "output_units"}


@dataclass(frozen=True)
class Data:
    """A dataset of an artifact: its shape in the schema's symbols, units and what it holds.

    Attributes
    ----------
    shape : tuple of str
        Symbols of :mod:`dlqg_cli.schema` (``"N+1"``, ``"n"``, ...).
    optional, finite, increasing, integer : bool
        May be absent; must be finite; must increase strictly (flattened); holds integers.
    units : str
        ``""`` none, ``"s"`` seconds for every entry, or ``"state"``, ``"input"``,
        ``"output"``: the model's unit of each column (its last axis).
    description : str
        Written as the dataset's ``description`` attribute.
    """

    shape: tuple[str, ...]
    optional: bool = False
    finite: bool = True
    increasing: bool = False
    integer: bool = False
    units: str = ""
    description: str = ""


def column_units(units: Sequence[str]) -> list[str]:
    """The ``units`` of a stacked vector: one per column (``""`` for none), whatever text a unit holds."""
    return [str(u) for u in units]


@dataclass(frozen=True)
class Input:
    """An input artifact as provenance records it: where it was, its stage and the sha256 of its bytes."""

    path: Path | str
    stage: str
    sha256: str


#: Root attributes every artifact has, which a result keeps apart from its stage's own.
_FRAME = ("dlqg_stage", "schema_version", "dlqg_version", "created", "config_toml", "command", "input_paths",
          "input_stages", "input_sha256", "n", "m", "p")


@dataclass(frozen=True, eq=False)
class StageResult:
    """A stage's result: the arrays and attributes of its artifact, in memory.

    It reads like the :class:`~dlqg_cli.artifacts.Artifact` it is written as:
    ``res["t_samples"]``, ``res.attrs["substeps"]``; a dataset or attribute
    is also an attribute of the result (``res.t_samples``, ``res.substeps``;
    ``res["runs/cost"]`` for a dataset in a group).

    Attributes
    ----------
    data : dict of str to ndarray
        The datasets, by their path in the artifact.
    attrs : dict
        The stage's root attributes (``config_toml``, the dimensions and the
        provenance are kept in the fields below).
    units : dict of str to list of str
        Each dataset's ``units`` (one per column, or one for every entry).
    config_toml : str
        The resolved config the stage was run with.
    dims : (int, int, int)
        ``(n, m, p)``: states, inputs, outputs.
    descriptions : dict of str to str
        Each dataset's ``description``.
    inputs : tuple of Input
        The artifacts this result was made from (empty when they were never written).
    command : str
        The command line that made it (empty from the library).
    path : Path or None
        Where it was read from or written to; None while only in memory.
    sha256 : str
        Of the artifact's bytes, once written or read.
    core : object or None
        The numerical core's own result, when computed in this process
        (:class:`~dlqg_cli.optimize.OptimizeResult`, :class:`~dlqg_cli.design.Design`,
        :class:`~dlqg_cli.simulate.SimulationResult`); None when read from a file.
    """

    STAGE: ClassVar[str] = ""
    DATASETS: ClassVar[Mapping[str, Data]] = {}

    data: Mapping[str, NDArray]
    attrs: Mapping[str, Any]
    units: Mapping[str, list[str]] = field(default_factory=dict)
    config_toml: str = ""
    dims: tuple[int, int, int] = (0, 0, 0)
    descriptions: Mapping[str, str] = field(default_factory=dict)
    inputs: tuple[Input, ...] = ()
    command: str = ""
    path: Path | None = None
    sha256: str = ""
    core: Any = None

    # ------------------------------------------------------------ reads like an Artifact
    @property
    def stage(self) -> str:
        return self.STAGE

    @property
    def label(self) -> str:
        """How messages name it: its path, else ``<stage> result (in memory)``."""
        return str(self.path) if self.path is not None else f"{self.STAGE} result (in memory)"

    def __getitem__(self, name: str) -> NDArray:
        try:
            return self.data[name]
        except KeyError:
            from ..errors import ArtifactError

            raise ArtifactError(self.label, f"missing dataset '{name}'") from None

    def __contains__(self, name: str) -> bool:
        return name in self.data

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_") or name in ("data", "attrs"):
            raise AttributeError(name)
        if name in self.data:
            return self.data[name]
        if name in self.attrs:
            return self.attrs[name]
        if name in ("n", "m", "p"):
            return self.dims["nmp".index(name)]
        raise AttributeError(f"{type(self).__name__} has no dataset or attribute {name!r}")

    def attr(self, name: str) -> Any:
        """A root attribute (``n``, ``m``, ``p`` and ``config_toml`` included), or an ArtifactError."""
        if name in ("n", "m", "p"):
            return self.dims["nmp".index(name)]
        if name == "config_toml":
            return self.config_toml
        try:
            return self.attrs[name]
        except KeyError:
            from ..errors import ArtifactError

            raise ArtifactError(self.label, f"missing attribute '{name}'") from None

    def column_units(self, name: str) -> list[str]:
        """The unit of each column (entry of the last axis) of dataset ``name``; ``""`` for none."""
        arr = self[name]
        cols = arr.shape[-1] if arr.ndim else 1
        units = self.units.get(name) or [""]
        return list(units) * cols if len(units) == 1 else list(units)

    def __repr__(self) -> str:
        n, m, p = self.dims
        N = self.data["t_samples"].size - 1 if "t_samples" in self.data else "?"
        where = f", path={str(self.path)!r}" if self.path is not None else ""
        return f"{type(self).__name__}(N={N}, n={n}, m={m}, p={p}, datasets={len(self.data)}{where})"

    # ------------------------------------------------------------ tables
    @classmethod
    def table_units(cls, attrs: Mapping[str, Any], names: Sequence[str]) -> dict[str, Any]:
        """The ``units`` of datasets ``names`` by :attr:`DATASETS` and the model's units in ``attrs``."""
        out: dict[str, Any] = {}
        for name in names:
            spec = cls.DATASETS.get(name)
            if spec is None or not spec.units:
                continue
            key = _MODEL_UNITS.get(spec.units)
            out[name] = spec.units if key is None else column_units(attrs.get(key, ()))
        return out

    @classmethod
    def table_descriptions(cls) -> dict[str, str]:
        """The ``description`` of each dataset of :attr:`DATASETS` that has one."""
        return {k: v.description for k, v in cls.DATASETS.items() if v.description}

    # ------------------------------------------------------------ files
    def artifact_bytes(self, *, command: str | None = None) -> bytes:
        """The artifact as bytes (:func:`~dlqg_cli.artifacts.artifact_bytes`)."""
        from ..artifacts import artifact_bytes

        inputs = [i for i in self.inputs if i.path is not None]  # an input never written has no record
        return artifact_bytes(self.STAGE, self.data, attrs=self.attrs, units=self.units,
                              config_toml=self.config_toml, inputs=inputs,
                              command=self.command if command is None else command, dims=self.dims,
                              descriptions=self.descriptions)

    def to_artifact(self, path: str | Path, *, command: str | None = None) -> "StageResult":
        """Write the artifact atomically (the old file stays if writing fails).

        Parameters
        ----------
        path : str or Path
        command : str, optional
            The command line to record (default: :attr:`command`).

        Returns
        -------
        StageResult
            This result with :attr:`path` and :attr:`sha256` of the file written
            (what a later stage records as its input).
        """
        from ..artifacts import atomic_path

        path = Path(path)
        image = self.artifact_bytes(command=command)
        with atomic_path(path) as tmp, open(tmp, "wb") as out:
            out.write(image)
        return dataclasses.replace(self, path=path, sha256=hashlib.sha256(image).hexdigest(),
                                   command=self.command if command is None else command)

    @classmethod
    def from_artifact(cls, path: str | Path, require: Sequence[str] = ()) -> "StageResult":
        """Read and validate an artifact of this stage (:mod:`dlqg_cli.schema`).

        Raises
        ------
        ArtifactError
            Naming the file: not this stage's artifact, or invalid.
        """
        from ..artifacts import read_artifact

        return cls.from_read(read_artifact(path, cls.STAGE, require))

    @classmethod
    def from_read(cls, art: Any) -> "StageResult":
        """The result of an :class:`~dlqg_cli.artifacts.Artifact` already read."""
        a = art.attrs
        inputs = tuple(Input(Path(p), s, h) for p, s, h in zip(a.get("input_paths", []), a.get("input_stages", []),
                                                          a.get("input_sha256", [])) if p or s)
        return cls(data=art.data, attrs={k: v for k, v in a.items() if k not in _FRAME}, units=art.units,
                   config_toml=str(a.get("config_toml", "")), dims=(int(a["n"]), int(a["m"]), int(a["p"])),
                   descriptions={}, inputs=inputs, command=str(a.get("command", "")), path=art.path,
                   sha256=art.sha256)

    def as_artifact(self) -> Any:
        """The :class:`~dlqg_cli.artifacts.Artifact` reading this result's file would give (validated).

        Its attributes as a reader decodes them (flat numeric lists become arrays, tables
        JSON-decoded), with the dimensions, ``config_toml`` and the provenance; so a
        consumer of artifacts (the report) takes a result written a moment ago without
        reading the file back.
        """
        from .. import __version__
        from ..artifacts import SCHEMA_VERSION, Artifact, as_read_attr
        from ..schema import validate

        inputs = [i for i in self.inputs if i.path is not None]
        # "created" is the file's (unknown here: the report does not read it)
        attrs = {"dlqg_stage": self.STAGE, "schema_version": SCHEMA_VERSION, "dlqg_version": __version__,
                 "created": "", "config_toml": self.config_toml, "command": self.command,
                 "input_paths": [str(i.path) for i in inputs] or [""],
                 "input_stages": [i.stage for i in inputs] or [""], "input_sha256": [i.sha256 for i in inputs] or [""],
                 "n": self.dims[0], "m": self.dims[1], "p": self.dims[2]}
        attrs |= {k: as_read_attr(v) for k, v in self.attrs.items() if v is not None}
        units = {}
        for name, unit in self.units.items():  # as written: one unit or one per column, none if all empty
            texts = [unit] if isinstance(unit, str) else [str(u) for u in unit]
            if name in self.data and any(texts):
                units[name] = texts
        art = Artifact(path=self.path, stage=self.STAGE, attrs=attrs, data=dict(self.data), units=units,
                       sha256=self.sha256)
        validate(self.label, self.STAGE, {k: v for k, v in attrs.items() if k != "dlqg_stage"}, art.data, units)
        return art

    def check_finite(self) -> None:
        """Refuse NaN or inf where the schema wants finite numbers (a NumericalError naming the dataset)."""
        from ..schema import check_finite_output

        check_finite_output(self.STAGE, self.data, self.attrs)


def as_input(res: StageResult) -> Input:
    """The provenance record of ``res`` as a later stage's input."""
    return Input(res.path, res.STAGE, res.sha256)


def model_names(model: Any) -> dict[str, list[str]]:
    """The names and units a model gives its states, inputs and outputs (root attributes)."""
    return {
        "state_names": list(model.state_names), "input_names": list(model.input_names),
        "output_names": list(model.output_names), "state_units": list(model.state_units),
        "input_units": list(model.input_units), "output_units": list(model.output_units),
    }

