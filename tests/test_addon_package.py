"""The packaged extension: build the zip (no-wheels mode), install it through Blender's
extension machinery into an isolated user folder, run operators from it, uninstall.

Blender reads ``BLENDER_USER_RESOURCES`` when ``bpy`` is first imported and ``bpy`` can be
imported once per process, so the install runs in a fresh ``python`` subprocess with a
temporary user folder (nothing of the real user configuration is touched).  In that process
the repository (and its editable install) is removed from the import path first, so the
add-on *and* the engine come from the installed extension.
"""
from __future__ import annotations

import json
import os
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
    return Path(build_addon.build(str(out), wheels=False))


def test_zip_layout_and_manifest(package):
    version = tomllib.loads((ROOT / "addon" / "blender_manifest.toml").read_text())["version"]
    assert package.name == f"photogrammetry_lab-{version}.zip"
    names = set(zipfile.ZipFile(package).namelist())
    assert {"blender_manifest.toml", "__init__.py", "operators.py", "scene_project.py", "ops_orient.py",
            "engine/__init__.py", "engine/geometry/blender_frame.py", "engine/io/project_csv.py"} <= names
    assert not any("__pycache__" in n for n in names)
    m = tomllib.loads(zipfile.ZipFile(package).read("blender_manifest.toml").decode())
    assert m["id"] == "photogrammetry_lab" and "wheels" not in m


def test_manifest_with_wheels_lists_every_platform():
    wheels = ["/c/linux-x64/scipy-1.13.1-cp311-cp311-manylinux_2_17_x86_64.manylinux2014_x86_64.whl",
              "/c/windows-x64/scipy-1.13.1-cp311-cp311-win_amd64.whl",
              "/c/macos-arm64/scipy-1.13.1-cp311-cp311-macosx_12_0_arm64.whl",
              "/c/linux-x64/tifffile-2024.8.30-py3-none-any.whl"]
    m = tomllib.loads(build_addon.manifest_text(wheels, ("linux-x64", "windows-x64", "macos-arm64")))
    assert m["platforms"] == ["linux-x64", "windows-x64", "macos-arm64"]
    assert m["wheels"][1] == "./wheels/scipy-1.13.1-cp311-cp311-win_amd64.whl" and len(m["wheels"]) == 4
    assert m["permissions"]["files"]  # the tables still follow
    pins = build_addon.pinned_versions()
    assert pins.get("scipy") == "1.13.1" and "numpy" not in build_addon.WHEEL_PACKAGES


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
