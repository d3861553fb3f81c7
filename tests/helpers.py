"""Small helpers shared by the tests (``tests/`` is on the import path: pyproject.toml).

Tests never import a script (``blend_samples/*.py``, ``benchmarks/*.py``) as a module: they run
it, as a user would, with :func:`run_script`.
"""
from __future__ import annotations

import os
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def required_dir(path) -> pathlib.Path:
    """``path`` as a Path if it is a folder; otherwise the calling test (or fixture) is skipped
    ("<name> not present"): third-party data that a machine may lack."""
    import pytest

    path = pathlib.Path(path)
    if not path.is_dir():
        pytest.skip(f"{path.name} not present")
    return path


def script_env() -> dict:
    """The environment for a script run by a test: this checkout's ``engine`` and ``addon`` first."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    return env


def run_script(script: str, *args, timeout: float = 600, cwd=None) -> subprocess.CompletedProcess:
    """Run ``ROOT/script`` (e.g. ``"blend_samples/pipeline.py"``) with this interpreter.

    Returns the completed process (text ``stdout``/``stderr``); the exit code is the caller's
    to check.
    """
    return subprocess.run([sys.executable, str(ROOT / script), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd or ROOT, env=script_env())
