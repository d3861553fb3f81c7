"""The packaged extension: build the zip (no-wheels mode), install it through Blender's
extension machinery into an isolated user folder, run operators from it, uninstall; the
per-platform packages (one zip per platform, only its wheels, ``platforms = [it]``) built from
a cache of stand-in wheel files (no download), and Blender's own validator on one of them;
(slow) the real linux-x64 package with its downloaded wheels installed and its report drawn
with the matplotlib of those wheels.

Blender reads ``BLENDER_USER_RESOURCES`` when ``bpy`` is first imported and ``bpy`` can be
imported once per process, so the install runs in a fresh ``python`` subprocess with a
temporary user folder (nothing of the real user configuration is touched).  In that process
the repository (and its editable install) is removed from the import path first, so the
add-on *and* the engine come from the installed extension.
"""
from __future__ import annotations

import importlib.metadata
import json
import os
import re
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.bpy

pytest.importorskip("bpy")  # the subprocess needs the pip bpy module

from tools import build_addon  # noqa: E402  (the build tool's functions; the repository root is on the path)

SCRIPT = r'''
import json, os, sys
root, zip_path, sample, out = sys.argv[1:5]
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != root]
def _dev(f):  # the editable install's finder (a class) or an instance of one
    return "editable" in ((getattr(f, "__module__", "") or "") + type(f).__module__).lower()
sys.meta_path[:] = [f for f in sys.meta_path if not _dev(f)]
for k in [k for k in sys.modules if k == "engine" or k.startswith("engine.")]:
    del sys.modules[k]
import bpy, addon_utils
bpy.context.preferences.use_preferences_save = False
res = {"user": bpy.utils.resource_path('USER')}
res["install"] = sorted(bpy.ops.extensions.package_install_files(
    filepath=zip_path, repo="user_default", enable_on_install=True))
mod = "bl_ext.user_default.photogrammetry_lab"
res["enabled"] = bool(addon_utils.check(mod)[1])
res["addon_file"] = sys.modules[mod].__file__
res["import"] = sorted(bpy.ops.pglab.import_project(directory=sample))
res["orient"] = sorted(bpy.ops.pglab.orient(method="resection"))
res["cameras"] = len(bpy.data.collections["PGLab Cameras"].objects)
res["sigma0"] = bpy.context.scene.pglab.result.sigma0
res["engine_file"] = sys.modules[mod + ".engine"].__file__
res["global_engine"] = sorted(k for k in sys.modules if k == "engine" or k.startswith("engine."))[:5]
repo_dir = bpy.utils.user_resource('EXTENSIONS', path="user_default")
res["uninstall"] = sorted(bpy.ops.extensions.package_uninstall(repo_directory=repo_dir, pkg_id="photogrammetry_lab"))
res["enabled_after"] = bool(addon_utils.check(mod)[1])
res["left"] = os.path.exists(os.path.join(repo_dir, "photogrammetry_lab"))
json.dump(res, open(out, "w"))
'''


@pytest.fixture(scope="module")
def package(tmp_path_factory):
    out = tmp_path_factory.mktemp("dist")
    paths = build_addon.build(str(out), wheels=False)
    assert len(paths) == 1
    return Path(paths[0])


def test_zip_layout_and_manifest(package):
    version = tomllib.loads((ROOT / "addon" / "blender_manifest.toml").read_text())["version"]
    assert package.name == f"photogrammetry_lab-{version}.zip"
    names = set(zipfile.ZipFile(package).namelist())
    assert {"blender_manifest.toml", "__init__.py", "operators.py", "scene_project.py", "ops_orient.py",
            "engine/__init__.py", "engine/geometry/blender_frame.py", "engine/io/project_csv.py"} <= names
    assert not any("__pycache__" in n for n in names)
    m = tomllib.loads(zipfile.ZipFile(package).read("blender_manifest.toml").decode())
    assert m["id"] == "photogrammetry_lab" and "wheels" not in m


def test_manifest_with_wheels_and_one_platform():
    wheels = ["/c/windows-x64/scipy-1.13.1-cp311-cp311-win_amd64.whl",
              "/c/windows-x64/tifffile-2024.8.30-py3-none-any.whl"]
    m = tomllib.loads(build_addon.manifest_text(wheels, ("windows-x64",)))
    assert m["platforms"] == ["windows-x64"]
    assert m["wheels"] == ["./wheels/scipy-1.13.1-cp311-cp311-win_amd64.whl",
                           "./wheels/tifffile-2024.8.30-py3-none-any.whl"]
    assert m["permissions"]["files"]  # the tables still follow
    pins = build_addon.pinned_versions()
    assert pins.get("scipy") == "1.13.1" and "numpy" not in build_addon.WHEEL_PACKAGES


@pytest.mark.parametrize("name, platforms", [
    ("scipy-1.13.1-cp311-cp311-manylinux_2_17_x86_64.manylinux2014_x86_64.whl", {"linux-x64"}),
    ("pycolmap-4.2.1-cp311-cp311-manylinux_2_28_x86_64.whl", {"linux-x64"}),
    ("scipy-1.13.1-cp311-cp311-win_amd64.whl", {"windows-x64"}),
    ("scipy-1.13.1-cp311-cp311-macosx_12_0_arm64.whl", {"macos-arm64"}),
    ("pillow-11.0.0-cp311-cp311-macosx_10_10_x86_64.whl", {"macos-x64"}),
    ("fonttools-4.69.1-cp311-cp311-macosx_10_9_universal2.whl", {"macos-x64", "macos-arm64"}),
    ("x-1.0-cp311-cp311-manylinux2014_aarch64.whl", {"linux-arm64"}),
    ("tzdata-2026.6-py2.py3-none-any.whl", None),
])
def test_wheel_platforms(name, platforms):
    assert build_addon.wheel_platforms(name) == platforms


def _fake_cache(cache: Path) -> dict:
    """A wheel cache with one stand-in file per package and platform (the names pip gives)."""
    pins = build_addon.pinned_versions()
    tags = {"linux-x64": "manylinux_2_17_x86_64.manylinux2014_x86_64", "windows-x64": "win_amd64",
            "macos-arm64": "macosx_11_0_arm64"}
    pure = {"cycler", "packaging", "pyparsing", "python-dateutil", "tzdata", "tifffile", "trimesh"}
    names = {}
    for plat, tag in tags.items():
        (cache / plat).mkdir(parents=True)
        for pkg in build_addon.WHEEL_PACKAGES:
            stem = re.sub(r"[-_.]+", "_", pkg).lower() + "-" + pins[build_addon._norm(pkg)]
            name = f"{stem}-py3-none-any.whl" if pkg in pure else f"{stem}-cp311-cp311-{tag}.whl"
            with zipfile.ZipFile(cache / plat / name, "w") as zf:  # a wheel's top level: its package
                zf.writestr(re.sub(r"[-.]", "_", pkg) + "/__init__.py", "")
            names.setdefault(plat, []).append(name)
    return names


def test_one_package_per_platform_with_only_its_wheels(tmp_path):
    names = _fake_cache(tmp_path / "cache")
    paths = build_addon.build(str(tmp_path / "dist"), wheel_cache=str(tmp_path / "cache"))
    version = build_addon.manifest_version()
    assert [Path(p).name for p in paths] == [f"photogrammetry_lab-{version}-{p}.zip"
                                             for p in ("linux_x64", "windows_x64", "macos_arm64")]
    for path, plat in zip(paths, build_addon.DEFAULT_PLATFORMS):
        z = zipfile.ZipFile(path)
        m = tomllib.loads(z.read("blender_manifest.toml").decode())
        assert m["platforms"] == [plat]
        in_zip = sorted(n[len("wheels/"):] for n in z.namelist() if n.startswith("wheels/"))
        assert in_zip == sorted(names[plat]), plat  # every package once, no other platform's wheel
        assert sorted(w[len("./wheels/"):] for w in m["wheels"]) == in_zip
        for w in in_zip:
            assert build_addon.wheel_platforms(w) in (None, {plat}), w
        assert "matplotlib" in {w.split("-")[0] for w in in_zip}
        tops = {n.split("/")[0] for n in z.namelist()}
        assert "engine" in tops and "wheels" in tops and "addon" not in tops  # engine vendored in the add-on
        for w in in_zip:  # no wheel brings a global 'engine' (or 'addon') package
            wtops = {n.split("/")[0] for n in zipfile.ZipFile(z.open("wheels/" + w)).namelist()}
            assert not wtops & {"engine", "addon"}, w
        assert z.getinfo("wheels/" + in_zip[0]).compress_type == zipfile.ZIP_STORED


def test_bundled_wheels_cover_the_dependencies():
    """Every distribution the engine and the add-on import lazily, with all its (installed)
    requirements, is a wheel of the package or ships with Blender."""
    def norm(n):
        return re.sub(r"[-_.]+", "-", n).lower()
    shipped = {norm(p) for p in build_addon.WHEEL_PACKAGES}
    bundled = {norm(p) for p in build_addon.BLENDER_BUNDLED}
    todo, seen = list(shipped), set()
    while todo:
        name = todo.pop()
        if name in seen or name in bundled:
            continue
        seen.add(name)
        try:
            dist = importlib.metadata.distribution(name)
        except importlib.metadata.PackageNotFoundError:
            continue
        for req in dist.requires or []:
            if "extra ==" in req:
                continue
            marker = req.split(";", 1)[1] if ";" in req else ""
            if "python_version < \"3.1" in marker.replace("'", '"'):
                continue
            todo.append(norm(re.match(r"[A-Za-z0-9_.\-]+", req).group(0)))
    assert seen <= shipped, f"dependencies neither shipped as wheels nor bundled by Blender: {sorted(seen - shipped)}"
    assert {"matplotlib", "pillow", "contourpy", "kiwisolver", "fonttools"} <= shipped


def test_blender_validates_a_platform_package(tmp_path):
    """Blender's own extension tool (``blender --command extension validate``, in the pip bpy)
    accepts a per-platform package."""
    import bpy
    _fake_cache(tmp_path / "cache")
    path = build_addon.build(str(tmp_path / "dist"), wheel_cache=str(tmp_path / "cache"),
                             platforms=("windows-x64",))[0]
    tool = Path(bpy.utils.system_resource('SCRIPTS')) / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"
    if not tool.is_file():
        pytest.skip("Blender's extension tool is not in this bpy")
    proc = subprocess.run([sys.executable, str(tool), "validate", path], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_install_into_isolated_user_folder_and_run_operator(package, tmp_path):
    user = tmp_path / "user"
    user.mkdir()
    out = tmp_path / "result.json"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    env["BLENDER_USER_RESOURCES"] = str(user)
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(ROOT), str(package),
                           str(ROOT / "blend_samples" / "tombstone_targets"), str(out)],
                          cwd=str(tmp_path), env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r["user"].startswith(str(user))
    assert r["install"] == ["FINISHED"] and r["enabled"]
    ext = str(user)
    assert r["addon_file"].startswith(ext) and r["engine_file"].startswith(ext), r
    assert not r["global_engine"], "the installed extension must not import a top-level 'engine'"
    assert r["import"] == ["FINISHED"] and r["orient"] == ["FINISHED"]
    assert r["cameras"] == 6 and r["sigma0"] > 0
    assert r["uninstall"] == ["FINISHED"] and not r["enabled_after"] and not r["left"]


WHEELS_SCRIPT = SCRIPT.split("import bpy, addon_utils")[0] + r'''
import bpy, addon_utils
bpy.context.preferences.use_preferences_save = False
res = {"install": sorted(bpy.ops.extensions.package_install_files(
    filepath=zip_path, repo="user_default", enable_on_install=True))}
site = [p for p in sys.path if p.startswith(bpy.utils.resource_path('USER')) and p.endswith("site-packages")]
res["site"] = site
for p in site:  # the extension's wheels before the packages of this Python (as in a stock Blender)
    sys.path.remove(p)
    sys.path.insert(0, p)
import matplotlib, PIL, kiwisolver, scipy
res["from_wheels"] = sorted(m.__name__ for m in (matplotlib, PIL, kiwisolver, scipy)
                            if site and m.__file__.startswith(site[0]))
res["import"] = sorted(bpy.ops.pglab.import_project(directory=sample))
res["orient"] = sorted(bpy.ops.pglab.orient(method="bundle"))
res["report"] = sorted(bpy.ops.pglab.export_report(filepath=os.path.join(os.path.dirname(out), "rep")))
html = open(os.path.join(os.path.dirname(out), "rep_adjustment.html"), encoding="utf-8").read()
res["figures"] = html.count("<img")
json.dump(res, open(out, "w"))
'''


@pytest.mark.slow
def test_linux_package_with_real_wheels_draws_the_report(tmp_path):
    """The linux-x64 package with its wheels from PyPI (downloaded into tmp_path, ~145 MB;
    skipped offline): installed, its matplotlib, Pillow, kiwisolver and scipy come from the
    wheels and Export Report embeds the figures."""
    import platform
    if not (sys.platform.startswith("linux") and platform.machine() in ("x86_64", "AMD64")):
        pytest.skip("builds the package of the machine's platform: linux-x64 only")
    try:
        path = build_addon.build(str(tmp_path / "dist"), wheel_cache=str(tmp_path / "cache"),
                                 platforms=("linux-x64",))[0]
    except RuntimeError as e:
        pytest.skip(f"wheels not downloadable here: {str(e)[:200]}")
    m = tomllib.loads(zipfile.ZipFile(path).read("blender_manifest.toml").decode())
    assert m["platforms"] == ["linux-x64"] and len(m["wheels"]) == len(build_addon.WHEEL_PACKAGES)
    user = tmp_path / "user"
    user.mkdir()
    out = tmp_path / "result.json"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    env["BLENDER_USER_RESOURCES"] = str(user)
    proc = subprocess.run([sys.executable, "-c", WHEELS_SCRIPT, str(ROOT), path,
                           str(ROOT / "blend_samples" / "tombstone_targets"), str(out)],
                          cwd=str(tmp_path), env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r["install"] == ["FINISHED"] and r["site"]
    assert r["from_wheels"] == ["PIL", "kiwisolver", "matplotlib", "scipy"], r["site"]
    assert r["import"] == r["orient"] == r["report"] == ["FINISHED"]
    assert r["figures"] >= 3
