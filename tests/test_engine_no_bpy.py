"""The engine is pure numpy/scipy: no module under engine/ may import Blender modules.

Two checks: a static one over the source of every ``.py`` file under ``engine/`` (AST, so
imports inside functions or ``try`` blocks count too, while the word in a docstring does
not), and a dynamic one that imports ``engine`` and all its submodules in a fresh
interpreter — the project venv, which *has* ``bpy`` installed, so an accidental import would
succeed silently and is caught only by looking at ``sys.modules``.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from import_graph import BLENDER_MODULES, ENGINE, engine_files, imports_of

ROOT = ENGINE.parent


def _blender_imports(path: Path, root: Path = ROOT) -> list[str]:
    return [f"{path.relative_to(root)}:{line}: {name}" for line, name in imports_of(path, root)
            if name.split(".")[0] in BLENDER_MODULES]


def test_engine_folder_has_modules():
    files = engine_files()
    assert ENGINE / "__init__.py" in files
    assert ENGINE / "geometry" / "blender_frame.py" in files


@pytest.mark.parametrize("path", engine_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_engine_source_has_no_blender_imports(path):
    assert _blender_imports(path) == []


def test_ast_check_detects_blender_imports(tmp_path):
    """Self-test of the checker on a file that does import Blender modules in several ways."""
    src = tmp_path / "bad.py"
    src.write_text("import numpy\nimport bpy\nfrom mathutils import Vector\n"
                   "def f():\n    import bmesh.ops\n    return __import__('bpy_extras')\n"
                   "'''import bpy in a docstring is fine'''\n")
    found = _blender_imports(src, root=tmp_path)
    assert [f.split(": ")[1] for f in found] == ["bpy", "mathutils", "bmesh.ops", "bpy_extras"]


_PROBE = r"""
import importlib, json, pkgutil, sys
import engine
failed = {}
for info in pkgutil.walk_packages(engine.__path__, prefix="engine."):
    if info.name.rsplit(".", 1)[-1] == "__main__":  # runs the CLI on import
        continue
    try:
        importlib.import_module(info.name)
    except Exception as exc:  # reported, not hidden
        failed[info.name] = f"{type(exc).__name__}: {exc}"
blender = sorted(m for m in sys.modules if m.split(".")[0] in BLENDER)
print(json.dumps({"blender": blender, "failed": failed}))
"""


def test_importing_engine_does_not_load_bpy():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT)
    code = f"BLENDER = {sorted(BLENDER_MODULES)!r}\n" + _PROBE
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["blender"] == [], f"engine imports pulled in {out['blender']}"
    assert out["failed"] == {}, f"engine submodules failed to import: {out['failed']}"
