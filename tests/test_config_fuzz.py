"""Property tests of the config loader.

(a) random TOML documents, (b) random mutations of the shipped configs and
(d) random ``--set`` overrides: the loader returns a Config or raises
ConfigError, never anything else, and ``dlqg config`` exits 0 or 2 with
exactly one ``error:`` line on stderr. (c) every valid result round-trips:
``parse_config_text(cfg.to_toml()) == cfg``; a generator of random valid
configs checks that the loader accepts them.
"""

from __future__ import annotations

import copy
import datetime
import importlib.util
import math
import shutil
import tempfile
import tomllib
import uuid
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import event as _event
from hypothesis.control import currently_in_test_context
from hypothesis import strategies as st
from typer.testing import CliRunner

from dlqg_cli.cli import app
from dlqg_cli.config import KEYS, load_config, parse_config_text
from dlqg_cli.errors import ConfigError
from dlqg_cli.models.two_link import TwoLinkParams
from hypothesis_profiles import examples

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = {p.stem: p for p in (ROOT / "configs").glob("*.toml")}
if importlib.util.find_spec("pinocchio") is None:  # the robots extra: kind = "urdf" needs it
    SHIPPED = {k: p for k, p in SHIPPED.items() if 'kind = "urdf"' not in p.read_text()}
assert {"ibm7535_angles", "ibm7535_full_state", "lti_double_integrator"} <= set(SHIPPED)

# A numpy warning would be a second line on the CLI's stderr: make it an error here.
pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")

FUZZ = settings(max_examples=examples(200), deadline=None, suppress_health_check=[HealthCheck.too_slow])

runner = CliRunner()

# Model kinds the fuzzer may use: importing arbitrary names could run arbitrary
# modules ('this', 'antigravity'), so random kinds never contain ':'.
USER_KIND = "example_user_model:pendulum"
SAFE_KINDS = [
    "two_link", "lti", USER_KIND, "two_links", "LTI", "", "x:", ":x", ".relative:f",
    "no_such_module_dlqg_fuzz:f", "builtins:dict", "math:sqrt", "math:no_such_attr",
    "example_user_model:DampedPendulum", "example_user_model:no_such_factory",
]
STATE_NAMES = ["theta1", "theta2", "dtheta1", "dtheta2", "x1", "x2", "x3", "theta", "omega", "Theta1", ""]
CHOICES = ["time", "quadratic", "digital", "discrete", "emulated", "Time", "digitl"]
TWO_LINK_PARAMS = list(TwoLinkParams.names())
USER_PARAMS = ["mass", "length", "damping", "gravity", "masss"]
ALL_KEYS = [f"{s}.{k}" for s, keys in KEYS.items() for k in keys]


@pytest.fixture(scope="module")
def workdir(user_model_file):
    """One directory for every generated file, with the example user model next to them."""
    with tempfile.TemporaryDirectory(prefix="dlqg-fuzz-") as d:
        shutil.copy(user_model_file, Path(d) / "example_user_model.py")
        shutil.copytree(ROOT / "configs" / "robots", Path(d) / "robots")  # the URDFs the shipped configs name
        yield Path(d)


# -- value strategies ------------------------------------------------------------------------

special_numbers = st.sampled_from(
    [0, 0.0, -0.0, 1, -1, 0.5, -1e-3, 1e-320, 1e308, -1e308, 2**63, -(2**63) - 1, 10**400,
     math.nan, math.inf, -math.inf]
)
numbers = st.one_of(
    st.integers(-5, 30), st.floats(-100, 100), special_numbers, st.floats(), st.integers(),
)
scalars = st.one_of(
    numbers, st.booleans(), st.text(max_size=8), st.sampled_from(STATE_NAMES + CHOICES),
    st.dates(), st.datetimes(), st.times(),
)


def _vector(elements=numbers, lo: int = 0, hi: int = 5):
    return st.lists(elements, min_size=lo, max_size=hi)


matrices = st.integers(1, 5).flatmap(
    lambda c: st.lists(st.lists(numbers, min_size=c, max_size=c), min_size=1, max_size=5)
)
ragged = st.lists(st.lists(numbers, max_size=4), max_size=4)
values = st.recursive(
    st.one_of(scalars, _vector(), matrices, ragged),
    lambda children: st.one_of(
        st.lists(children, max_size=4), st.dictionaries(st.text(max_size=6), children, max_size=3)
    ),
    max_leaves=12,
)


def _kind_values(kind: str) -> st.SearchStrategy:
    """Values close to what a key of *kind* wants (to get past its type check)."""
    base = kind.split(":")[0]
    if base == "str":
        return st.sampled_from(CHOICES)
    if base == "int":
        return st.one_of(st.integers(-2, 40), st.just(2**64))
    if base in ("float", "float+"):
        return numbers
    if base == "bool":
        return st.booleans()
    if base == "names":
        return st.lists(st.sampled_from(STATE_NAMES), max_size=5)
    if base == "table":
        return st.dictionaries(st.sampled_from(TWO_LINK_PARAMS + USER_PARAMS + ["A", "B", "C"]), values, max_size=3)
    if base in ("vec", "vec+", "bound", "times"):
        return _vector(lo=1, hi=5)
    return st.one_of(_vector(lo=1, hi=5), matrices)


def _model_values(key: str) -> st.SearchStrategy:
    if key == "kind":
        return st.one_of(st.sampled_from(SAFE_KINDS), st.text(max_size=8).filter(lambda s: ":" not in s))
    if key in ("A", "B", "C"):
        return st.one_of(matrices, _vector(lo=1, hi=3))
    if key in ("coulomb", "viscous"):
        return _vector(lo=1, hi=3)
    return numbers


@st.composite
def documents(draw) -> dict[str, Any]:
    """A random TOML document: real and made-up sections and keys, values of every type."""
    doc: dict[str, Any] = {}
    names = draw(st.lists(st.one_of(st.sampled_from(list(KEYS)), st.text(max_size=8)), max_size=8, unique=True))
    for name in names:
        if draw(st.integers(0, 9)) == 0:
            doc[name] = draw(values)  # a section that is not a table
            continue
        known = list(KEYS.get(name, {}))
        if name == "model":
            known = ["kind", *TWO_LINK_PARAMS, "A", "B", "C", *USER_PARAMS]
        key_strategy = st.one_of(st.sampled_from(known), st.text(max_size=8)) if known else st.text(max_size=8)
        table = {}
        for key in draw(st.lists(key_strategy, max_size=10, unique=True)):
            if name == "model":
                table[key] = draw(st.one_of(_model_values(key), values))
            elif key in KEYS.get(name, {}):
                table[key] = draw(st.one_of(_kind_values(KEYS[name][key].kind), values))
            else:
                table[key] = draw(values)
        doc[name] = table
    return sanitize(doc)


def sanitize(doc: dict[str, Any]) -> dict[str, Any]:
    """Replace any model kind that would import an arbitrary module."""
    model = doc.get("model")
    if isinstance(model, dict):
        kind = model.get("kind")
        if isinstance(kind, str) and ":" in kind and kind not in SAFE_KINDS:
            model["kind"] = "no_such_module_dlqg_fuzz:f"
    return doc


# -- the property ---------------------------------------------------------------------------------


def event(label: str) -> None:
    """Hypothesis statistics (valid/invalid share), also usable outside a @given test."""
    if currently_in_test_context():
        _event(label)


def _dump(doc: dict[str, Any]) -> str:
    try:
        return tomli_w.dumps(doc)
    except (TypeError, ValueError):  # a value tomli-w cannot write (not a loader concern)
        assume(False)
        raise


def check_text(text: str | bytes, workdir: Path):
    """The loader and the CLI agree: a Config (exit 0, TOML that reads back equal) or one error line."""
    path = workdir / f"{uuid.uuid4().hex}.toml"
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    try:
        try:
            cfg = load_config(path)
            error = None
        except ConfigError as exc:
            cfg, error = None, exc
        result = runner.invoke(app, ["config", str(path)])
        assert "Traceback" not in result.output
        if cfg is None:
            event("invalid")
            assert result.exit_code == 2, result.output
            assert result.stdout == ""
            lines = result.stderr.splitlines()
            assert len(lines) == 1 and result.stderr.endswith("\n"), result.stderr
            assert lines[0].startswith(f"error: {path}: "), lines[0]
            assert lines[0] == "error: " + " ".join(str(error).split())
        else:
            event("valid")
            assert result.exit_code == 0, result.output
            note = cfg.missing_sections()  # a valid file may still lack what a stage needs: said, not fatal
            assert result.stderr == ("" if note is None else f"warning: {note}\n"), result.stderr
            assert parse_config_text(result.stdout, base_dir=workdir) == cfg
            check_round_trip(cfg, workdir)
        return cfg
    finally:
        path.unlink()


def check_round_trip(cfg, workdir: Path) -> None:
    text = cfg.to_toml()
    again = parse_config_text(text, base_dir=workdir)
    assert again == cfg
    assert again.to_toml() == text


# -- (a) random documents --------------------------------------------------------------------------


@FUZZ
@given(doc=documents())
@pytest.mark.slow
def test_random_documents(workdir, doc):
    check_text(_dump(doc), workdir)


@settings(FUZZ, max_examples=examples(100))
@given(text=st.one_of(
    st.text(max_size=200),
    st.text(alphabet="[]{}=,.\"' \n#0123456789abcdefinxtrue-+:", max_size=120),
    st.builds(lambda head, tail: head + tail, st.sampled_from(["[model]\n", "[noise]\nTheta = ", "[trajectory]\n"]),
              st.text(max_size=60)),
    st.builds(lambda key, digits: f"{key} = {digits}\n", st.sampled_from(["a", "[trajectory]\nsegments"]),
              st.sampled_from(["9" * 4301, "9" * 5000, "0x" + "f" * 5000, "1" + "0" * 400, "1e400"])),
))
@pytest.mark.slow
def test_random_text(workdir, text):
    check_text(text, workdir)


@settings(FUZZ, max_examples=examples(50))
@given(blob=st.binary(max_size=200))
@pytest.mark.slow
def test_random_bytes(workdir, blob):
    check_text(blob, workdir)


# -- (b) mutations of the shipped configs --------------------------------------------------------

Draw = Callable[[st.SearchStrategy], Any]


def _tables(doc) -> list[str]:
    return [s for s, t in doc.items() if isinstance(t, dict)]


def _leaves(doc) -> list[tuple[str, str]]:
    return [(s, k) for s in _tables(doc) for k in doc[s]]


def _pick_leaf(doc, draw: Draw, want: Callable[[Any], bool] = lambda v: True, keys=None):
    leaves = [(s, k) for s, k in _leaves(doc) if want(doc[s][k]) and (keys is None or (s, k) in keys)]
    assume(leaves)
    return draw(st.sampled_from(leaves))


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _numeric_positions(v, prefix=()) -> list[tuple[int, ...]]:
    if _is_number(v):
        return [prefix]
    if isinstance(v, list):
        return [p for i, x in enumerate(v) for p in _numeric_positions(x, (*prefix, i))]
    return []


def _get(v, pos):
    for i in pos:
        v = v[i]
    return v


def _set(v, pos, new):
    if not pos:
        return new
    _get(v, pos[:-1])[pos[-1]] = new
    return v


def op_drop(doc, draw: Draw) -> None:
    if draw(st.integers(0, 4)) == 0:
        assume(doc)
        del doc[draw(st.sampled_from(sorted(doc)))]
    else:
        s, k = _pick_leaf(doc, draw)
        del doc[s][k]


def op_retype(doc, draw: Draw) -> None:
    s, k = _pick_leaf(doc, draw)
    doc[s][k] = draw(st.one_of(values, special_numbers, st.text(max_size=5)))


PERTURB = {
    "scale": lambda x, d: x * d(st.sampled_from([0.5, 2.0, 1e3, 1e-3, -1.0])),
    "zero": lambda x, d: 0 if isinstance(x, int) else 0.0,
    "nudge": lambda x, d: x + d(st.sampled_from([1, -1, 1e-12, -1e-12, 1e-6])),
    "special": lambda x, d: d(special_numbers),
    "to-int": lambda x, d: int(x) if math.isfinite(x) else x,
    "to-float": lambda x, d: float(x) if abs(x) < 1e300 else x,
    "random": lambda x, d: d(numbers),
}


def op_perturb(doc, draw: Draw) -> None:
    s, k = _pick_leaf(doc, draw, lambda v: bool(_numeric_positions(v)))
    v = doc[s][k]
    pos = draw(st.sampled_from(_numeric_positions(v)))
    how = draw(st.sampled_from(sorted(PERTURB)))
    doc[s][k] = _set(v, pos, PERTURB[how](_get(v, pos), draw))


def op_reshape(doc, draw: Draw) -> None:
    s, k = _pick_leaf(doc, draw, lambda v: isinstance(v, list) and len(v) > 0)
    v = doc[s][k]
    how = draw(st.sampled_from(["append", "pop", "nest", "flatten", "transpose", "add-row", "drop-col", "empty"]))
    if how == "append":
        v.append(copy.deepcopy(v[-1]))
    elif how == "pop":
        v.pop()
    elif how == "nest":
        doc[s][k] = [v]
    elif how == "flatten":
        doc[s][k] = [x for row in v for x in (row if isinstance(row, list) else [row])]
    elif how == "transpose" and all(isinstance(r, list) for r in v):
        doc[s][k] = [list(col) for col in zip(*v)]
    elif how == "add-row" and all(isinstance(r, list) for r in v):
        v.append([0.0] * len(v[0]))
    elif how == "drop-col" and all(isinstance(r, list) and r for r in v):
        for r in v:
            r.pop()
    elif how == "empty":
        doc[s][k] = []


MATRIX_KEYS = {(s, k) for s, keys in KEYS.items() for k, spec in keys.items() if spec.kind.startswith("mat")}
MATRIX_KEYS |= {("model", "A"), ("model", "B"), ("model", "C")}


def _full(v) -> list[list[float]] | None:
    """A matrix value as nested lists (a flat array is a diagonal), or None."""
    if isinstance(v, list) and v and all(_is_number(x) for x in v):
        return [[x if i == j else 0.0 for j in range(len(v))] for i, x in enumerate(v)]
    if isinstance(v, list) and v and all(isinstance(r, list) and all(_is_number(x) for x in r) for r in v):
        return copy.deepcopy(v)
    return None


def op_asymmetric(doc, draw: Draw) -> None:
    s, k = _pick_leaf(doc, draw, lambda v: (M := _full(v)) is not None and len(M) > 1 and len(M[0]) > 1,
                      MATRIX_KEYS)
    M = _full(doc[s][k])
    i, j = draw(st.sampled_from([(0, 1), (1, 0), (len(M) - 1, 0)]))
    M[i][j] = M[i][j] + draw(st.sampled_from([1e-15, 1e-9, 0.5, -3.0, 1e300]))
    doc[s][k] = M


def op_indefinite(doc, draw: Draw) -> None:
    s, k = _pick_leaf(doc, draw, lambda v: (M := _full(v)) is not None and len(M) == len(M[0]), MATRIX_KEYS)
    M = _full(doc[s][k])
    i = draw(st.integers(0, len(M) - 1))
    how = draw(st.sampled_from(["negate", "zero", "tiny-negative", "coupling"]))
    if how == "negate":
        M[i][i] = -abs(M[i][i]) - 1e-3
    elif how == "zero":
        M[i][i] = 0.0
    elif how == "tiny-negative":
        M[i][i] = -1e-14
    elif len(M) > 1:
        j = (i + 1) % len(M)
        M[i][j] = M[j][i] = 10.0 * (abs(M[i][i]) + abs(M[j][j]) + 1.0)
    doc[s][k] = M


def _near_misses(key: str) -> list[str]:
    return [key + "s", key[:-1] or "x", key.upper(), key.lower(), key.capitalize(), "_" + key, key + "_"]


def op_unknown(doc, draw: Draw) -> None:
    where = draw(st.sampled_from(["key", "section", "subtable"]))
    if where == "section":
        name = draw(st.one_of(st.sampled_from([m for s in KEYS for m in _near_misses(s)]), st.text(max_size=8)))
        doc.setdefault(name, {})
        if isinstance(doc[name], dict):
            doc[name][draw(st.text(max_size=5))] = draw(values)
        return
    assume(_tables(doc))
    s = draw(st.sampled_from(_tables(doc)))
    real = list(doc[s]) or ["x"]
    name = draw(st.one_of(st.sampled_from([m for k in real for m in _near_misses(k)]), st.text(max_size=8)))
    doc[s][name] = draw(values) if where == "key" else {"a": draw(values)}


def op_choice(doc, draw: Draw) -> None:
    target = draw(st.sampled_from(["method", "objective", "measured", "kind", "plant"]))
    if target == "method":
        doc.setdefault("design", {})["method"] = draw(st.sampled_from(CHOICES))
    elif target == "objective" and isinstance(doc.get("trajectory"), dict):
        doc["trajectory"]["objective"] = draw(st.sampled_from(CHOICES))
        if draw(st.booleans()):
            doc["trajectory"]["final_time"] = draw(st.sampled_from([1.0, 2.0, 0.3, 0.0, -1.0]))
    elif target == "measured":
        doc.setdefault("output", {})["measured"] = draw(st.lists(st.sampled_from(STATE_NAMES), max_size=5))
    elif target == "kind":
        doc.setdefault("model", {})["kind"] = draw(st.sampled_from(SAFE_KINDS))
    elif target == "plant" and isinstance(doc.get("simulation"), dict):
        keys = TWO_LINK_PARAMS + USER_PARAMS + ["A", "B", "C"]
        doc["simulation"]["plant"] = {draw(st.sampled_from(keys)): draw(st.one_of(numbers, _vector(lo=1, hi=3)))}


def op_timing(doc, draw: Draw) -> None:
    t = doc.get("trajectory")
    assume(isinstance(t, dict))
    how = draw(st.sampled_from(["sample_time", "both", "neither", "segments", "quadratic"]))
    if how == "sample_time":
        t.pop("segments", None)
        t["sample_time"] = draw(st.sampled_from([0.05, 0.1, 0.0, -0.1, 1e-320, math.inf, 3]))
    elif how == "both":
        t["sample_time"] = 0.05
        t["segments"] = 20
    elif how == "neither":
        t.pop("segments", None)
        t.pop("sample_time", None)
    elif how == "segments":
        t["segments"] = draw(st.sampled_from([1, 2, 0, -1, 20.0, 10**30]))
    else:
        t["objective"] = "quadratic"
        t["final_time"] = draw(st.sampled_from([1.0, 0.5, 2.0]))


EXTREMES = [10**400, -(10**400), 2**64, 2**63, -(2**63) - 1, 1e-320, 5e-324, 1e308, 1.7e308, -1.7e308,
            math.nan, math.inf, -math.inf, 0, -0.0]


def op_extreme(doc, draw: Draw) -> None:
    """A number at the edge of what TOML and floats can hold, anywhere a number is."""
    s, k = _pick_leaf(doc, draw, lambda v: bool(_numeric_positions(v)))
    v = doc[s][k]
    pos = draw(st.sampled_from(_numeric_positions(v)))
    doc[s][k] = _set(v, pos, draw(st.sampled_from(EXTREMES)))


# op_extreme twice: edge values find the crashes that ordinary values do not
OPS = [op_drop, op_retype, op_perturb, op_reshape, op_asymmetric, op_indefinite, op_unknown, op_choice, op_timing,
       op_extreme, op_extreme]


def _pendulum_doc() -> dict:
    return {
        "model": {"kind": USER_KIND, "mass": 2.0, "length": 0.5, "damping": 0.05},
        "output": {"measured": ["theta"]},
        "trajectory": {"objective": "time", "x_initial": [0.0, 0.0], "x_final": [1.0, 0.0], "u_max": [5.0],
                       "segments": 10},
        "noise": {"Sigma0": [1e-4, 1e-4], "Xi": [0.0, 1e-2], "Theta": [1e-4]},
        "cost": {"Q0": [1.0, 0.1], "R0": [0.1], "F0": [10.0, 1.0]},
        "simulation": {"plant": {"mass": 2.5}},
    }


BASE_DOCS = {name: tomllib.loads(path.read_text()) for name, path in SHIPPED.items()}
BASE_DOCS["pendulum"] = _pendulum_doc()


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if "urdf" in n or "puma" in n else n
                                  for n in sorted(BASE_DOCS)])  # a URDF robot compiles its tree kernels
def test_base_documents_are_valid(workdir, name):
    assert check_text(_dump(BASE_DOCS[name]), workdir) is not None


def mutate(doc, draw: Draw) -> None:
    """Apply one random mutation to *doc* in place."""
    op = draw(st.sampled_from(OPS), label="op")
    try:
        op(doc, draw)
    except OverflowError:  # arithmetic on an integer beyond the float range (a test-side limit)
        assume(False)


@FUZZ
@given(data=st.data())
@pytest.mark.slow
def test_mutated_shipped_configs(workdir, data):
    name = data.draw(st.sampled_from(sorted(BASE_DOCS)), label="base")
    doc = copy.deepcopy(BASE_DOCS[name])
    for _ in range(data.draw(st.integers(1, 4), label="mutations")):
        mutate(doc, data.draw)
    check_text(_dump(sanitize(doc)), workdir)


# -- (d) random --set overrides --------------------------------------------------------------------

value_texts = st.one_of(
    st.sampled_from(["discrete", "[1, 1]", "[[1, 0], [0, 1]]", "[1e-4, -1e-4]", "inf", "nan", "{m2 = 3.0}",
                     "true", "1979-05-27", "'x", "[1,", "9" * 5000, "0x" + "f" * 200, "1e400", "[1e308, 1e308]",
                     "1e-320", "0", "-1", "20", "[25.0, 9.0]", "[1, 1, 1, 1]", "{}"]),
    st.sampled_from(EXTREMES).map(lambda v: tomli_w.dumps({"v": v}).partition("=")[2].strip()),
    values.map(lambda v: tomli_w.dumps({"v": v}).partition("=")[2].strip() if not isinstance(v, dict) else "{}"),
    st.text(max_size=12),
)
override_keys = st.one_of(
    st.sampled_from(ALL_KEYS + ["model.m2", "model.l1", "model.kind", "simulation.plant.m2"]),
    st.sampled_from(["noise.Thet", "noisy.Theta", "noise", "noise.Theta.x", "design..method", ".x", "x.", "a.b.c"]),
    st.text(max_size=12),
)


@st.composite
def overrides(draw) -> str:
    if draw(st.integers(0, 5)) == 0:
        return draw(st.text(max_size=20))
    key = draw(override_keys)
    value = draw(value_texts)
    if key == "model.kind" and ":" in value:
        value = draw(st.sampled_from(SAFE_KINDS))
    return f"{key}={value}"


@FUZZ
@given(sets=st.lists(overrides(), min_size=1, max_size=3), base=st.sampled_from(sorted(SHIPPED)))
@pytest.mark.slow
def test_random_overrides(workdir, sets, base):
    path = SHIPPED[base]
    assume(not any(s.split("=", 1)[0].strip() == "model.kind" and ":" in s.split("=", 1)[-1]
                   and s.split("=", 1)[1].strip().strip("'\"") not in SAFE_KINDS for s in sets))
    try:
        cfg = load_config(path, sets)
        error = None
    except ConfigError as exc:
        cfg, error = None, exc
    result = runner.invoke(app, ["config", str(path), *[f"--set={s}" for s in sets]])
    assert "Traceback" not in result.output
    event("invalid" if cfg is None else "valid")
    if cfg is None:
        assert result.exit_code == 2, result.output
        lines = result.stderr.splitlines()
        assert len(lines) == 1, result.stderr
        assert lines[0].startswith((f"error: {path}: ", "error: --set ")), lines[0]
        assert lines[0] == "error: " + " ".join(str(error).split())
    else:
        assert result.exit_code == 0, result.output
        assert result.stderr == ""
        assert parse_config_text(result.stdout, base_dir=workdir) == cfg
        check_round_trip(cfg, workdir)


# -- (c) random valid configs round-trip -------------------------------------------------------------

moderate = st.floats(-10, 10, allow_nan=False, allow_infinity=False)
positive = st.floats(1e-3, 1e3, allow_nan=False, allow_infinity=False)


@st.composite
def psd_matrix(draw, n: int, definite: bool) -> list:
    """A flat diagonal or a nested L L' (+ eps I when definite), exactly symmetric."""
    if draw(st.booleans()):
        diag = st.floats(1e-3, 1e3) if definite else st.one_of(st.just(0.0), st.floats(0, 1e3))
        return draw(st.lists(diag, min_size=n, max_size=n))
    rank = draw(st.integers(0 if not definite else 1, n))
    L = np.array(draw(st.lists(st.lists(moderate, min_size=n, max_size=n), min_size=n, max_size=n)))
    L[:, rank:] = 0.0  # rank-deficient: semi-definite, eigenvalues 0 only to round-off
    M = L @ L.T
    if definite:
        M += draw(st.floats(0.1, 10)) * np.eye(n)
    M = 0.5 * (M + M.T)
    return M.tolist()


@st.composite
def valid_documents(draw) -> dict:
    model_kind = draw(st.sampled_from(["lti", "two_link", "pendulum"]))
    if model_kind == "lti":
        n, m = draw(st.integers(1, 4)), draw(st.integers(1, 3))
        model = {"kind": "lti",
                 "A": draw(st.lists(st.lists(moderate, min_size=n, max_size=n), min_size=n, max_size=n)),
                 "B": draw(st.lists(st.lists(moderate, min_size=m, max_size=m), min_size=n, max_size=n))}
        names = [f"x{i + 1}" for i in range(n)]
        own_p = n
        if draw(st.booleans()):
            own_p = draw(st.integers(1, 3))
            model["C"] = draw(st.lists(st.lists(moderate, min_size=n, max_size=n), min_size=own_p, max_size=own_p))
    elif model_kind == "two_link":
        n, m, own_p = 4, 2, 4
        model = {"kind": "two_link", **{k: draw(positive) for k in ("l1", "l2", "lc2", "m2", "I1_joint", "I2")}}
        if draw(st.booleans()):
            model["gravity"] = draw(moderate)
            model["viscous"] = draw(st.lists(st.floats(0, 5), min_size=2, max_size=2))
        names = ["theta1", "theta2", "dtheta1", "dtheta2"]
    else:
        n, m, own_p = 2, 1, 1
        model = {"kind": USER_KIND, "mass": draw(positive), "length": draw(positive), "damping": draw(st.floats(0, 5))}
        names = ["theta", "omega"]
    doc: dict[str, Any] = {"model": model}

    # model.C and [output] both define y: refused together, so a valid document has one
    mode = "own" if "C" in model else draw(st.sampled_from(["measured", "C", "own"]))
    if mode == "measured":
        measured = draw(st.lists(st.sampled_from(names), min_size=1, max_size=n, unique=True))
        doc["output"] = {"measured": measured}
        p = len(measured)
    elif mode == "C":
        p = draw(st.integers(1, 3))
        doc["output"] = {"C": draw(st.lists(st.lists(moderate, min_size=n, max_size=n), min_size=p, max_size=p))}
    else:
        p = own_p

    vec = lambda k, el=moderate: st.lists(el, min_size=k, max_size=k)  # noqa: E731
    traj: dict[str, Any] = {"x_initial": draw(vec(n)), "u_max": draw(vec(m, positive))}
    if draw(st.booleans()):
        traj["objective"] = "time"
        traj["x_final"] = draw(vec(n))
        if draw(st.booleans()):
            traj["segments"] = draw(st.integers(1, 50))
        else:
            traj["sample_time"] = draw(positive)
            traj["max_segments"] = draw(st.integers(1, 300))
    else:
        traj["objective"] = "quadratic"
        T = draw(st.sampled_from([0.01, 0.05, 0.1, 0.2, 0.25, 0.5]))
        N = draw(st.integers(1, 40))
        traj["final_time"] = N * T
        if draw(st.booleans()):
            traj["segments"] = N
        else:
            traj["sample_time"] = T
        for key, size in (("Qx", n), ("Ru", m), ("Fx", n)):
            if draw(st.booleans()):
                traj[key] = draw(psd_matrix(size, False))
        if draw(st.booleans()):
            traj["x_ref"] = draw(vec(n))
        if draw(st.booleans()):
            traj["u_ref"] = draw(vec(m))
        if draw(st.booleans()):
            traj["x_final"] = draw(vec(n))
            traj["terminal_constraint"] = draw(st.booleans())
    if draw(st.booleans()):
        # bounds that contain both x_initial and x_final (a target outside them is invalid)
        ends = [traj["x_initial"]] + ([traj["x_final"]] if "x_final" in traj else [])
        low, high = [min(v) for v in zip(*ends)], [max(v) for v in zip(*ends)]
        traj["x_min"] = [x - draw(st.one_of(st.just(math.inf), st.floats(0, 5))) for x in low]
        traj["x_max"] = [x + draw(st.one_of(st.just(math.inf), st.floats(0, 5))) for x in high]
    for key in ("substeps", "starts"):
        if draw(st.booleans()):
            traj[key] = draw(st.integers(1, 20))
    doc["trajectory"] = traj

    noise = {"Sigma0": draw(psd_matrix(n, False)), "Xi": draw(psd_matrix(n, False)), "Theta": draw(psd_matrix(p, True))}
    if draw(st.booleans()):
        noise["x0_mean"] = draw(vec(n))
    doc["noise"] = noise
    doc["cost"] = {"Q0": draw(psd_matrix(n, False)), "R0": draw(psd_matrix(m, True)), "F0": draw(psd_matrix(n, False))}
    doc["design"] = {"method": draw(st.sampled_from(["digital", "discrete", "emulated"]))}
    sim: dict[str, Any] = {}
    for key, lo in (("runs", 1), ("seed", 0), ("store_runs", 0), ("chunk_size", 1), ("noise_substeps", 1)):
        if draw(st.booleans()):
            sim[key] = draw(st.integers(lo, 10**6))
    if draw(st.booleans()):
        sim["u_limit"] = draw(vec(m, positive))
    if draw(st.booleans()):
        if model_kind == "two_link":
            sim["plant"] = {"m2": draw(positive)}
        elif model_kind == "pendulum":
            sim["plant"] = {"mass": draw(positive)}
        else:
            sim["plant"] = {"A": draw(st.lists(st.lists(moderate, min_size=n, max_size=n), min_size=n, max_size=n))}
    doc["simulation"] = sim
    return doc


@FUZZ
@given(doc=valid_documents())
@pytest.mark.slow
def test_random_valid_configs_load_and_round_trip(workdir, doc):
    cfg = check_text(_dump(doc), workdir)
    assert cfg is not None, "a valid config was rejected"
    assert cfg.n == len(doc["trajectory"]["x_initial"])
    assert cfg.m == len(doc["trajectory"]["u_max"])
    assert cfg.noise.Theta.shape == (cfg.p, cfg.p)
    for key in ("Sigma0", "Xi", "Theta"):
        M = np.array(doc["noise"][key])
        np.testing.assert_array_equal(getattr(cfg.noise, key), np.diag(M) if M.ndim == 1 else M)


@settings(FUZZ, max_examples=examples(100))
@given(doc=valid_documents(), data=st.data())
@pytest.mark.slow
def test_valid_configs_with_one_mutation(workdir, doc, data):
    # one mutation of a random valid config: still a Config or one ConfigError
    mutate(doc, data.draw)
    check_text(_dump(sanitize(doc)), workdir)


def test_fuzz_helpers_write_real_toml():
    assert tomllib.loads(_dump({"d": datetime.date(2024, 1, 2)})) == {"d": datetime.date(2024, 1, 2)}
    assert tomllib.loads(_dump({"a": {"b": [1, 2.5, math.inf]}})) == {"a": {"b": [1, 2.5, math.inf]}}
