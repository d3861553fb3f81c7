"""Build the installable Blender extension ``dist/photogrammetry_lab-<version>.zip``.

Layout of the zip (the layout ``blender --command extension build`` produces: the manifest at
the root)::

    blender_manifest.toml        (with ``wheels = [...]`` and ``platforms`` unless --no-wheels)
    __init__.py, operators.py …  (the add-on package ``addon/``)
    engine/…                     (the engine, vendored: the add-on's subpackage ``<addon>.engine``)
    wheels/*.whl                 (platform wheels of the non-bundled dependencies)

The add-on imports the engine as its own subpackage (``from .engine… import``), so the
installed extension never puts a global ``engine`` on ``sys.path`` (another add-on shipping a
package of that name cannot collide with it; :mod:`addon.engine_access`).  Blender ships numpy; everything else the engine and the
add-on import lazily (scipy, pycolmap, OpenCV, trimesh, xatlas, tifffile, Pillow, PyYAML,
fast_simplification) is declared as wheels for linux-x64, windows-x64 and macos-arm64, CPython
3.11, downloaded with ``pip download --only-binary=:all: --platform … --python-version 3.11
--no-deps`` into a cache folder (``--wheel-cache``, default ``dist/wheel-cache``), pinned to
the versions of ``requirements.txt``.

``--no-wheels`` builds a fast test package that declares no wheels and relies on the
dependencies being importable already (developer machines, the test suite).

Usage::

    python tools/build_addon.py [--out dist] [--no-wheels] [--wheel-cache DIR]
                                [--platforms linux-x64,windows-x64,macos-arm64]
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib
import zipfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ADDON = os.path.join(ROOT, "addon")
ENGINE = os.path.join(ROOT, "engine")

#: distribution names of the wheels to bundle (pins from requirements.txt); numpy ships with Blender
WHEEL_PACKAGES = ("scipy", "pycolmap", "opencv-python-headless", "trimesh", "xatlas", "tifffile",
                  "pillow", "pyyaml", "fast_simplification")
#: Blender platform name → pip ``--platform`` tags (several: the newest matching wheel is taken)
PLATFORM_TAGS = {
    "linux-x64": ["manylinux_2_28_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64"],
    "windows-x64": ["win_amd64"],
    "macos-arm64": ["macosx_14_0_arm64", "macosx_13_0_arm64", "macosx_12_0_arm64", "macosx_11_0_arm64"],
}
_SKIP_DIRS = {"__pycache__", ".pytest_cache"}


def manifest_version(path=os.path.join(ADDON, "blender_manifest.toml")) -> str:
    with open(path, "rb") as fh:
        return tomllib.load(fh)["version"]


def pinned_versions(requirements=os.path.join(ROOT, "requirements.txt")) -> dict:
    """``{normalised name: version}`` of the ``name==version`` lines of requirements.txt."""
    out = {}
    if os.path.isfile(requirements):
        for line in open(requirements, encoding="utf-8"):
            m = re.match(r"\s*([A-Za-z0-9_.\-]+)\s*==\s*([^\s;#]+)", line)
            if m:
                out[_norm(m.group(1))] = m.group(2)
    return out


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def download_wheels(cache: str, platforms, packages=WHEEL_PACKAGES, pins=None) -> list[str]:
    """Download (or reuse from ``cache``) the cp311 wheels; returns their paths."""
    pins = pinned_versions() if pins is None else pins
    os.makedirs(cache, exist_ok=True)
    found = []
    for plat in platforms:
        tags = PLATFORM_TAGS[plat]
        for pkg in packages:
            spec = f"{pkg}=={pins[_norm(pkg)]}" if _norm(pkg) in pins else pkg
            dest = os.path.join(cache, plat)
            os.makedirs(dest, exist_ok=True)
            cmd = [sys.executable, "-m", "pip", "download", "--quiet", "--disable-pip-version-check",
                   "--only-binary=:all:", "--no-deps", "--python-version", "3.11", "--implementation", "cp",
                   "--dest", dest, spec]
            for t in tags:
                cmd += ["--platform", t]
            subprocess.run(cmd, check=True)
    for plat in platforms:
        dest = os.path.join(cache, plat)
        for name in sorted(os.listdir(dest)):
            if name.endswith(".whl"):
                found.append(os.path.join(dest, name))
    # pure-Python wheels are identical for every platform: keep one copy
    unique = {}
    for path in found:
        unique.setdefault(os.path.basename(path), path)
    return sorted(unique.values(), key=os.path.basename)


def manifest_text(wheels=(), platforms=()) -> str:
    """The add-on's manifest with ``wheels`` / ``platforms`` inserted before the first table."""
    text = open(os.path.join(ADDON, "blender_manifest.toml"), encoding="utf-8").read()
    if not wheels:
        return text
    lines = ["", "platforms = [" + ", ".join(f'"{p}"' for p in platforms) + "]",
             "wheels = ["] + [f'  "./wheels/{os.path.basename(w)}",' for w in wheels] + ["]", ""]
    i = text.index("\n[")
    return text[:i] + "\n" + "\n".join(lines) + text[i:]


def _copy_tree(src: str, dst: str) -> None:
    for dirpath, dirnames, filenames in os.walk(src):
        dirnames[:] = [d for d in dirnames if d not in _SKIP_DIRS and not d.startswith(".")]
        rel = os.path.relpath(dirpath, src)
        os.makedirs(os.path.join(dst, rel), exist_ok=True)
        for name in filenames:
            if name.endswith((".pyc", ".pyo")) or name.startswith("."):
                continue
            shutil.copy2(os.path.join(dirpath, name), os.path.join(dst, rel, name))


def build(out_dir: str = os.path.join(ROOT, "dist"), wheels: bool = True, wheel_cache: str | None = None,
          platforms=tuple(PLATFORM_TAGS)) -> str:
    """Build the zip; returns its path."""
    version = manifest_version()
    wheel_paths = download_wheels(wheel_cache or os.path.join(out_dir, "wheel-cache"), platforms) if wheels else []
    os.makedirs(out_dir, exist_ok=True)
    target = os.path.join(out_dir, f"photogrammetry_lab-{version}.zip")
    with tempfile.TemporaryDirectory() as tmp:
        stage = os.path.join(tmp, "photogrammetry_lab")
        _copy_tree(ADDON, stage)
        _copy_tree(ENGINE, os.path.join(stage, "engine"))
        with open(os.path.join(stage, "blender_manifest.toml"), "w", encoding="utf-8") as fh:
            fh.write(manifest_text(wheel_paths, platforms if wheels else ()))
        if wheel_paths:
            os.makedirs(os.path.join(stage, "wheels"))
            for w in wheel_paths:
                shutil.copy2(w, os.path.join(stage, "wheels", os.path.basename(w)))
        partial = target + ".part"
        with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as zf:
            for dirpath, _, filenames in os.walk(stage):
                for name in sorted(filenames):
                    full = os.path.join(dirpath, name)
                    zf.write(full, os.path.relpath(full, stage))
        os.replace(partial, target)
    return target


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join(ROOT, "dist"), help="output folder (default dist/)")
    ap.add_argument("--no-wheels", action="store_true", help="declare no wheels (fast test build)")
    ap.add_argument("--wheel-cache", default=None, help="folder for downloaded wheels (default <out>/wheel-cache)")
    ap.add_argument("--platforms", default=",".join(PLATFORM_TAGS),
                    help="comma-separated Blender platforms (default: %(default)s)")
    a = ap.parse_args(argv)
    plats = tuple(p.strip() for p in a.platforms.split(",") if p.strip())
    bad = [p for p in plats if p not in PLATFORM_TAGS]
    if bad:
        ap.error(f"unknown platform(s) {bad}; known: {', '.join(PLATFORM_TAGS)}")
    path = build(a.out, wheels=not a.no_wheels, wheel_cache=a.wheel_cache, platforms=plats)
    print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
