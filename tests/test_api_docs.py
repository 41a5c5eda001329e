"""docs/api.md runs: every ```python block of each session, in order, in one namespace per session;
and the flat API's small facts, fast."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "api.md"


def _sessions() -> dict[str, list[str]]:
    """The python blocks of docs/api.md by the ``##`` section they are in."""
    out: dict[str, list[str]] = {}
    section = ""
    for part in re.split(r"^(## .*)$", DOC.read_text(), flags=re.M):
        if part.startswith("## "):
            section = part[3:].strip()
            continue
        blocks = re.findall(r"^```python\n(.*?)^```$", part, flags=re.M | re.S)
        if blocks:
            out.setdefault(section, []).extend(blocks)
    return out


def test_the_doc_has_its_three_sessions():
    sessions = _sessions()
    assert len(sessions) == 3 and all(len(b) >= 2 for b in sessions.values()), list(sessions)


@pytest.mark.slow
@pytest.mark.parametrize("section", list(_sessions()))
def test_every_block_of_a_session_runs_in_order(section, monkeypatch):
    monkeypatch.chdir(ROOT)  # the sessions name configs/ from the repository's root
    namespace: dict = {"__name__": "api_session"}
    for i, block in enumerate(_sessions()[section]):
        try:
            exec(compile(block, f"docs/api.md [{section}] block {i + 1}", "exec"), namespace)
        except Exception as exc:  # say which block: the traceback's file name says it too
            raise AssertionError(f"block {i + 1} of {section!r} failed: {type(exc).__name__}: {exc}") from exc


def test_importing_the_package_imports_no_stage():
    # the command line imports the package first: the API's names must cost it nothing
    code = ("import sys, dlqg_cli; assert 'load_config' in dir(dlqg_cli); "
            "print(sorted(m for m in sys.modules if m.startswith('dlqg_cli')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={"PYTHONPATH": str(ROOT), "PATH": ""}).stdout
    assert out.strip() == "['dlqg_cli']", out


def test_the_api_runs_the_stages_in_memory(lti_config, tmp_path):
    import dlqg_cli as dlqg
    from dlqg_cli.errors import ConfigError

    cfg = dlqg.load_config(lti_config, overrides={"simulation.runs": 64, "simulation.store_runs": 2})
    assert cfg.simulation.runs == 64 and "simulation.runs" in cfg.overridden
    assert dlqg.load_config(lti_config, overrides=["simulation.runs=64"]).simulation.runs == 64
    traj = dlqg.optimize(cfg)
    assert isinstance(traj, dlqg.Trajectory) and traj.path is None
    lin = dlqg.linearize(cfg, traj)
    des = dlqg.design(cfg, lin, method="discrete")
    assert isinstance(des, dlqg.Design) and des.method == "discrete"
    sim = dlqg.simulate(cfg, des, seed=2)
    assert isinstance(sim, dlqg.Simulation) and sim.runs == 64 and sim["stored/x"].shape[0] == 2
    # the stage subpackages stay modules (their functions, their monkeypatching) and run the stage when called
    import dlqg_cli.design

    assert dlqg.design is dlqg_cli.design and callable(dlqg_cli.design.design)
    written = des.to_artifact(tmp_path / "c.h5")
    back = dlqg.read(written.path)
    assert isinstance(back, dlqg.Design) and np.array_equal(back.L, des.L)
    assert dlqg.simulate(cfg, back, seed=2).mean_cost == sim.mean_cost  # from the file, bit for bit
    with pytest.raises(ConfigError, match="dotted key"):
        dlqg.load_config(lti_config, overrides={"runs": 1})
    other = dlqg.override(cfg, {"noise.Theta": [[4e-4]]})
    from dlqg_cli.errors import ArtifactError

    with pytest.raises(ArtifactError, match="noise.Theta"):  # a design is simulated with its own noise only
        dlqg.simulate(other, des)


def test_a_model_object_is_a_config(user_model):
    import dlqg_cli as dlqg

    cfg = dlqg.make_config(user_model.DampedPendulum(mass=2.0, length=0.5, damping=0.05),
                      trajectory=dict(objective="time", x_initial=[0.0, 0.0], x_final=[1.0, 0.0], u_max=[5.0],
                                      segments=10),
                      noise=dict(Sigma0=np.diag([1e-4, 1e-4]), Xi=np.diag([0.0, 1e-2]), Theta=[[1e-4]]),
                      cost=dict(Q0=np.diag([1.0, 0.1]), R0=[[0.1]], F0=np.diag([10.0, 1.0])))
    assert (cfg.n, cfg.m, cfg.p) == (2, 1, 1)
    res = dlqg.run(cfg, runs=64, seed=0)
    assert res.trajectory.converged and res.simulation.runs == 64
    # the same plant from its factory gives the same numbers
    file_cfg = dlqg.override(cfg, {"model": {"kind": "example_user_model:pendulum", "mass": 2.0, "length": 0.5,
                                             "damping": 0.05}})
    assert dlqg.optimize(file_cfg).final_time == res.trajectory.final_time


def test_the_api_designs_for_a_delay_and_the_current_estimator(lti_config, tmp_path):
    import dlqg_cli as dlqg
    from dlqg_cli.design import design as core
    from dlqg_cli.errors import ArtifactError

    cfg = dlqg.load_config(lti_config)
    traj = dlqg.optimize(cfg)
    N = traj.t_samples.size - 1
    lin = dlqg.linearize(cfg, traj, delay=0.01)
    assert lin.delay == 0.01 and lin.t_grid.shape[0] == 2 * N  # the switching grid: two parts per interval
    des = dlqg.design(cfg, lin, estimator="current", delay=0.01)
    assert (des.estimator, des.delay) == ("current", 0.01)
    n, m, p = cfg.n, cfg.m, cfg.p
    for name, shape in {"Lu": (N, m, m), "Gamma1": (N, n, m), "Gamma2": (N, n, m), "K": (N, n, p),
                        "P_filtered": (N, n, n)}.items():
        assert des[name].shape == shape, name
    # the stage only threads the keys through: the core called directly on the same arrays, bit for bit
    s_grid = (lin.t_grid.shape[1] - 1) // 2
    ref = core(lin.t_samples, lin.t_grid, lin.A, lin.B, lin.C, cfg.cost.Q0, cfg.cost.R0, cfg.cost.F0,
               cfg.noise.Xi, cfg.noise.Sigma0, cfg.noise.Theta, cfg.noise.x0_mean - lin.x_nominal[0], s_grid,
               "digital", estimator="current", delay=0.01)
    for name in ("L", "H", "Lu", "K", "P_filtered"):
        np.testing.assert_array_equal(des[name], getattr(ref, name))
    assert des.expected_cost == ref.expected_cost
    # Gamma's two parts (before and after the switch) add up to it, to round-off of one addition
    np.testing.assert_allclose(des.Gamma1 + des.Gamma2, des.Gamma, rtol=0, atol=1e-15)
    comp = des.compensator()
    assert comp.timed and (comp.estimator, comp.delay) == ("current", 0.01)
    assert np.array_equal(comp.K, des.K) and np.array_equal(comp.Lu, des.Lu)
    back = dlqg.read(des.to_artifact(tmp_path / "timed.h5").path)
    assert back.timing().keys() == des.timing().keys()
    assert all(np.array_equal(back.timing()[k], v) for k, v in des.timing().items())
    # a delay the linearization was not made for is refused, naming the key and the way out
    with pytest.raises(ArtifactError, match=r"design.delay = 0 s.*dlqg.linearize\(cfg, traj, delay="):
        dlqg.design(cfg, dlqg.linearize(cfg, traj), delay=0.01)


def test_each_stage_module_is_callable_by_its_own_class(monkeypatch):
    import importlib
    import importlib.util
    import sys
    import types

    import dlqg_cli
    from dlqg_cli import api

    # every public name that is also a submodule: the module is what the name gives, and it is callable
    stages = [name for name in dlqg_cli.__all__ if importlib.util.find_spec(f"dlqg_cli.{name}") is not None]
    assert set(stages) >= {"optimize", "linearize", "design", "simulate", "export", "sweep"}, stages
    for name in stages:
        module = importlib.import_module(f"dlqg_cli.{name}")
        assert isinstance(module, types.ModuleType) and type(module) is not types.ModuleType
        assert getattr(dlqg_cli, name) is module
        monkeypatch.setattr(api, name, lambda *a, _name=name, **k: (_name, a, k))
        assert module(1, key=2) == (name, (1,), {"key": 2})  # the API function of its name, arguments as given
    # no import hook of the package's own (the editable install's finder is pip's): the modules set their class
    assert not any(getattr(f, "__module__", "").startswith("dlqg_cli") for f in sys.meta_path)
