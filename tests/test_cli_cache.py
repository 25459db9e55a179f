"""The command line's persistent compilation cache: a second run of the same system loads its programs from the
cache folder instead of compiling them (``jaxlagrange/cli/_cache.py``), and ``--no-compile-cache`` leaves it alone."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest


def _run(tmp_path, *extra):
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "xdg")}
    cmd = [sys.executable, "-m", "jaxlagrange", "run", "plane_pendulum", "--steps", "50", *extra]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=240, check=False)
    assert r.returncode == 0, r.stderr
    return r.stdout


def _entries(tmp_path) -> set:
    folder = tmp_path / "xdg" / "jaxlagrange"
    return set(os.listdir(folder)) if folder.is_dir() else set()


@pytest.mark.slow
def test_second_run_finds_its_programs_in_the_cache(tmp_path):
    _run(tmp_path, "--no-compile-cache")
    assert _entries(tmp_path) == set()  # switched off: nothing written
    first_out = _run(tmp_path)
    first = _entries(tmp_path)
    assert any("jit__run" in name for name in first), first  # the integration loop itself is cached
    second_out = _run(tmp_path)
    # every program of the second run was found: no new entry, and the same output
    assert _entries(tmp_path) == first
    assert _state(second_out) == _state(first_out)


def _state(out: str) -> list:
    # the printed final state (the rest of the summary has timings)
    lines = out.splitlines()
    i = next(k for k, line in enumerate(lines) if line.startswith("final state"))
    return lines[i : i + 2]
