"""numba's cache on an install that cannot write it: the compiled engine still runs, with one warning."""

from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import pytest

from dlqg_cli import jitcache

ROOT = Path(__file__).resolve().parents[1]


def _read_only_copy(site: Path) -> None:
    """The package copied to *site*, where no ``__pycache__`` directory can be made, not even by root."""
    shutil.copytree(ROOT / "dlqg_cli", site / "dlqg_cli", ignore=shutil.ignore_patterns("__pycache__"))
    for package in [p for p in (site / "dlqg_cli").rglob("*") if p.is_dir()] + [site / "dlqg_cli"]:
        (package / "__pycache__").write_text("a file where numba would make its cache directory\n")
    for path in [site, *site.rglob("*")]:
        mode = path.stat().st_mode
        path.chmod(mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))


def _make_writable(site: Path) -> None:
    for path in [site, *site.rglob("*")]:
        path.chmod(path.stat().st_mode | stat.S_IWUSR)


@pytest.mark.slow
def test_a_read_only_install_without_a_writable_home_simulates_with_one_warning(tmp_path):
    site = tmp_path / "site"
    _read_only_copy(site)
    not_a_dir = tmp_path / "home"  # HOME a regular file: no user-wide cache under it, even for root
    not_a_dir.write_text("")
    (tmp_path / "tmp").mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "XDG_"))}
    env.update(PYTHONPATH=str(site), HOME=str(not_a_dir), TMPDIR=str(tmp_path / "tmp"), PYTHONDONTWRITEBYTECODE="1")
    config = str(ROOT / "configs" / "lti_double_integrator.toml")
    out = tmp_path / "out"
    out.mkdir()
    try:
        for args in (["optimize", config, "-o", str(out / "t.h5")],
                     ["linearize", config, str(out / "t.h5"), "-o", str(out / "l.h5")],
                     ["design", config, str(out / "l.h5"), "-o", str(out / "c.h5")],
                     ["simulate", config, str(out / "c.h5"), "-o", str(out / "s.h5"), "--runs", "64"]):
            r = subprocess.run([sys.executable, "-m", "dlqg_cli", *args], env=env, cwd=tmp_path,
                               capture_output=True, text=True, timeout=600)
            assert r.returncode == 0, (args[0], r.stderr)
    finally:
        _make_writable(site)
    warned = [line for line in r.stderr.splitlines() if line.startswith("warning:")]
    assert len(warned) == 1 and "numba's cache" in warned[0] and str(tmp_path / "tmp") in warned[0], r.stderr
    assert "internal error" not in r.stderr and (out / "s.h5").is_file()
    assert list((tmp_path / "tmp").rglob("*.nbi")), "the compiled loops are cached in the temporary directory"


def _probe():
    """A function of this file, for the decision below."""


def test_no_writable_directory_at_all_compiles_in_memory_with_one_warning(tmp_path):
    # a fresh process (one warning a process): its probe beside a __pycache__ that is a file, HOME a file,
    # and the temporary directory a file: numba has no place, and none can be made
    source = tmp_path / "src"
    source.mkdir()
    (source / "probe.py").write_text("def probe():\n    pass\n")
    (source / "__pycache__").write_text("")
    (tmp_path / "a-file").write_text("")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "XDG_"))}
    env.update(PYTHONPATH=os.pathsep.join([str(ROOT), str(source)]), HOME=str(tmp_path / "a-file"))
    code = textwrap.dedent(f"""
        import json, tempfile, warnings
        tempfile.tempdir = {str(tmp_path / "a-file")!r}
        from dlqg_cli.jitcache import cache_option, temporary_cache_dir
        from probe import probe
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            options = [cache_option(probe), cache_option(probe)]  # decided once per file
        print(json.dumps([options, temporary_cache_dir(), [str(w.message) for w in seen]]))
    """)
    r = subprocess.run([sys.executable, "-c", code], env=env, cwd=tmp_path, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    options, place, said = json.loads(r.stdout)
    assert options == [False, False] and place is None
    assert len(said) == 1 and "compiled in memory" in said[0], said


def test_a_temporary_cache_directory_writable_by_others_is_not_trusted(tmp_path, monkeypatch):
    monkeypatch.setattr(jitcache.tempfile, "gettempdir", lambda: str(tmp_path))
    place = tmp_path / f"dlqg-numba-cache-{os.getuid()}"
    place.mkdir()
    place.chmod(0o777)  # another user could plant machine code for numba to load
    assert jitcache.temporary_cache_dir() is None
    place.chmod(0o700)
    assert jitcache.temporary_cache_dir() == str(place)


def test_a_writable_install_caches_where_numba_chooses():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert jitcache.cache_option(_probe) is True
