"""Corrupt but well-formed artifacts: every dataset and attribute of every stage, mutated.

NaN, inf, a wrong shape, a wrong dtype or deletion must give exit 3 with the
file and the dataset or attribute named (schema.py), never "internal error"
or a traceback. Exhaustively at the reader, and through the consuming
command for a hypothesis sample.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from dlqg_cli.artifacts import read_artifact
from dlqg_cli.cli import app
from dlqg_cli.errors import ArtifactError
from dlqg_cli.schema import ATTRIBUTES, COORDINATES, DATASETS
from hypothesis_profiles import examples

# every test here runs the pipeline and then mutates each dataset and attribute it wrote
pytestmark = pytest.mark.slow
runner = CliRunner()
LTI = "configs/lti_double_integrator.toml"
FILES = {"optimize": "t.h5", "linearize": "l.h5", "design": "c.h5", "simulate": "s.h5"}
DATA_MUTATIONS = ("nan", "inf", "shape", "transpose", "dtype", "delete")
ATTR_MUTATIONS = ("nan", "inf", "text", "integer", "array", "delete")


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    d = tmp_path_factory.mktemp("mut")
    for args in (["optimize", LTI, "-o", str(d / "t.h5")], ["linearize", LTI, str(d / "t.h5"), "-o", str(d / "l.h5")],
                 ["design", LTI, str(d / "l.h5"), "-o", str(d / "c.h5")],
                 ["simulate", LTI, str(d / "c.h5"), "-o", str(d / "s.h5"), "--runs", "64"]):
        assert runner.invoke(app, args).exit_code == 0
    return d


def _written(made: Path, stage: str) -> tuple[list[str], list[str]]:
    with h5py.File(made / FILES[stage]) as f:
        datasets: list[str] = []
        f.visititems(lambda k, o: datasets.append(k) if isinstance(o, h5py.Dataset) else None)
        return datasets, list(f.attrs)


def _items(made: Path) -> list[tuple[str, str, str, str]]:
    out = []
    for stage in FILES:
        datasets, attrs = _written(made, stage)
        # what the schema does not list is checked by the next test, with a clearer message
        out += [(stage, "data", k, mu) for k in datasets if k in DATASETS[stage] for mu in DATA_MUTATIONS]
        out += [(stage, "attr", k, mu) for k in attrs if k in ATTRIBUTES[stage] or k == "dlqg_stage"
                for mu in ATTR_MUTATIONS]
    return out


def test_everything_a_stage_writes_is_listed_in_the_schema(made):
    for stage in FILES:
        datasets, attrs = _written(made, stage)
        missing = [k for k in datasets if k not in DATASETS[stage] and k not in COORDINATES]
        assert not missing, f"add {missing} to schema.DATASETS[{stage!r}] (optional=True if older files lack it)"
        missing = [k for k in attrs if k not in ATTRIBUTES[stage] and k != "dlqg_stage"]
        assert not missing, f"add {missing} to schema.ATTRIBUTES[{stage!r}] (optional=True if older files lack it)"


def _mutate(path: Path, where: str, name: str, how: str) -> None:
    with h5py.File(path, "a") as f:
        if where == "data":
            arr = f[name][()]
            del f[name]
            if how == "delete":
                return
            if how in ("nan", "inf"):
                arr = np.array(arr, dtype=float)
                arr.flat[arr.size // 2] = np.nan if how == "nan" else -np.inf
            elif how == "shape":
                arr = arr[:-1] if arr.ndim and arr.shape[0] > 1 else np.stack([arr, arr])
            elif how == "transpose":
                arr = arr.T if arr.ndim >= 2 and arr.shape != arr.T.shape else arr.reshape(-1)[:, None]
            elif how == "dtype":
                arr = np.full(arr.shape, "ten", dtype=h5py.string_dtype())
            f[name] = arr
        else:
            if how == "delete":
                del f.attrs[name]
            else:
                f.attrs[name] = {"nan": np.nan, "inf": np.inf, "text": "ten", "integer": 5,
                                 "array": np.array([1.0, 2.0, 3.0])}[how]


def _acceptable(stage: str, where: str, name: str, how: str) -> bool:
    """Mutations that leave a valid artifact (the schema accepts them): nothing to report."""
    if where == "data":
        spec = DATASETS[stage].get(name)
        return spec is not None and ((spec.optional and how == "delete")
                                     or (not spec.finite and how in ("nan", "inf")))
    spec = ATTRIBUTES[stage].get(name)
    if spec is None:
        return False
    return ((how == "delete" and spec.optional)
            or (how in ("nan", "inf") and spec.kind == "float" and not spec.finite)
            or (how == "text" and spec.kind == "str")
            or (how == "integer" and spec.kind in ("int", "float") and name not in ("n", "m", "p", "substeps", "runs",
                                                                                    "segments", "schema_version"))
            or (how == "array" and spec.kind == "floats"))


def _named(message: str, name: str) -> bool:
    if name == "dlqg_stage":  # "is a 'ten' artifact, expected 'design'", "not a dlqg artifact (no dlqg_stage ...)"
        return "artifact" in message or "'dlqg_stage'" in message
    return f"'{name}'" in message


def test_every_mutation_of_every_item_is_reported_by_the_reader(made, tmp_path):
    failures = []
    for stage, where, name, how in _items(made):
        path = tmp_path / f"{stage}.h5"
        shutil.copy(made / FILES[stage], path)
        _mutate(path, where, name, how)
        try:
            read_artifact(path, stage)
        except ArtifactError as exc:
            if str(path) not in str(exc) or not _named(str(exc), name):
                failures.append((stage, name, how, str(exc)))
            continue
        if not _acceptable(stage, where, name, how):
            failures.append((stage, name, how, "accepted"))
    assert not failures, failures[:10]


CONSUMER = {
    "optimize": lambda d, a: ["linearize", LTI, str(a), "-o", str(d / "out.h5")],
    "linearize": lambda d, a: ["design", LTI, str(a), "-o", str(d / "out.h5")],
    "design": lambda d, a: ["simulate", LTI, str(a), "-o", str(d / "out.h5"), "--runs", "64"],
    "simulate": lambda d, a: ["report", str(a), "-o", str(d / "report")],
}


@pytest.fixture(scope="module")
def items(made):
    return _items(made)


@settings(max_examples=examples(40), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_the_consuming_command_exits_3_naming_the_file(made, items, tmp_path_factory, data):
    stage, where, name, how = data.draw(st.sampled_from(items))
    d = tmp_path_factory.mktemp("case")
    path = d / FILES[stage]
    shutil.copy(made / FILES[stage], path)
    _mutate(path, where, name, how)
    r = runner.invoke(app, CONSUMER[stage](d, path))
    line = r.stderr.strip()
    assert "Traceback" not in r.output and "internal error" not in line, (stage, name, how, line)
    if _acceptable(stage, where, name, how):
        assert r.exit_code in (0, 3), (stage, name, how, line)
    else:
        assert r.exit_code == 3, (stage, name, how, r.output)
        assert len(line.splitlines()) == 1 and str(path) in line and _named(line, name), (stage, name, how, line)


@pytest.mark.parametrize("stage, target, field", [
    ("linearize", "dlqg_cli.linearize.linearize", "A"),
    ("design", "dlqg_cli.design.design", "L"),
    ("simulate", "dlqg_cli.simulate.simulate", "runs/cost"),
])
def test_a_stage_that_produces_nan_fails_and_writes_nothing(made, tmp_path, monkeypatch, stage, target, field):
    import dataclasses
    import importlib

    module_name, fn = target.rsplit(".", 1)
    module = importlib.import_module(module_name)
    real = getattr(module, fn)

    def poisoned(*a, **k):
        res = real(*a, **k)
        attr = {"A": "A", "L": "L", "runs/cost": "cost"}[field]
        bad = np.array(getattr(res, attr), dtype=float)
        bad.flat[0] = np.nan
        return dataclasses.replace(res, **{attr: bad})

    monkeypatch.setattr(module, fn, poisoned)
    inputs = {"linearize": "t.h5", "design": "l.h5", "simulate": "c.h5"}
    out = tmp_path / "out.h5"
    r = runner.invoke(app, [stage, LTI, str(made / inputs[stage]), "-o", str(out), "--runs", "64"][: 5 if stage != "simulate" else 7])
    assert r.exit_code == 1, r.output
    assert f"{stage} produced nan in '{field}'" in r.stderr and "no artifact written" in r.stderr, r.stderr
    assert not out.exists()
