"""First-run byte-compilation: dlqg's modules get bytecode once, silently, even under PYTHONDONTWRITEBYTECODE."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import dlqg_cli
from dlqg_cli.bytecode import ensure_compiled


def _package_copy(tmp_path: Path) -> Path:
    dst = tmp_path / "dlqg_cli"
    shutil.copytree(Path(dlqg_cli.__file__).parent, dst, ignore=shutil.ignore_patterns("__pycache__"))
    return dst


@pytest.mark.slow
def test_missing_bytecode_is_written_once_and_only_for_the_package(tmp_path):
    pkg = _package_copy(tmp_path)
    (tmp_path / "user_model.py").write_text("x = 1\n")
    assert ensure_compiled(pkg)
    sources = sorted(pkg.rglob("*.py"))
    compiled = sorted(pkg.rglob("*.pyc"))
    assert len(compiled) == len(sources) and all(p.parent.name == "__pycache__" for p in compiled)
    assert not (tmp_path / "__pycache__").exists()  # nothing beside the package
    stamps = {p: p.stat().st_mtime_ns for p in compiled}
    assert ensure_compiled(pkg)
    assert {p: p.stat().st_mtime_ns for p in compiled} == stamps  # current bytecode is left alone


@pytest.mark.slow
def test_the_console_script_compiles_under_dont_write_bytecode_without_a_word(tmp_path):
    pkg = _package_copy(tmp_path)
    code = ("import sys; sys.path.insert(0, sys.argv[1]); "
            "sys.meta_path[:] = [f for f in sys.meta_path if 'editable' not in repr(f)]; "
            "import dlqg_cli.cli as c; assert c.__file__.startswith(sys.argv[1]); sys.argv = ['dlqg', '--version']; "
            "c.main()")
    env = os.environ | {"PYTHONDONTWRITEBYTECODE": "1"}
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, env=env)
    assert out.returncode == 0 and out.stdout.strip() == f"dlqg {dlqg_cli.__version__}" and out.stderr == ""
    assert (pkg / "__pycache__").is_dir() and list((pkg / "report").glob("__pycache__/*.pyc"))


def test_a_package_that_cannot_be_written_is_left_alone_silently(tmp_path, capfd, monkeypatch):
    import py_compile

    pkg = _package_copy(tmp_path)

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")  # what a read-only site-packages gives

    monkeypatch.setattr(py_compile, "compile", refuse)
    assert ensure_compiled(pkg) is False
    assert capfd.readouterr() == ("", "") and not list(pkg.rglob("*.pyc"))
