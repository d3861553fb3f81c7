"""Build the installable Blender extension: one zip per platform,
``dist/photogrammetry_lab-<version>-<platform>.zip``.

Layout of each zip (the layout ``blender --command extension build --split-platforms``
produces: the manifest at the root)::

    blender_manifest.toml        (``platforms = ["<platform>"]`` and that platform's ``wheels``)
    __init__.py, operators.py …  (the add-on package ``addon/``)
    engine/…                     (the engine, vendored: the add-on's subpackage ``<addon>.engine``)
    wheels/*.whl                 (the wheels of that platform: binary ones for it, pure ones)

One package per platform, as Blender's ``--split-platforms`` does (file name suffix
``linux_x64``, ``windows_x64``, ``macos_arm64``; ``macos_x64`` on request, see
:data:`DEFAULT_PLATFORMS`; a wheel belongs to a platform
when its platform tag maps to it — ``any`` to every one, ``universal2`` to both macOS ones):
a user downloads only the wheels of their own machine (docs/packaging.md has the sizes).

The add-on imports the engine as its own subpackage (``from .engine… import``), so the
installed extension never puts a global ``engine`` on ``sys.path`` (another add-on shipping a
package of that name cannot collide with it; :mod:`addon.engine_access`).  Blender ships
numpy (and requests, Cython, zstandard: :data:`BLENDER_BUNDLED`); everything else the engine
and the add-on import lazily is declared as wheels (:data:`WHEEL_PACKAGES`, with the
dependencies of each, e.g. matplotlib's contourpy, cycler, fonttools, kiwisolver, pyparsing,
python-dateutil, packaging and Pillow), CPython 3.11, downloaded with ``pip download
--only-binary=:all: --platform … --python-version 3.11 --no-deps`` into a cache folder
(``--wheel-cache``, default ``dist/wheel-cache/<platform>/``, git-ignored), pinned to the
versions of ``requirements.txt``.  A platform whose cache already holds every pinned wheel is
not downloaded again (an offline rebuild).

``--no-wheels`` builds one fast test package ``photogrammetry_lab-<version>.zip`` that
declares no wheels and no platforms and relies on the dependencies being importable already
(developer machines, the test suite).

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
EXTENSION_ID = "photogrammetry_lab"

#: distribution names of the wheels to bundle (pins from requirements.txt): the packages the
#: engine and the add-on import, and every dependency of theirs that Blender does not ship
#: (tests/test_addon_package.py checks the closure against the installed metadata)
WHEEL_PACKAGES = ("scipy", "pycolmap", "opencv-python-headless", "trimesh", "xatlas", "tifffile",
                  "pillow", "pyyaml", "fast_simplification",
                  # the report's plots: matplotlib and its dependencies
                  "matplotlib", "contourpy", "cycler", "fonttools", "kiwisolver", "pyparsing",
                  "python-dateutil", "tzdata", "packaging")
#: distributions Blender 4.2+ ships in its own Python (never bundled as wheels)
BLENDER_BUNDLED = ("numpy", "requests", "certifi", "charset-normalizer", "idna", "urllib3", "cython",
                   "zstandard")
#: Blender platform name → pip ``--platform`` tags (several: the newest matching wheel is taken;
#: pip also accepts the older manylinux / macOS versions of each tag)
PLATFORM_TAGS = {
    "linux-x64": ["manylinux_2_28_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64"],
    "windows-x64": ["win_amd64"],
    "macos-arm64": ["macosx_14_0_arm64", "macosx_13_0_arm64", "macosx_12_0_arm64", "macosx_11_0_arm64"],
    "macos-x64": ["macosx_14_0_x86_64", "macosx_13_0_x86_64", "macosx_12_0_x86_64", "macosx_11_0_x86_64",
                  "macosx_10_9_x86_64"],
}
#: the platforms ``make addon`` builds; macos-x64 is buildable by name but has no cp311 wheel of
#: pycolmap 4.2.1 on PyPI (its newest macOS x86_64 wheel is 3.12.5), so it is not built by default
DEFAULT_PLATFORMS = ("linux-x64", "windows-x64", "macos-arm64")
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


def wheel_platforms(filename: str) -> set[str] | None:
    """The Blender platforms a wheel file name is for; None for a pure wheel (``any``: all).

    ``manylinux_2_17_x86_64`` / ``manylinux2014_x86_64`` / ``linux_x86_64`` → linux-x64,
    ``win_amd64`` → windows-x64, ``macosx_11_0_arm64`` → macos-arm64, ``macosx_10_9_x86_64``
    → macos-x64, ``macosx_10_9_universal2`` → both macOS platforms; compressed tag sets
    (``a.b``) are unioned.
    """
    parts = os.path.basename(filename)[:-len(".whl")].split("-")
    if len(parts) < 5:
        raise ValueError(f"not a wheel file name: {filename}")
    out = set()
    for tag in parts[-1].split("."):
        if tag == "any":
            return None
        arch = {"x86_64": "x64", "amd64": "x64", "arm64": "arm64", "aarch64": "arm64"}
        system = ("linux" if "linux" in tag else "windows" if tag.startswith("win") else
                  "macos" if tag.startswith("macosx") else None)
        if system is None:
            continue
        if system == "macos" and tag.endswith("_universal2"):
            out |= {"macos-x64", "macos-arm64"}
            continue
        for suffix, a in arch.items():
            if tag.endswith("_" + suffix):
                out.add(f"{system}-{a}")
    return out


def wheels_for(platform: str, wheels) -> list[str]:
    """The wheels of ``wheels`` that belong in the package for ``platform`` (pure ones too)."""
    out = []
    for w in wheels:
        plats = wheel_platforms(w)
        if plats is None or platform in plats:
            out.append(w)
    return out


def _wheel_spec(pkg: str, pins: dict) -> tuple[str, str | None]:
    version = pins.get(_norm(pkg))
    return (f"{pkg}=={version}" if version else pkg), version


def _cached(dest: str, pkg: str, version: str | None, platform: str) -> str | None:
    """A wheel of ``pkg`` (at ``version``) for ``platform`` already in ``dest``, else None."""
    if version is None or not os.path.isdir(dest):
        return None
    prefix = re.sub(r"[-_.]+", "_", pkg).lower() + "-" + version + "-"
    for name in sorted(os.listdir(dest)):
        if name.endswith(".whl") and name.lower().startswith(prefix) and wheels_for(platform, [name]):
            return os.path.join(dest, name)
    return None


def download_wheels(cache: str, platform: str, packages=WHEEL_PACKAGES, pins=None) -> list[str]:
    """The cp311 wheels of ``packages`` for one Blender ``platform`` in ``cache/<platform>/``
    (downloaded with one ``pip download`` call for the ones not cached yet); their paths."""
    pins = pinned_versions() if pins is None else pins
    dest = os.path.join(cache, platform)
    os.makedirs(dest, exist_ok=True)
    found, missing = [], []
    for pkg in packages:
        spec, version = _wheel_spec(pkg, pins)
        hit = _cached(dest, pkg, version, platform)
        (found.append(hit) if hit else missing.append((pkg, spec, version)))
    if missing:
        cmd = [sys.executable, "-m", "pip", "download", "--quiet", "--disable-pip-version-check",
               "--only-binary=:all:", "--no-deps", "--python-version", "3.11", "--implementation", "cp",
               "--dest", dest]
        for t in PLATFORM_TAGS[platform]:
            cmd += ["--platform", t]
        proc = subprocess.run(cmd + [spec for _, spec, _ in missing], capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"pip download for {platform} failed (no cp311 wheel of one of "
                               f"{', '.join(s for _, s, _ in missing)}?):\n{proc.stderr.strip()[-2000:]}")
        for pkg, spec, version in missing:
            hit = _cached(dest, pkg, version, platform) if version else None
            if hit is None:  # an unpinned package: the newest file of that name
                pre = re.sub(r"[-_.]+", "_", pkg).lower() + "-"
                names = sorted(n for n in os.listdir(dest) if n.lower().startswith(pre) and n.endswith(".whl"))
                hit = os.path.join(dest, names[-1]) if names else None
            if hit is None:
                raise RuntimeError(f"pip download gave no {platform} wheel of {spec}")
            found.append(hit)
    return sorted(found, key=os.path.basename)


def manifest_text(wheels=(), platforms=()) -> str:
    """The add-on's manifest with ``platforms`` / ``wheels`` inserted before the first table."""
    text = open(os.path.join(ADDON, "blender_manifest.toml"), encoding="utf-8").read()
    if not wheels and not platforms:
        return text
    lines = ["", "platforms = [" + ", ".join(f'"{p}"' for p in platforms) + "]"]
    if wheels:
        lines += ["wheels = ["] + [f'  "./wheels/{os.path.basename(w)}",' for w in wheels] + ["]"]
    i = text.index("\n[")
    return text[:i] + "\n" + "\n".join(lines + [""]) + text[i:]


def package_name(version: str, platform: str | None = None) -> str:
    """``photogrammetry_lab-<version>[-<platform with _>].zip`` (Blender's --split-platforms names)."""
    suffix = f"-{platform.replace('-', '_')}" if platform else ""
    return f"{EXTENSION_ID}-{version}{suffix}.zip"


def _copy_tree(src: str, dst: str) -> None:
    for dirpath, dirnames, filenames in os.walk(src):
        dirnames[:] = [d for d in dirnames if d not in _SKIP_DIRS and not d.startswith(".")]
        rel = os.path.relpath(dirpath, src)
        os.makedirs(os.path.join(dst, rel), exist_ok=True)
        for name in filenames:
            if name.endswith((".pyc", ".pyo")) or name.startswith("."):
                continue
            shutil.copy2(os.path.join(dirpath, name), os.path.join(dst, rel, name))


def build_package(out_dir: str, platform: str | None = None, wheel_paths=()) -> str:
    """One zip: the add-on, the vendored engine and ``wheel_paths`` (all declared in the
    manifest with ``platforms = [platform]``); no wheels and no platforms when ``platform`` is
    None.  Written to a ``.part`` file renamed into place; returns its path."""
    version = manifest_version()
    os.makedirs(out_dir, exist_ok=True)
    target = os.path.join(out_dir, package_name(version, platform))
    with tempfile.TemporaryDirectory() as tmp:
        stage = os.path.join(tmp, EXTENSION_ID)
        _copy_tree(ADDON, stage)
        _copy_tree(ENGINE, os.path.join(stage, "engine"))
        with open(os.path.join(stage, "blender_manifest.toml"), "w", encoding="utf-8") as fh:
            fh.write(manifest_text(wheel_paths, (platform,) if platform else ()))
        partial = target + ".part"
        with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as zf:
            for dirpath, dirnames, filenames in os.walk(stage):
                dirnames.sort()
                for name in sorted(filenames):
                    full = os.path.join(dirpath, name)
                    zf.write(full, os.path.relpath(full, stage).replace(os.sep, "/"))
            for w in wheel_paths:  # wheels are zips already: stored, as Blender's builder does
                zf.write(w, "wheels/" + os.path.basename(w), compress_type=zipfile.ZIP_STORED)
        os.replace(partial, target)
    return target


def build(out_dir: str = os.path.join(ROOT, "dist"), wheels: bool = True, wheel_cache: str | None = None,
          platforms=DEFAULT_PLATFORMS) -> list[str]:
    """Build one zip per platform (``wheels=False``: one zip without wheels); their paths."""
    if not wheels:
        return [build_package(out_dir)]
    cache = wheel_cache or os.path.join(out_dir, "wheel-cache")
    out = []
    for plat in platforms:
        if plat not in PLATFORM_TAGS:
            raise ValueError(f"unknown platform {plat!r}; known: {', '.join(PLATFORM_TAGS)}")
        out.append(build_package(out_dir, plat, wheels_for(plat, download_wheels(cache, plat))))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join(ROOT, "dist"), help="output folder (default dist/)")
    ap.add_argument("--no-wheels", action="store_true", help="one package that declares no wheels (fast test build)")
    ap.add_argument("--wheel-cache", default=None, help="folder for downloaded wheels (default <out>/wheel-cache)")
    ap.add_argument("--platforms", default=",".join(DEFAULT_PLATFORMS),
                    help="comma-separated Blender platforms, one zip each (default: %(default)s)")
    a = ap.parse_args(argv)
    plats = tuple(p.strip() for p in a.platforms.split(",") if p.strip())
    bad = [p for p in plats if p not in PLATFORM_TAGS]
    if bad:
        ap.error(f"unknown platform(s) {bad}; known: {', '.join(PLATFORM_TAGS)}")
    try:
        paths = build(a.out, wheels=not a.no_wheels, wheel_cache=a.wheel_cache, platforms=plats)
    except RuntimeError as e:
        print(f"build_addon: {e}", file=sys.stderr)
        return 1
    for p in paths:
        print(f"{p}  {os.path.getsize(p) / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
