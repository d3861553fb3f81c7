"""The engine is pure numpy/scipy: no module under engine/ may import Blender modules.

Two checks: a static one over the source of every ``.py`` file under ``engine/`` (AST, so
imports inside functions or ``try`` blocks count too, while the word in a docstring does
not), and a dynamic one that imports ``engine`` and all its submodules in a fresh
interpreter — the project venv, which *has* ``bpy`` installed, so an accidental import would
succeed silently and is caught only by looking at ``sys.modules``.
"""
from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ENGINE = ROOT / "engine"
BLENDER_MODULES = {"bpy", "bpy_extras", "bpy_types", "_bpy", "mathutils", "bmesh", "bgl", "gpu",
                   "gpu_extras", "blf", "aud", "freestyle", "idprop", "imbuf", "addon_utils"}


def _engine_files() -> list[Path]:
    files = []
    for dirpath, dirnames, filenames in os.walk(ENGINE):
        dirnames[:] = sorted(d for d in dirnames if d != "__pycache__" and not d.startswith("."))
        files += [Path(dirpath) / f for f in sorted(filenames) if f.endswith(".py")]
    return files


def _blender_imports(path: Path, root: Path = ROOT) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    bad = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        elif (isinstance(node, ast.Call) and isinstance(node.func, (ast.Name, ast.Attribute))
              and getattr(node.func, "id", getattr(node.func, "attr", None)) in ("import_module", "__import__")
              and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            names = [node.args[0].value]
        else:
            continue
        bad += [f"{path.relative_to(root)}:{node.lineno}: {n}" for n in names
                if n.split(".")[0] in BLENDER_MODULES]
    return bad


def test_engine_folder_has_modules():
    files = _engine_files()
    assert ENGINE / "__init__.py" in files
    assert ENGINE / "geometry" / "blender_frame.py" in files


@pytest.mark.parametrize("path", _engine_files(), ids=lambda p: str(p.relative_to(ROOT)))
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
