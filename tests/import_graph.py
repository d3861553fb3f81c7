"""Imports of the engine's modules read statically (AST), for the architecture tests.

:func:`imports_of` finds absolute and relative imports, at module level and inside functions or
``try`` blocks, and ``importlib.import_module("…")`` / ``__import__("…")`` with a constant name;
the word in a docstring does not count.
"""
from __future__ import annotations

import ast
import os
from pathlib import Path

from helpers import ROOT

ENGINE = ROOT / "engine"
#: Blender's Python modules: the engine never imports any of them
BLENDER_MODULES = frozenset({"bpy", "bpy_extras", "bpy_types", "_bpy", "mathutils", "bmesh", "bgl", "gpu",
                             "gpu_extras", "blf", "aud", "freestyle", "idprop", "imbuf", "addon_utils"})


def module_name(path: Path, root: Path) -> tuple[str, bool]:
    """Dotted module name of ``path`` (relative to ``root``) and whether it is a package."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    is_pkg = parts[-1] == "__init__"
    if is_pkg:
        parts = parts[:-1]
    return ".".join(parts), is_pkg


def engine_files(engine: Path = ENGINE) -> list[Path]:
    files = []
    for dirpath, dirnames, filenames in os.walk(engine):
        dirnames[:] = sorted(d for d in dirnames if d != "__pycache__" and not d.startswith("."))
        files += [Path(dirpath) / f for f in sorted(filenames) if f.endswith(".py")]
    return files


def imports_of(path: Path, root: Path = ROOT) -> list[tuple[int, str]]:
    """``(line, imported module)`` of every import in ``path``, relative ones resolved.

    ``from X import a, b`` yields ``X.a`` and ``X.b`` when ``X`` is a package inside the scanned
    tree and ``a``/``b`` are its modules, else ``X``.
    """
    name, is_pkg = module_name(path, root)
    package = name if is_pkg else name.rpartition(".")[0]
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            for a in node.names:
                sub = root.joinpath(*target.split("."), a.name)
                if sub.with_suffix(".py").is_file() or (sub / "__init__.py").is_file():
                    out.append((node.lineno, f"{target}.{a.name}"))
                else:
                    out.append((node.lineno, target))
        elif (isinstance(node, ast.Call) and isinstance(node.func, (ast.Name, ast.Attribute))
              and getattr(node.func, "id", getattr(node.func, "attr", None)) in ("import_module", "__import__")
              and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            out.append((node.lineno, node.args[0].value))
    return out
