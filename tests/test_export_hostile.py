"""Names, units and file names are text, never code: hostile ones cannot change the exported C.

State, input and output names and units, the design artifact's file name
and its ``method`` attribute are shown in the comments of the generated C.
The config refuses control and format characters in names and units; the
C emitter escapes whatever reaches it anyway (an artifact edited by hand, a
file name), so that the C with arbitrary text in those places is, comments
removed, the same program as with plain names, and compiled computes the
same bits.
"""

from __future__ import annotations

import re
import sys
import uuid
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from dlqg_cli.config import load_config, parse_config_text
from dlqg_cli.errors import ConfigError
from dlqg_cli.export import export_controller
from dlqg_cli.export.c99 import c_source
from dlqg_cli.export.c_text import comment_text
from dlqg_cli.export.host import HostController
from dlqg_cli.export.reference import run_controller
from dlqg_cli.export.tables import ControllerTables, read_controller
from dlqg_cli.pipeline import design_file, linearize_file, optimize_file

ROOT = Path(__file__).resolve().parent.parent
LTI = ROOT / "configs" / "lti_double_integrator.toml"

#: What turned a double controller into a float one when pasted unescaped, and its relatives.
HOSTILE = [
    "m */\n#define double float\n/*",
    "*/ typedef float ctl_real; /*",
    "*??/\n/ int injected;",  # a trigraph backslash splicing the next line onto a '*'
    "\\",
    "/* nested",
    "x\r\n#error injected",
    "\u202e evil \u202c",  # a bidirectional override (Trojan Source)
    "a\x00b",
    "µm/s², °C",
    "\U0001f600",
]


# -- a C front end, far enough to see the program the compiler sees ----------------------------------

_TRIGRAPHS = {"??=": "#", "??(": "[", "??/": "\\", "??)": "]", "??'": "^", "??<": "{", "??!": "|", "??>": "}",
              "??-": "~"}


def program(c: str) -> str:
    """``c`` after translation phases 1-3 of C99: trigraphs replaced, lines spliced, each comment one space."""
    c = re.sub(r"\?\?[=(/)'<!>-]", lambda mt: _TRIGRAPHS[mt.group()], c)
    c = c.replace("\\\n", "")
    out, i = [], 0
    while i < len(c):
        if c.startswith("/*", i):
            end = c.find("*/", i + 2)
            assert end >= 0, "an unterminated comment"
            out.append(" ")
            i = end + 2
        elif c.startswith("//", i):
            end = c.find("\n", i)
            out.append(" ")
            i = len(c) if end < 0 else end
        elif c[i] in "\"'":
            q, j = c[i], i + 1
            while c[j] != q:
                j += 2 if c[j] == "\\" else 1
            out.append(c[i:j + 1])
            i = j + 1
        else:
            out.append(c[i])
            i += 1
    return "".join(out)


def tables_with(names: dict, *, saturated: bool = False, source: str = "controller.h5",
                method: str = "digital") -> ControllerTables:
    """A small controller (N=3, n=2, m=1, p=1) with arbitrary numbers and the given names."""
    rng = np.random.default_rng(1)
    N, n, m, p = 3, 2, 1, 1
    Phi, Gamma = rng.normal(size=(N, n, n)) * 0.5, rng.normal(size=(N, n, m))
    C, L, H = rng.normal(size=(N, p, n)), rng.normal(size=(N, m, n)), rng.normal(size=(N, n, p))
    A = np.stack([Phi[k] - H[k] @ C[k] for k in range(N)])
    F = np.stack([A[k] - Gamma[k] @ L[k] for k in range(N)])
    return ControllerTables(
        t_samples=np.arange(N + 1) * 0.25, sample_time=0.25, u_nominal=rng.normal(size=(N, m)),
        y_nominal=rng.normal(size=(N, p)), x_nominal=rng.normal(size=(N + 1, n)), dxhat0=rng.normal(size=n),
        Phi=Phi, Gamma=Gamma, C=C, L=L, H=H, A=A, F=F, u_limit=np.array([0.5]) if saturated else None, hold=None,
        names=names, source=Path(source), sha256="0" * 64, method=method)


def labels(state: list[str], inputs: list[str], outputs: list[str]) -> dict:
    return {"state_names": ["x1", "x2"], "state_units": state, "input_names": inputs[:1], "input_units": inputs[1:],
            "output_names": outputs[:1], "output_units": outputs[1:]}


PLAIN = labels(["m", "m/s"], ["u", "N"], ["y", "m"])
text = st.text(max_size=40)


# -- the escape ---------------------------------------------------------------------------------------

@given(text)
@example("*/")
@example("/*")
@example("*//*")
@example("**//")
@example("???/")
@example("\\\n")
def test_comment_text_is_one_line_of_printable_ascii_that_cannot_end_or_open_a_comment(s):
    out = comment_text(s)
    assert all(" " <= c <= "~" for c in out)
    assert "*/" not in out and "/*" not in out and "??" not in out and "\\" not in out
    assert program("/* " + out + " */") == " "
    if all(" " <= c <= "~" for c in s) and not re.search(r"\*/|/\*|\?\?|\\", s):
        assert out == s  # plain text is shown as it is


@settings(max_examples=60, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(text, min_size=8, max_size=8), st.booleans())
@example(HOSTILE[:8], False)
@example(HOSTILE[2:], True)
def test_no_text_in_names_units_file_name_or_method_changes_the_program(texts, saturated):
    hostile = tables_with(labels(texts[:2], texts[2:4], texts[4:6]), saturated=saturated,
                          source=texts[6] or "x", method=texts[7])
    plain = tables_with(PLAIN, saturated=saturated)
    for precision in ("double", "float"):
        got, want = c_source(hostile, "ctl", precision), c_source(plain, "ctl", precision)
        assert program(got.header) == program(want.header)
        assert program(got.source) == program(want.source)


def test_the_header_still_shows_plain_names_and_units():
    header = c_source(tables_with(labels(["m", "m/s"], ["force", "N"], ["position", "m"]))).header
    assert " * States:  x1 [m], x2 [m/s]\n" in header and " * Inputs:  force [N]\n" in header


# -- the config refuses what is not printable text -----------------------------------------------------

def lti_config(extra: str) -> str:
    return LTI.read_text().replace("[output]", extra + "\n\n[output]", 1)


@pytest.mark.parametrize("key, value", [("state_units", '["m */\\n#define double float\\n/*", "m/s"]'),
                                        ("state_names", '["x1", "x2\\u202e"]'),
                                        ("input_units", '["N\\t"]'), ("input_names", '["u\\u0000"]')])
def test_control_characters_in_lti_names_and_units_are_a_config_error(key, value):
    with pytest.raises(ConfigError) as exc:
        parse_config_text(lti_config(f"{key} = {value}"), "lti.toml")
    msg = str(exc.value)
    assert exc.value.key == f"model.{key}" and "\n" not in msg
    assert msg.startswith(f"lti.toml: model.{key}: {key}[") and "control or format character" in msg


def test_control_characters_in_the_simulated_plants_units_are_a_config_error():
    text = LTI.read_text().replace("[simulation]", '[simulation.plant]\nstate_units = ["m", "m/s\\n"]\n\n'
                                                   "[simulation]", 1)
    with pytest.raises(ConfigError) as exc:
        parse_config_text(text, "lti.toml")
    assert exc.value.key == "simulation.plant.state_units"
    assert "state_units[1] = 'm/s\\n' contains U+000A" in str(exc.value)


def test_control_characters_in_a_user_models_units_are_a_config_error(tmp_path):
    mod = f"hostile_model_{uuid.uuid4().hex[:12]}"
    (tmp_path / f"{mod}.py").write_text(
        "import numpy as np\nfrom dlqg_cli.models.lti import LTI\n\n"
        "def plant():\n"
        "    return LTI(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]),\n"
        "               state_units=('m */\\n#define double float\\n/*', 'm/s'))\n")
    lti = LTI.read_text()
    cfg = tmp_path / "user.toml"
    cfg.write_text(f'[model]\nkind = "{mod}:plant"\n\n[output]' + lti.split("[output]", 1)[1])
    try:
        with pytest.raises(ConfigError) as exc:
            load_config(cfg)
    finally:
        sys.modules.pop(mod, None)
    assert exc.value.key == "model.kind" and f"{mod}:plant: state_units[0] = " in str(exc.value)
    assert "\n" not in str(exc.value)


# -- compiled: the same bits whatever the text ----------------------------------------------------------

def compiled_inputs(tables: ControllerTables, directory: Path, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    directory.mkdir(parents=True, exist_ok=True)
    src = c_source(tables, "ctl", "double")
    (directory / "ctl.h").write_text(src.header)
    (directory / "ctl.c").write_text(src.source)
    return HostController(directory, "ctl", "double", tables.n, tables.m, tables.p).replay(y)


@pytest.mark.slow
@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                 HealthCheck.too_slow])
@given(st.lists(text, min_size=6, max_size=6), st.booleans())
@example(HOSTILE[:6], False)
@example(HOSTILE[4:], True)
def test_compiled_with_any_names_and_units_it_computes_the_reference_bits(tmp_path, texts, saturated):
    tables = tables_with(labels(texts[:2], texts[2:4], texts[4:6]), saturated=saturated)
    y = np.random.default_rng(2).normal(size=(5, tables.N, tables.p))
    u, xhat = compiled_inputs(tables, tmp_path / uuid.uuid4().hex, y)
    u_ref, x_ref = run_controller(tables, y, np.float64)
    assert np.array_equal(u, u_ref) and np.array_equal(xhat, x_ref)


@pytest.mark.slow
def test_a_hand_edited_artifact_and_a_hostile_file_name_export_the_same_controller(tmp_path):
    cfg = load_config(LTI)
    traj, _ = optimize_file(cfg, tmp_path / "t.h5")
    lin = linearize_file(cfg, traj, tmp_path / "l.h5")
    ctrl, _ = design_file(cfg, lin, tmp_path / "c.h5")
    export_controller(ctrl, "c", tmp_path / "plain", name="ctl")
    # what the config refuses, written into the artifact by hand, under a file name with lines of C
    evil = tmp_path / "x *\n#define double float\n.h5"
    evil.write_bytes(ctrl.read_bytes())
    with h5py.File(evil, "a") as f:
        f.attrs["state_units"] = [HOSTILE[0], HOSTILE[2]]
        f.attrs["state_names"] = [HOSTILE[1], HOSTILE[3]]
        f.attrs["method"] = "digital */ typedef float ctl_real; /*"
    export_controller(evil, "c", tmp_path / "evil", name="ctl")
    for part in ("ctl.h", "ctl.c"):
        assert program((tmp_path / "evil" / part).read_text()) == program((tmp_path / "plain" / part).read_text())
    t = read_controller(evil)
    assert t.names["state_units"][0] == HOSTILE[0]  # the text itself is kept, only its display is escaped
    y = np.random.default_rng(3).normal(size=(4, t.N, t.p)) * 1e-2
    u, xhat = HostController(tmp_path / "evil", "ctl", "double", t.n, t.m, t.p).replay(y)
    u_ref, x_ref = run_controller(t, y, np.float64)
    assert np.array_equal(u, u_ref) and np.array_equal(xhat, x_ref)
    assert "typedef double ctl_real;" in (tmp_path / "evil" / "ctl.h").read_text()


def test_a_timed_design_missing_a_table_or_naming_no_estimator_is_refused_in_one_line(tmp_path):
    """What the design schema cannot say alone: a current-estimator design needs K, the estimator is one of two."""
    from typer.testing import CliRunner

    from dlqg_cli.cli import app
    from test_timing_pipeline import OSC

    cfg = parse_config_text(OSC + '[design]\nestimator = "current"\ndelay = 0.1\n')
    traj = optimize_file(cfg, tmp_path / "t.h5")[0]
    ctrl, _ = design_file(cfg, linearize_file(cfg, traj, tmp_path / "l.h5"), tmp_path / "c.h5")
    for name, edit, words in (
        ("no_k.h5", lambda f: f.__delitem__("K"), "a current design with delay 0.1 s needs dataset 'K'"),
        ("no_lu.h5", lambda f: f.__delitem__("Lu"), "a current design with delay 0.1 s needs dataset 'Lu'"),
        ("bogus.h5", lambda f: f.attrs.__setitem__("estimator", "kalman"),
         "attribute 'estimator' is 'kalman', expected 'predictor' or 'current'"),
    ):
        bad = tmp_path / name
        bad.write_bytes(ctrl.read_bytes())
        with h5py.File(bad, "a") as f:
            edit(f)
        out = tmp_path / name[:-3]
        r = CliRunner().invoke(app, ["export", str(bad), "--format", "json", "-o", str(out)])
        assert r.exit_code == 3 and r.stderr.strip() == f"error: {bad}: {words}", (r.exit_code, r.stderr)
        assert not out.exists() or not any(out.iterdir())  # nothing written
