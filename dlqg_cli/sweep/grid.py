"""The grid of a sweep: swept config keys, their values, the points and the shards.

A point is one combination of values, one per swept key, in the cartesian
product of the axes (the last axis varies fastest). Each point is applied to
the config document as ``--set`` overrides would be. Points are numbered
0 .. P-1 in that order; the number is a point's identity in checkpoints,
shards and the merged artifact.
"""

from __future__ import annotations

import copy
import functools
import itertools
import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

from ..errors import ConfigError

__all__ = ["Axis", "Grid", "parse_grid_option", "sample_times_axis", "parse_shard", "shard_points", "toml_value",
           "make_grid", "SAMPLE_TIME"]

SAMPLE_TIME = "trajectory.sample_time"
_KEY = re.compile(r"[A-Za-z_][\w\-]*(\.[A-Za-z_][\w\-]*)+")
_BARE_WORD = re.compile(r"[A-Za-z_][\w.:\-]*")


def toml_value(value: Any) -> str:
    """A value written back as TOML value text (inline, exact for floats: ``repr`` round-trips)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a TOML basic string
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")


@dataclass(frozen=True)
class Axis:
    """One swept key and its values (TOML values: numbers, strings, arrays)."""

    key: str
    values: tuple[Any, ...]
    #: given as --sample-times (for messages only: not part of the grid's identity)
    from_sample_times: bool = field(default=False, compare=False)

    def to_json(self) -> dict[str, Any]:
        return {"key": self.key, "values": list(self.values)}


@dataclass(frozen=True)
class Grid:
    """The cartesian product of the axes.

    Attributes
    ----------
    axes : tuple of Axis
        In the order given on the command line; the last varies fastest.
    """

    axes: tuple[Axis, ...]

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(a.key for a in self.axes)

    @property
    def size(self) -> int:
        return math.prod(len(a.values) for a in self.axes)

    def point(self, index: int) -> tuple[Any, ...]:
        """The values of point ``index`` (0 <= index < size), one per axis."""
        return self._points[index]

    @functools.cached_property
    def _points(self) -> list[tuple[Any, ...]]:
        return list(itertools.product(*(a.values for a in self.axes)))

    def points(self) -> list[tuple[Any, ...]]:
        """Every point's values, in point order."""
        return list(self._points)

    def label(self, index: int) -> str:
        """``key=value key=value`` of one point, for messages and progress lines."""
        return " ".join(f"{k}={toml_value(v)}" for k, v in zip(self.keys, self.point(index)))

    def to_json(self) -> str:
        """A canonical text form: equal grids give equal text (checked by resume and merge)."""
        return json.dumps([a.to_json() for a in self.axes], sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "Grid":
        return cls(tuple(Axis(a["key"], tuple(a["values"])) for a in json.loads(text)))

    def apply(self, data: Mapping[str, Any], index: int) -> dict[str, Any]:
        """The config document of point ``index``: ``data`` with the point's keys set.

        For the time-optimal objective, setting ``trajectory.sample_time`` removes
        ``trajectory.segments`` (and the reverse): the point fixes one of them, the
        optimiser finds the other. A plant held at rest (``objective = "hold"``)
        needs both: N samples of the swept T. Swept ``sample_fractions`` or
        ``sample_instants`` remove ``segments`` and ``sample_time`` (the instants
        also ``final_time``) unless those are swept too; a swept ``sample_time`` or
        ``segments`` removes the config's instants.
        """
        doc = copy.deepcopy(dict(data))
        for key, value in zip(self.keys, self.point(index)):
            parts = key.split(".")
            table = doc
            for i, part in enumerate(parts[:-1]):
                table = table.setdefault(part, {})
                if not isinstance(table, dict):
                    raise ConfigError(f"{'.'.join(parts[: i + 1])} is not a table", key=key, source="--grid")
            table[parts[-1]] = copy.deepcopy(value)
        traj = doc.get("trajectory")
        for grid_key, implied in (("sample_fractions", ("segments", "sample_time")),
                                  ("sample_instants", ("segments", "sample_time", "final_time"))):
            if isinstance(traj, dict) and f"trajectory.{grid_key}" in self.keys:
                for k in implied:  # the swept instants give N (and t_f): the config's own would conflict
                    if f"trajectory.{k}" not in self.keys:
                        traj.pop(k, None)
            elif isinstance(traj, dict) and {SAMPLE_TIME, "trajectory.segments"} & set(self.keys):
                traj.pop(grid_key, None)  # a swept N or T replaces the config's instants
        if isinstance(traj, dict) and traj.get("objective", "time") == "time":
            if SAMPLE_TIME in self.keys and "trajectory.segments" not in self.keys:
                traj.pop("segments", None)
            elif "trajectory.segments" in self.keys and SAMPLE_TIME not in self.keys:
                traj.pop("sample_time", None)
        return doc


def _top_level_items(text: str) -> list[str]:
    """``text`` split at the commas outside brackets, braces and quotes."""
    items, depth, quote, start = [], 0, "", 0
    for i, c in enumerate(text):
        if quote:
            quote = "" if c == quote else quote
        elif c in "\"'":
            quote = c
        elif c in "[{":
            depth += 1
        elif c in "]}":
            depth -= 1
        elif c == "," and depth == 0:
            items.append(text[start:i])
            start = i + 1
    return items + [text[start:]]


def _bad_value(text: str) -> str:
    """Why ``V1,V2,...`` is not a list of TOML values, naming the first value at fault."""
    for item in (w.strip() for w in _top_level_items(text)):
        if not item:
            return "an empty value (two commas in a row, or one at an end)"
        try:
            tomllib.loads(f"v = {item}")
        except tomllib.TOMLDecodeError:
            if _BARE_WORD.fullmatch(item):  # a word among numbers: strings need quotes then
                return f"{item!r} is not a TOML value; a string among other values needs quotes: '\"{item}\"'"
            return f"{item!r} is not a TOML value"
    return "not comma-separated TOML values"


def _parse_values(text: str, where: str, form: str = "KEY=V1,V2,...") -> tuple[Any, ...]:
    """``V1,V2,...`` as TOML values: an array's commas stay inside its brackets."""
    text = text.strip()
    if not text:
        raise ConfigError(f"expected {form} with at least one value", source=where)
    try:
        values = tomllib.loads(f"v = [{text}]")["v"]
    except (tomllib.TOMLDecodeError, ValueError):
        words = [w.strip() for w in text.split(",")]
        if all(_BARE_WORD.fullmatch(w) and w not in ("true", "false", "inf", "nan") for w in words):
            values = words  # bare words are strings, as in --set
        else:
            raise ConfigError(_bad_value(text), source=where) from None
    if not values:
        raise ConfigError(f"expected {form} with at least one value", source=where)
    seen: list[Any] = []
    for v in values:
        if v in seen:
            raise ConfigError(f"value {toml_value(v)} is given twice", source=where)
        seen.append(v)
    return tuple(values)


def parse_grid_option(text: str) -> Axis:
    """One ``--grid KEY=V1,V2,...`` option.

    Raises
    ------
    ConfigError
        The key is not a dotted ``section.key``, or a value is not TOML.
    """
    where = f"--grid {text}"
    key, sep, values = text.partition("=")
    key = key.strip()
    if not sep or not _KEY.fullmatch(key):
        raise ConfigError(f"expected KEY=V1,V2,... with a dotted key like trajectory.u_max, got {text!r}",
                          source=where)
    return Axis(key, _parse_values(values, where))


def sample_times_axis(text: str) -> Axis:
    """``--sample-times 0.03,0.05``: shorthand for ``--grid trajectory.sample_time=0.03,0.05``."""
    axis = Axis(SAMPLE_TIME, _parse_values(text, f"--sample-times {text}", form="T1,T2,..."))
    for T in axis.values:
        if isinstance(T, bool) or not isinstance(T, (int, float)) or not (math.isfinite(T) and T > 0):
            raise ConfigError(f"sample times must be positive finite numbers (seconds), got {toml_value(T)}",
                              source="--sample-times")
    return Axis(SAMPLE_TIME, tuple(float(T) for T in axis.values), from_sample_times=True)


def make_grid(axes: Sequence[Axis]) -> Grid:
    """The grid of the given axes; each key at most once."""
    if not axes:
        raise ConfigError("give the points to sweep: --grid KEY=V1,V2,... or --sample-times T1,T2,...",
                          source="--grid")
    keys = [a.key for a in axes]
    for k in keys:
        if keys.count(k) > 1:
            also = " (--sample-times is trajectory.sample_time)" if any(a.from_sample_times for a in axes) else ""
            raise ConfigError(f"{k} is swept twice{also}", source="--grid")
    return Grid(tuple(axes))


def parse_shard(text: str) -> tuple[int, int]:
    """``I/K`` with 1 <= I <= K."""
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
    if not m or not (1 <= int(m.group(1)) <= int(m.group(2))):
        raise ConfigError(f"expected I/K with 1 <= I <= K (e.g. 2/4), got {text!r}", source="--shard")
    return int(m.group(1)), int(m.group(2))


def shard_points(size: int, shard: tuple[int, int] | None) -> list[int]:
    """The point numbers of shard ``I/K``: every K-th point from I-1 (balanced, disjoint, complete)."""
    if shard is None:
        return list(range(size))
    i, k = shard
    return list(range(i - 1, size, k))
