"""The engine's architecture, enforced: dependency direction, a light ``import engine``, public names.

Dependency direction (docs/architecture.md), lowest layer first::

    core (errors, options, pointcloud, progress)
      ← geometry
      ← project                  (the data model: Project holds Camera objects, R from ω φ κ)
      ← io                       (io may use only core, geometry and project)
      ← orientation
      ← adjustment
      ← measurement | sfm | surface | ortho | planning   (stage packages: no imports between them)
      ← report
      ← workflows
      ← cli                      (engine/__main__.py is the cli's entry)

A module may import from its own package, from the core and from lower layers, nothing else.
``engine.synthetic`` (synthetic truth for tests, benchmarks and the sample generators) may use
everything up to the stage packages, and nothing in the engine imports it.  The engine never
imports the add-on, Blender's modules or the repository's scripts.

The imports are read statically (AST) from every ``.py`` under ``engine/``: absolute and
relative, at module level and inside functions, and ``importlib.import_module("…")`` /
``__import__("…")`` with a constant name.
"""
from __future__ import annotations

import functools
import json
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import ROOT, script_env
from import_graph import BLENDER_MODULES, ENGINE, engine_files, imports_of, module_name

#: component → rank; a component may import only components of a strictly lower rank (and itself)
RANK = {
    "core": 0,
    "geometry": 1,
    "project": 2,
    "io": 3,
    "orientation": 4,
    "adjustment": 5,
    "measurement": 6, "sfm": 6, "surface": 6, "ortho": 6, "planning": 6,
    "report": 7,
    "workflows": 8,
    "cli": 9,
}
#: the top-level modules of the core layer (engine.project is a layer of its own, above geometry)
CORE = {"errors", "options", "pointcloud", "progress"}
#: engine.synthetic may import up to this rank (the stage packages); no other component may import it
SYNTHETIC_MAX_RANK = RANK["measurement"]
#: top-level names the engine must never import (the add-on, Blender, the repository's scripts)
FORBIDDEN = {"addon", "tests", "blend_samples", "benchmarks", "tools"} | BLENDER_MODULES

#: Known violations, (importing module, imported module).  A new one is reported to the lead
#: and listed here instead of being restructured on the spot; the test below fails when one is
#: no longer needed, so the list only shrinks.  Empty: keep it so.
KNOWN_EXCEPTIONS: set[tuple[str, str]] = set()


# ------------------------------------------------------------------------------ the checker
def component(module: str) -> str | None:
    """The layer component of an ``engine`` module, ``None`` outside the engine."""
    parts = module.split(".")
    if parts[0] != "engine":
        return None
    if len(parts) == 1:
        return "engine"
    if parts[1] in CORE:
        return "core"
    if parts[1] == "__main__":
        return "cli"
    return parts[1]


def may_import(importer: str, imported: str) -> bool:
    a, b = component(importer), component(imported)
    if a == b:
        return True
    if b == "synthetic":
        return False
    if a == "synthetic":
        return b in RANK and RANK[b] <= SYNTHETIC_MAX_RANK
    if a == "engine":  # the lazy engine/__init__ imports nothing of its own statically
        return False
    return a in RANK and b in RANK and RANK[b] < RANK[a]


@functools.cache
def violations(engine: Path = ENGINE, root: Path = ROOT) -> list[tuple[str, str, str]]:
    """``(where, importing module, imported module)`` of every import against the rule."""
    bad = []
    for path in engine_files(engine):
        name, _ = module_name(path, root)
        where = f"{path.relative_to(root)}"
        comp = component(name)
        if comp not in RANK and comp not in ("engine", "synthetic"):
            bad.append((where, name, f"<{comp!r} is in no layer: add it to RANK and docs/architecture.md>"))
        for line, target in imports_of(path, root):
            top = target.split(".")[0]
            if top in FORBIDDEN:
                bad.append((f"{where}:{line}", name, target))
            elif top == "engine" and not may_import(name, target):
                bad.append((f"{where}:{line}", name, target))
    return bad


def _explain(where, importer, imported) -> str:
    a, b = component(importer), component(imported)
    if imported.split(".")[0] in FORBIDDEN:
        why = "the engine never imports the add-on, Blender or the repository's scripts"
    elif b == "synthetic":
        why = "nothing in the engine imports engine.synthetic (tests, benchmarks and scripts only)"
    elif a in RANK and b in RANK and RANK[a] == RANK[b]:
        why = f"stage packages do not import each other ({a} → {b})"
    else:
        why = f"{a} may not import {b} (a module imports its own package, the core and lower layers only)"
    return f"{where}: {importer} imports {imported}: {why}"


# ------------------------------------------------------------------------------ the rule
def test_dependency_direction():
    found = [v for v in violations() if (v[1], v[2]) not in KNOWN_EXCEPTIONS]
    assert not found, "imports against the dependency direction (docs/architecture.md):\n" + "\n".join(
        _explain(*v) for v in found)


def test_known_exceptions_are_still_needed():
    present = {(v[1], v[2]) for v in violations()}
    stale = sorted(KNOWN_EXCEPTIONS - present)
    assert not stale, f"no longer violated, remove from KNOWN_EXCEPTIONS: {stale}"


def test_every_engine_package_is_in_a_layer():
    packages = {p.name for p in ENGINE.iterdir() if (p / "__init__.py").is_file()}
    modules = {p.stem for p in ENGINE.glob("*.py")} - {"__init__", "__main__"}
    assert packages - set(RANK) - {"synthetic"} == set(), "a subpackage missing from RANK"
    assert modules - CORE - set(RANK) == set(), "a top-level engine module in no layer"


def test_checker_finds_violations(tmp_path):
    """Self-test of the checker on a small fake engine with one violation of each kind."""
    eng = tmp_path / "engine"
    for pkg in ("geometry", "io", "surface", "ortho", "synthetic", "cli"):
        (eng / pkg).mkdir(parents=True)
        (eng / pkg / "__init__.py").write_text('"""doc"""\n')
    (eng / "__init__.py").write_text("import importlib\n")
    (eng / "errors.py").write_text("")
    (eng / "geometry" / "camera.py").write_text("from ..errors import InputError\nimport numpy\n")
    (eng / "geometry" / "bad.py").write_text("def f():\n    from ..surface import dense\n")
    (eng / "surface" / "dense.py").write_text("from ..geometry import camera\nfrom .. import errors\n")
    (eng / "io" / "reader.py").write_text("from engine.orientation.dlt import dlt\n")
    (eng / "ortho" / "photo.py").write_text("from ..surface.dense import x\nfrom ..synthetic import look_at\n"
                                            "import importlib\nimportlib.import_module('addon.api')\n")
    (eng / "synthetic" / "scenes.py").write_text("from ..surface import dense\nfrom ..cli import app\n")
    (eng / "cli" / "app.py").write_text("from ..ortho import photo\nfrom . import app\n")
    found = {(v[1], v[2]) for v in violations(eng, tmp_path)}
    assert found == {
        ("engine.geometry.bad", "engine.surface.dense"),      # upwards, inside a function
        ("engine.io.reader", "engine.orientation.dlt"),       # io uses only core + geometry
        ("engine.ortho.photo", "engine.surface.dense"),       # sibling stage packages
        ("engine.ortho.photo", "engine.synthetic"),           # nothing imports synthetic
        ("engine.ortho.photo", "addon.api"),                  # never the add-on
        ("engine.synthetic.scenes", "engine.cli.app"),        # synthetic stays below report
    }, found
    msgs = [_explain(*v) for v in violations(eng, tmp_path)]
    assert any(m.startswith("engine/ortho/photo.py:1: engine.ortho.photo imports engine.surface.dense: stage "
                            "packages do not import each other") for m in msgs), msgs


# ------------------------------------------------------------------------------ import time
def _python(code: str, *flags: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *flags, "-c", code], capture_output=True, text=True, timeout=120,
                          cwd=ROOT, env=script_env())


def _modules_after(statement: str) -> set[str]:
    p = _python(f"import json, sys\n{statement}\nprint(json.dumps(sorted(sys.modules)))")
    assert p.returncode == 0, p.stderr
    return set(json.loads(p.stdout.strip().splitlines()[-1]))


HEAVY = ("numpy", "scipy", "cv2", "pycolmap", "matplotlib", "PIL", "trimesh", "bpy")


def _heavy(mods) -> list[str]:
    return sorted(m for m in mods if m.split(".")[0] in HEAVY)


def test_import_engine_loads_no_submodule_and_no_numpy():
    base = _modules_after("pass")
    mods = _modules_after("import engine")
    assert _heavy(mods) == []
    assert sorted(m for m in mods - base if m.startswith("engine.")) == []


def test_import_engine_costs_under_0_15_s():
    """``python -X importtime``: the cumulative time of ``engine`` itself, best of 5 runs (µs)."""
    best = float("inf")
    for _ in range(5):
        p = _python("import engine", "-X", "importtime")
        assert p.returncode == 0, p.stderr
        rows = [line.split("|") for line in p.stderr.splitlines() if line.startswith("import time:")]
        cumulative = [int(r[1]) for r in rows if len(r) == 3 and r[2].strip() == "engine"]
        assert cumulative, p.stderr[-2000:]
        best = min(best, cumulative[-1] / 1e6)
    assert best < 0.15, f"import engine took {best:.3f} s"


#: subpackage __init__s known to import their modules (reported to the lead); the test below
#: fails when an exception is no longer needed.  Empty: keep it so.
KNOWN_EAGER_INITS: set[str] = set()


def _subpackages() -> list[str]:
    return sorted(p.name for p in ENGINE.iterdir() if (p / "__init__.py").is_file())


@pytest.mark.parametrize("sub", _subpackages())
def test_subpackage_init_is_light(sub):
    """``import engine.<sub>`` loads neither numpy nor any module of the subpackage."""
    mods = _modules_after(f"import engine.{sub}")
    eager = _heavy(mods) + sorted(m for m in mods if m.startswith(f"engine.{sub}."))
    if sub in KNOWN_EAGER_INITS:
        assert eager, f"engine/{sub}/__init__.py is light now: remove it from KNOWN_EAGER_INITS"
    else:
        assert eager == [], f"engine/{sub}/__init__.py imports {eager}"


def test_rotation_import_is_light():
    mods = _modules_after("import engine.geometry.rotation")
    assert [m for m in mods if m.split(".")[0] == "scipy"] == []
    engine_mods = sorted(m for m in mods if m.startswith("engine."))
    assert set(engine_mods) <= {"engine.geometry", "engine.geometry.rotation", "engine.errors"}, engine_mods


# ------------------------------------------------------------------------------ public names
def test_every_public_name_resolves():
    import engine

    missing = [n for n in engine.__all__ if getattr(engine, n, None) is None]
    assert missing == []
    assert len(engine.__all__) == len(set(engine.__all__)) > 100
    ns: dict = {}
    exec("from engine import *", ns)
    assert set(engine.__all__) <= set(ns)
    with pytest.raises(AttributeError):
        engine.no_such_name  # noqa: B018


def test_synthetic_reexports_the_scene_names():
    import engine.synthetic
    from engine.synthetic import scenes

    assert set(engine.synthetic.__all__) == set(scenes.__all__)
    assert all(getattr(engine.synthetic, n) is getattr(scenes, n) for n in scenes.__all__)
