"""Shared test configuration.

Third-party data live in ``../shared/data`` beside the repository (never copied into it);
tests that need them use the ``data_dir`` fixture, which skips cleanly when it is absent.

Markers (declared in pyproject.toml, ``--strict-markers``): ``bpy``, ``pycolmap``, ``data`` and
``slow``, set by ``pytestmark`` or a decorator in the test files; every test that uses the
``data_dir`` fixture (directly or through ``rc30`` and the like) is marked ``data`` here, so
``pytest -m "not data"`` is the run of a machine without ../shared/data.
"""
from __future__ import annotations

import pathlib

import pytest

from helpers import required_dir

ROOT = pathlib.Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"


def pytest_collection_modifyitems(config, items):
    for item in items:
        if "data_dir" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.data)


@pytest.fixture
def data_dir():
    if not DATA.is_dir():
        pytest.skip("../shared/data is not present")
    return DATA


@pytest.fixture
def rc30(data_dir):
    return required_dir(data_dir / "aerial_rc30_pair_chula")


@pytest.fixture
def blender():
    """Factory-fresh empty Blender file with the add-on enabled (pip ``bpy``); disabled afterwards."""
    bpy = pytest.importorskip("bpy")
    import addon_utils

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.preferences.use_preferences_save = False  # never write userpref.blend
    mod = addon_utils.enable("addon", default_set=True)
    assert mod is not None, "addon_utils.enable could not import the 'addon' package"
    yield mod
    if addon_utils.check("addon")[1]:
        addon_utils.disable("addon", default_set=True)
