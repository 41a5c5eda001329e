"""Robots from their URDF: Pinocchio against independent truth, the compiled tree kernels
against Pinocchio, the URDF pipeline against the built-in two-link one, and bad URDFs."""

from __future__ import annotations

import hashlib
import re
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis_profiles import examples
from typer.testing import CliRunner

pytest.importorskip("pinocchio")

from dlqg_cli.cli import app  # noqa: E402
from dlqg_cli.config import load_config  # noqa: E402
from dlqg_cli.errors import ConfigError  # noqa: E402
from dlqg_cli.models.two_link import TwoLink, TwoLinkParams  # noqa: E402
from dlqg_cli.models.urdf import URDFModel  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
ROBOTS = ROOT / "configs" / "robots"
IBM = ROBOTS / "ibm7535.urdf"
PUMA = ROBOTS / "puma560.urdf"
runner = CliRunner()

# A branched tree with every joint kind the kernels model: revolute about aligned and
# unaligned axes, continuous, prismatic, a fixed joint merging two links, turned origins.
BRANCHED = """<?xml version="1.0"?>
<robot name="branched">
  <link name="base"/>
  <link name="torso"><inertial><origin xyz="0.01 0.02 0.3" rpy="0.1 0.2 0.3"/><mass value="5"/>
    <inertia ixx="0.3" ixy="0.01" ixz="0.02" iyy="0.25" iyz="-0.01" izz="0.2"/></inertial></link>
  <link name="left"><inertial><origin xyz="0.2 0 0" rpy="0 0 0"/><mass value="2"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.02"/></inertial></link>
  <link name="left_tip"><inertial><origin xyz="0.1 0.05 0" rpy="0 0.4 0"/><mass value="0.7"/>
    <inertia ixx="0.004" ixy="0.001" ixz="0" iyy="0.005" iyz="0" izz="0.003"/></inertial></link>
  <link name="right"><inertial><origin xyz="0 0.15 0.05" rpy="0 0 0"/><mass value="1.5"/>
    <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.015"/></inertial></link>
  <link name="right_slide"><inertial><origin xyz="0 0 0.1" rpy="0 0 0"/><mass value="0.8"/>
    <inertia ixx="0.003" ixy="0" ixz="0" iyy="0.003" iyz="0" izz="0.001"/></inertial></link>
  <link name="camera"><inertial><origin xyz="0 0 0.02" rpy="0 0 0"/><mass value="0.3"/>
    <inertia ixx="0.0005" ixy="0" ixz="0" iyy="0.0005" iyz="0" izz="0.0004"/></inertial></link>
  <joint name="yaw" type="revolute"><parent link="base"/><child link="torso"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="5"/><dynamics damping="0.3" friction="0.2"/></joint>
  <joint name="left_shoulder" type="revolute"><parent link="torso"/><child link="left"/>
    <origin xyz="0.1 0.2 0.5" rpy="0.3 -0.2 0.1"/><axis xyz="0.6 0 0.8"/>
    <limit lower="-3" upper="3" effort="10" velocity="5"/></joint>
  <joint name="left_wrist" type="continuous"><parent link="left"/><child link="left_tip"/>
    <origin xyz="0.4 0 0" rpy="0 0 0.5"/><axis xyz="0 1 0"/><dynamics damping="0.05"/></joint>
  <joint name="right_shoulder" type="revolute"><parent link="torso"/><child link="right"/>
    <origin xyz="-0.1 -0.2 0.5" rpy="-0.4 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-3" upper="3" effort="10" velocity="5"/></joint>
  <joint name="right_slide" type="prismatic"><parent link="right"/><child link="right_slide"/>
    <origin xyz="0 0.3 0" rpy="0 0.2 0"/><axis xyz="0 0.6 -0.8"/>
    <limit lower="-0.2" upper="0.2" effort="10" velocity="1"/><dynamics damping="2" friction="1"/></joint>
  <joint name="camera_mount" type="fixed"><parent link="torso"/><child link="camera"/>
    <origin xyz="0 0 0.7" rpy="0 0 0"/></joint>
</robot>
"""


@pytest.fixture(scope="module")
def branched(tmp_path_factory):
    path = tmp_path_factory.mktemp("robots") / "branched.urdf"
    path.write_text(BRANCHED)
    return path


def _states(model, rng, rows=200):
    x = rng.uniform(-2.0, 2.0, (rows, model.n))
    u = rng.uniform(-5.0, 5.0, (rows, model.m))
    return x, u


def _rel(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


# -- Pinocchio against the paper's two-link equations ---------------------------------------
@pytest.mark.parametrize("gravity, friction", [(0.0, False), (9.81, False), (9.81, True)])
def test_pinocchio_has_the_paper_two_link_dynamics(gravity, friction):
    # gravity in the plane of motion along -y is the paper's g (G1, G2 in cos theta)
    kw = dict(coulomb=(1.5, 0.7), viscous=(0.4, 0.2), coulomb_width=0.05) if friction else {}
    paper = TwoLink(TwoLinkParams(gravity=gravity, **kw))
    robot = URDFModel(IBM, gravity=(0.0, -gravity, 0.0), **({} if not friction else
                      dict(coulomb=[1.5, 0.7], viscous=[0.4, 0.2], coulomb_width=0.05)))
    x, u = _states(robot, np.random.default_rng(0), 100)
    for name in ("f", "dfdx", "dfdu"):
        ref = getattr(paper, name)(x, u, 0.0)
        # 1e-12: two round-off-exact evaluations of the same equations (observed ~1e-15)
        assert _rel(getattr(robot, "pinocchio_" + name)(x, u, 0.0), ref) < 1e-12, name
        assert _rel(getattr(robot, name)(x, u, 0.0), ref) < 1e-12, name


def test_puma_gravity_torques_are_corkes():
    # p560.gravload(qz) and p560.gravload(qn) as printed by Corke's Robotics Toolbox (4 digits)
    robot = URDFModel(PUMA)
    for q, expected in (([0, 0, 0, 0, 0, 0], [0, 37.4837, 0.2489, 0, 0, 0]),
                        ([0, np.pi / 4, np.pi, 0, np.pi / 4, 0], [0, 31.6399, 6.0351, 0, 0.0283, 0])):
        x = np.concatenate([q, np.zeros(6)])
        # at rest, with no input, M qdd = -g(q)
        qdd = robot.f(x, np.zeros(6), 0.0)[6:]
        tau = -robot.mass_matrix(np.array(q)) @ qdd
        np.testing.assert_allclose(tau, expected, atol=1e-4)


# -- the compiled kernels against Pinocchio ---------------------------------------------------
@pytest.mark.parametrize("robot", ["ibm", "puma", "puma3", "branched", "branched_locked"])
def test_the_compiled_tree_dynamics_are_pinocchios(robot, branched):
    model = {
        "ibm": lambda: URDFModel(IBM, coulomb=[1.0, 0.5], viscous=[0.3, 0.1], armature=[0.2, 0.05]),
        "puma": lambda: URDFModel(PUMA, armature=[0.78, 2.3, 0.58, 0.19, 0.17, 0.19]),
        "puma3": lambda: URDFModel(PUMA, joints=["shoulder", "elbow", "wrist_pitch"], coulomb_width=0.05),
        "branched": lambda: URDFModel(branched, gravity=(0.3, -1.0, -9.81), armature=[0.1, 0, 0.02, 0, 0.3]),
        "branched_locked": lambda: URDFModel(branched, joints=["yaw", "left_wrist", "right_slide"]),
    }[robot]()
    x, u = _states(model, np.random.default_rng(1))
    for name in ("f", "dfdx", "dfdu"):
        mine, ref = getattr(model, name)(x, u, 0.0), getattr(model, "pinocchio_" + name)(x, u, 0.0)
        # 1e-12: the same mechanics by two round-off-exact algorithms (RNEA/CRBA vs ABA)
        assert _rel(mine, ref) < 1e-12, name


def test_the_jacobians_are_the_derivatives_of_f(branched):
    model = URDFModel(branched, gravity=(0.3, -1.0, -9.81))
    rng = np.random.default_rng(2)
    x, u = _states(model, rng, 5)
    h = 1e-6
    for r in range(5):
        fd_x = np.stack([(model.f(x[r] + h * e, u[r], 0.0) - model.f(x[r] - h * e, u[r], 0.0)) / (2 * h)
                         for e in np.eye(model.n)], axis=-1)
        fd_u = np.stack([(model.f(x[r], u[r] + h * e, 0.0) - model.f(x[r], u[r] - h * e, 0.0)) / (2 * h)
                         for e in np.eye(model.m)], axis=-1)
        # central differences: truncation h^2 |f'''| and cancellation eps |f| / h, both ~1e-9 here
        np.testing.assert_allclose(model.dfdx(x[r], u[r], 0.0), fd_x, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(model.dfdu(x[r], u[r], 0.0), fd_u, rtol=1e-6, atol=1e-6)


def test_leading_axes_broadcast():
    model = URDFModel(IBM)
    x = np.random.default_rng(3).uniform(-1, 1, (3, 4, 4))
    u = np.ones(2)
    assert model.f(x, u, 0.0).shape == (3, 4, 4)
    assert model.dfdx(x, u, 0.0).shape == (3, 4, 4, 4)
    assert model.dfdu(x, u, 0.0).shape == (3, 4, 4, 2)
    np.testing.assert_array_equal(model.f(x, u, 0.0)[1, 2], model.f(x[1, 2], u, 0.0))


def test_the_free_frictionless_arm_conserves_energy_to_fourth_order():
    # with its rotor inertias (Corke's Jm G^2): without them the flange's 4e-5 kg m^2 is stiff
    model = URDFModel(PUMA, gravity=(0, 0, 0), armature=[0.78, 2.3, 0.58, 0.19, 0.17, 0.19],
                      viscous=np.zeros(6), coulomb=np.zeros(6))
    x0 = np.array([0.1, 0.4, -0.3, 0.2, 0.5, -0.1, 1.0, -0.8, 1.2, 2.0, -1.5, 3.0])
    u = np.zeros(6)
    E0 = model.kinetic_energy(x0)

    def drift(steps, T=1.0):
        h, x = T / steps, x0.copy()
        for _ in range(steps):
            k1 = model.f(x, u, 0.0)
            k2 = model.f(x + 0.5 * h * k1, u, 0.0)
            k3 = model.f(x + 0.5 * h * k2, u, 0.0)
            k4 = model.f(x + h * k3, u, 0.0)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return abs(model.kinetic_energy(x) - E0)

    e1, e2 = drift(200), drift(400)
    assert e1 < 1e-4 * E0
    # RK4: halving the step divides the error by 2^4 = 16 (asymptotically; 12..20 allows the next term)
    assert 12 < e1 / e2 < 20, (e1, e2)


def test_an_encoding_declaration_is_read(tmp_path):
    path = tmp_path / "arm.urdf"
    path.write_text(_IBM_TEXT.replace('<?xml version="1.0"?>', '<?xml version="1.0" encoding="utf-8"?>'))
    assert URDFModel(path).joint_names == ("joint1", "joint2")


def test_names_units_and_the_locked_joints(branched):
    model = URDFModel(branched, joints=["yaw", "right_slide"])
    assert model.state_names == ("q_yaw", "q_right_slide", "v_yaw", "v_right_slide")
    assert model.input_names == ("tau_yaw", "tau_right_slide")
    assert model.state_units == ("rad", "m", "rad/s", "m/s")
    assert model.input_units == ("N m", "N")
    np.testing.assert_array_equal(model.viscous, [0.3, 2.0])  # the URDF's <dynamics damping>
    np.testing.assert_array_equal(model.coulomb, [0.2, 1.0])


def test_link_masses_change_the_plant(branched):
    light, heavy = URDFModel(branched), URDFModel(branched, link_masses={"right_slide": 1.6})
    x, u = _states(light, np.random.default_rng(4), 10)
    assert not np.allclose(light.f(x, u, 0.0), heavy.f(x, u, 0.0))
    np.testing.assert_allclose(heavy.f(x, u, 0.0), heavy.pinocchio_f(x, u, 0.0), rtol=1e-12, atol=1e-12)


def test_the_model_has_compiled_kernels():
    from dlqg_cli.models.compiled import kernels_of

    k = kernels_of(URDFModel(IBM))
    assert (k.n, k.m, k.p) == (4, 2, 4)


def test_a_robot_of_one_joint(tmp_path):
    # the IBM arm with its second joint fixed: one movable joint, whose 6 x 1 Jacobian Pinocchio
    # hands over as a vector; the tree dynamics agree with its ABA to round-off, as for two joints
    text = IBM.read_text().replace('<joint name="joint2" type="revolute">', '<joint name="joint2" type="fixed">')
    assert text != IBM.read_text()
    (tmp_path / "robot.urdf").write_text(text)
    model = URDFModel(tmp_path / "robot.urdf")
    assert (model.n, model.m) == (2, 1)
    x, u = _states(model, np.random.default_rng(5), 10)
    np.testing.assert_allclose(model.f(x, u, 0.0), model.pinocchio_f(x, u, 0.0), rtol=1e-12, atol=1e-12)


# -- bad input ----------------------------------------------------------------------------------
def _config(tmp_path, model_lines, urdf_text=None, name="robot.urdf"):
    if isinstance(urdf_text, bytes):
        (tmp_path / name).write_bytes(urdf_text)
    elif urdf_text is not None:
        (tmp_path / name).write_text(urdf_text)
    text = textwrap.dedent(f"""\
        [model]
        kind = "urdf"
        {model_lines}
        """)
    path = tmp_path / "c.toml"
    path.write_text(text)
    return path


_IBM_TEXT = IBM.read_text()


@pytest.mark.parametrize("model_lines, urdf_text, needles", [
    ('urdf = "missing.urdf"', None, ["model.urdf", "no such file: missing.urdf"]),
    ('urdf = "robot.urdf"', "<robot><link name='a'>", ["model.urdf", "not well-formed XML"]),
    ('urdf = "robot.urdf"', "<sdf/>", ["not a URDF"]),
    ('urdf = "robot.urdf"\njoints = ["joint3"]', _IBM_TEXT, ["model.joints", "'joint3' does not exist",
                                                             "joint1, joint2"]),
    ('urdf = "robot.urdf"\njoints = ["joint2", "joint1"]', _IBM_TEXT, ["model.joints", "tree order"]),
    ('urdf = "robot.urdf"', _IBM_TEXT.replace('type="revolute">\n    <parent link="base"/>',
                                              'type="floating">\n    <parent link="base"/>'),
     ["'joint1' is floating", "fixed-base"]),
    ('urdf = "robot.urdf"', _IBM_TEXT.replace('type="revolute">\n    <parent link="base"/>',
                                              'type="planar">\n    <parent link="base"/>'), ["planar"]),
    ('urdf = "robot.urdf"', _IBM_TEXT.replace('<axis xyz="0 0 1"/>\n    <limit lower="-3.2" upper="3.2" '
                                              'effort="9"', '<axis xyz="0 0 1"/><mimic joint="joint1"/>\n    '
                                              '<limit lower="-3.2" upper="3.2" effort="9"'), ["mimic"]),
    ('urdf = "robot.urdf"', _IBM_TEXT.replace('izz="0.273"', 'izz="-0.273"'),
     ["'link2'", "not positive definite"]),
    ('urdf = "robot.urdf"', _IBM_TEXT.replace('<mass value="21.0"/>', '<mass value="0"/>').replace(
        'ixx="0.1365" ixy="0" ixz="0" iyy="0.1365" iyz="0" izz="0.273"',
        'ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"'), ["zero-mass chain", "joint2"]),
    ('urdf = "robot.urdf"', _IBM_TEXT.replace('<parent link="link1"/>', '<parent link="link7"/>'),
     ["Pinocchio cannot read robot.urdf", "parent link [link7] of joint [joint2] not found"]),
    ('urdf = "robot.urdf"', _IBM_TEXT.replace('<axis xyz="0 0 1"/>', '<axis xyz="0 0 0"/>', 1),
     ["'joint1' has axis xyz='0 0 0'"]),
    ('urdf = "robot.urdf"\nviscous = [1.0]', _IBM_TEXT, ["model.viscous", "expected 2 entries"]),
    ('urdf = "robot.urdf"\ngravity = 5', _IBM_TEXT, ["model.gravity", "expected an array of 3 numbers"]),
    ('urdf = 3', None, ["model.urdf", "expected a file path"]),
    ('joints = ["a"]', None, ["model.urdf", "missing"]),
    ('urdf = "."', None, ["model.urdf", "cannot read ."]),
    ('urdf = "robot.urdf"', b"<robot>\xff\xfe</robot>", ["model.urdf", "cannot read robot.urdf", "utf-8"]),
    # the simulated plant's overrides are named as such
    ('urdf = "robot.urdf"\n\n[simulation.plant]\nviscous = [1.0]', _IBM_TEXT,
     ["simulation.plant.viscous: expected 2 entries"]),
    ('urdf = "robot.urdf"\n\n[simulation.plant]\nlink_masses = { link9 = 1.0 }', _IBM_TEXT,
     ["simulation.plant.link_masses.link9: ", "no link 'link9'", "link1, link2"]),
    ('urdf = "robot.urdf"\n\n[simulation.plant]\nurdf = "other.urdf"', _IBM_TEXT,
     ["simulation.plant.urdf: no such file: other.urdf"]),
    ('urdf = "robot.urdf"\n\n[simulation.plant]\ncoulomb = [1.0, -1.0]', _IBM_TEXT,
     ["simulation.plant.coulomb: entries must be non-negative"]),
    ('urdf = "robot.urdf"\n\n[simulation.plant]\ncoulomb = { joint9 = 1.0 }', _IBM_TEXT,
     ["simulation.plant.coulomb.joint9: 'joint9' is not an actuated joint; they are joint1, joint2"]),
    ('urdf = "robot.urdf"\nviscous = { joint1 = -0.5 }', _IBM_TEXT, ["model.viscous.joint1: must be non-negative"]),
])
def test_bad_urdf_input_is_one_config_error(tmp_path, model_lines, urdf_text, needles):
    path = _config(tmp_path, model_lines, urdf_text)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    message = str(err.value)
    assert "\n" not in message
    for needle in needles:
        assert needle in message, message
    # the command line: the same line, exit 2, no traceback, nothing written
    out = tmp_path / "t.h5"
    r = runner.invoke(app, ["optimize", str(path), "-o", str(out)])
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output and needles[-1] in r.output
    assert len(r.output.strip().splitlines()) == 1, r.output
    assert not out.exists()


def test_bad_urdf_exits_2_in_one_line(tmp_path):
    path = _config(tmp_path, 'urdf = "robot.urdf"', "<robot><link name='a'>")
    r = runner.invoke(app, ["optimize", str(path), "-o", str(tmp_path / "t.h5")])
    assert r.exit_code == 2
    assert "Traceback" not in r.output
    assert "not well-formed XML" in r.output


def test_without_pinocchio_the_error_says_how_to_install_it(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "pinocchio", None)  # import pinocchio raises ImportError
    path = _config(tmp_path, 'urdf = "robot.urdf"', _IBM_TEXT)
    with pytest.raises(ConfigError, match=r"pip install 'dlqg-cli\[robots\]'"):
        load_config(path)
    r = runner.invoke(app, ["optimize", str(path), "-o", str(tmp_path / "t.h5")])
    assert r.exit_code == 2 and "Traceback" not in r.output
    assert "install the robots extra: pip install 'dlqg-cli[robots]'" in r.output


_MUTABLE = [m.start() for m in re.finditer(r'"[^"]*"', _IBM_TEXT)]  # every attribute value


@settings(max_examples=examples(100), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_damaged_urdf_is_read_or_refused_in_one_line(tmp_path, data):
    # the IBM URDF with one attribute value replaced or one stretch of text cut out: either a
    # robot (the damage was harmless) or one ConfigError, never another exception
    text = _IBM_TEXT
    if data.draw(st.booleans(), label="replace a value"):
        at = data.draw(st.sampled_from(_MUTABLE), label="value at")
        end = text.index('"', at + 1)
        value = data.draw(st.one_of(st.sampled_from(["", "0", "-1", "nan", "inf", "1e308", "a b", "0 0 0",
                                                     "fixed", "floating", "link1", "<", "&amp;"]),
                                    st.text(max_size=8)), label="new value")
        text = text[:at + 1] + value.replace('"', "") + text[end:]
    else:
        start = data.draw(st.integers(0, len(text) - 1), label="cut from")
        text = text[:start] + text[start + data.draw(st.integers(1, 200), label="cut length"):]
    path = _config(tmp_path, 'urdf = "robot.urdf"', text)
    try:
        load_config(path)
    except ConfigError as exc:
        assert "\n" not in str(exc) and str(exc).startswith(str(path)), str(exc)


def test_the_two_link_config_does_not_import_pinocchio():
    import subprocess

    code = ("import sys; from dlqg_cli.config import load_config; load_config('configs/ibm7535_angles.toml'); "
            "print('pinocchio' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# -- the paper's case through the URDF path ---------------------------------------------------
@pytest.mark.slow
def test_the_urdf_ibm_pipeline_is_the_two_link_one(tmp_path):
    import h5py

    out = {}
    for name in ("ibm7535_angles", "ibm7535_urdf"):
        d = tmp_path / name
        r = runner.invoke(app, ["run", str(ROOT / "configs" / f"{name}.toml"), "-o", str(d), "--runs", "200"])
        assert r.exit_code == 0, r.output
        out[name] = d
    a, b = out["ibm7535_angles"], out["ibm7535_urdf"]
    with h5py.File(a / "trajectory.h5") as ta, h5py.File(b / "trajectory.h5") as tb:
        # 1e-9: the two models agree to ~1e-15; the optimiser's KKT solve amplifies that little
        assert tb.attrs["final_time"] == pytest.approx(ta.attrs["final_time"], rel=1e-9)
    with h5py.File(a / "controller.h5") as ca, h5py.File(b / "controller.h5") as cb:
        assert cb.attrs["expected_cost"] == pytest.approx(ca.attrs["expected_cost"], rel=1e-9)
        for gain in ("L", "H"):
            ga, gb = ca[gain][()], cb[gain][()]
            assert np.max(np.abs(ga - gb)) <= 1e-8 * np.max(np.abs(ga)), gain
    with h5py.File(a / "simulation.h5") as sa, h5py.File(b / "simulation.h5") as sb:
        # the same seed, the same plant to round-off: the same Monte-Carlo
        assert sb.attrs["mean_cost"] == pytest.approx(sa.attrs["mean_cost"], rel=1e-9)


def test_a_payload_in_simulation_plant_changes_only_the_simulated_plant(tmp_path):
    path = _config(tmp_path, 'urdf = "robot.urdf"\n\n[simulation.plant]\nlink_masses = { link2 = 25.0 }', _IBM_TEXT)
    cfg = load_config(path)
    design, plant = cfg.design_model(), cfg.simulation_plant()
    x = np.array([0.1, 0.2, 0.3, 0.4])
    u = np.array([1.0, 1.0])
    np.testing.assert_allclose(design.f(x, u, 0.0), URDFModel(IBM).f(x, u, 0.0), rtol=0, atol=0)
    np.testing.assert_allclose(plant.f(x, u, 0.0), URDFModel(IBM, link_masses={"link2": 25.0}).f(x, u, 0.0),
                               rtol=0, atol=0)
    assert not np.allclose(design.f(x, u, 0.0), plant.f(x, u, 0.0))


def test_the_plant_changes_the_friction_of_named_joints_only(tmp_path):
    from dlqg_cli.config import parse_config_text

    path = _config(tmp_path, 'urdf = "robot.urdf"\nviscous = [0.5, 0.25]\ncoulomb = { joint2 = 0.3 }\n\n'
                             '[simulation.plant]\nviscous = { joint2 = 1.0 }\ncoulomb = { joint1 = 2.0 }', _IBM_TEXT)
    cfg = load_config(path)
    design, plant = cfg.design_model(), cfg.simulation_plant()
    np.testing.assert_array_equal(design.viscous, [0.5, 0.25])
    np.testing.assert_array_equal(design.coulomb, [0.0, 0.3])  # joint1: the URDF's (none)
    np.testing.assert_array_equal(plant.viscous, [0.5, 1.0])
    np.testing.assert_array_equal(plant.coulomb, [2.0, 0.3])
    again = parse_config_text(cfg.to_toml(), base_dir=tmp_path)  # what an artifact records reads back the same
    np.testing.assert_array_equal(again.simulation_plant().coulomb, [2.0, 0.3])


def test_an_unknown_link_in_link_masses_names_the_links(tmp_path):
    path = _config(tmp_path, 'urdf = "robot.urdf"\nlink_masses = { link9 = 1.0 }', _IBM_TEXT)
    with pytest.raises(ConfigError, match=r"model.link_masses.link9: .*no link 'link9'.*link1, link2"):
        load_config(path)


def test_the_urdf_digest_is_part_of_the_config(tmp_path):
    from dlqg_cli.pipeline import FILES_ATTR, provenance_attrs

    path = _config(tmp_path, 'urdf = "robot.urdf"', _IBM_TEXT)
    before = load_config(path)
    assert provenance_attrs(before)[FILES_ATTR] == {"model.urdf": hashlib.sha256(_IBM_TEXT.encode()).hexdigest()}
    (tmp_path / "robot.urdf").write_text(_IBM_TEXT.replace('<mass value="21.0"/>', '<mass value="22.0"/>'))
    after = load_config(path)
    assert after.to_toml() == before.to_toml()  # the config's keys are the same...
    assert after.model.files != before.model.files and after != before  # ...its robot is not


@pytest.mark.slow
def test_a_urdf_changed_between_stages_is_refused(tmp_path):
    (tmp_path / "robots").mkdir()
    (tmp_path / "robots" / "ibm7535.urdf").write_text(_IBM_TEXT)
    cfg = tmp_path / "ibm.toml"
    cfg.write_text((ROOT / "configs" / "ibm7535_urdf.toml").read_text())
    traj, lin = tmp_path / "t.h5", tmp_path / "l.h5"
    r = runner.invoke(app, ["optimize", str(cfg), "-o", str(traj), "--set", "trajectory.segments=5"])
    assert r.exit_code == 0, r.output
    # a heavier forearm in the same file name: the trajectory is not the new robot's
    (tmp_path / "robots" / "ibm7535.urdf").write_text(_IBM_TEXT.replace('<mass value="21.0"/>',
                                                                         '<mass value="22.0"/>'))
    r = runner.invoke(app, ["linearize", str(cfg), str(traj), "-o", str(lin)])
    assert r.exit_code == 3, r.output
    assert "was made from model.urdf = 'robots/ibm7535.urdf' with sha256 " in r.output
    assert "(it changed since): re-run from `dlqg optimize`" in r.output
    assert not lin.exists()
    (tmp_path / "robots" / "ibm7535.urdf").write_text(_IBM_TEXT)  # the same robot again: accepted
    r = runner.invoke(app, ["linearize", str(cfg), str(traj), "-o", str(lin)])
    assert r.exit_code == 0, r.output


@pytest.mark.slow
def test_the_puma_example_runs_with_its_friction_and_its_export_compiles(tmp_path):
    import h5py

    from dlqg_cli.export.host import compile_object

    cfg = load_config(ROOT / "configs" / "puma560.toml")
    design = cfg.design_model()
    np.testing.assert_array_equal(design.plant.coulomb, [10.6197775, 6.36419655, 0.85444524])  # the URDF's
    out = tmp_path / "run"
    r = runner.invoke(app, ["run", str(ROOT / "configs" / "puma560.toml"), "-o", str(out), "--runs", "100"])
    assert r.exit_code == 0, r.output
    with h5py.File(out / "trajectory.h5") as t:
        assert t.attrs["converged"]
    with h5py.File(out / "controller.h5") as c:
        assert "hold" in c  # the stationary law holding x_final against gravity
    assert (out / "summary.md").exists() and (out / "states.png").exists()
    r = runner.invoke(app, ["export", str(out / "controller.h5"), "--format", "c", "-o", str(tmp_path / "c") + "/"])
    assert r.exit_code == 0, r.output
    compile_object(tmp_path / "c" / "dlqg_controller.c", tmp_path / "c" / "dlqg_controller.o")
