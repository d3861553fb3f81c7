"""The adjustment report without matplotlib (a stock Blender without the extension's wheels).

The HTML report is written all the same — every table, no figure — with a visible note under
the title that names the import error and what to install, and a one-line note where each
figure would be; the PDF report (matplotlib only) raises a named InputError with the next
step; ``pglab report`` exits 0 for the HTML and 2 (message, no traceback) for ``--pdf``; in
Blender, Export Report and Export Model (report on) finish with the scene unchanged.

matplotlib is made unimportable in two ways: ``sys.modules[name] = None`` for the modules the
report imports (in this process, restored afterwards), and, in a subprocess, an import hook
that raises ``ModuleNotFoundError: No module named 'matplotlib'`` as a Python without it does.
"""
from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import pytest

from engine.adjustment.bundle import BundleOptions, bundle_adjust
from engine.errors import InputError
from engine.io.project_csv import read_project
from engine.report import html as rh
from engine.report import plots as rp
from test_report_html import _Doc
from test_report_html import _parse as _parse_html

ROOT = pathlib.Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "blend_samples" / "tombstone_targets"
MPL_MODULES = ("matplotlib", "matplotlib.figure", "matplotlib.backends", "matplotlib.backends.backend_agg",
               "matplotlib.backends.backend_pdf", "matplotlib.collections", "matplotlib.patches",
               "matplotlib.image")

#: a subprocess prelude: importing matplotlib fails as in a Python without it
BLOCK = r'''
import sys
class _NoMatplotlib:
    def find_spec(self, name, path=None, target=None):
        if name == "matplotlib" or name.startswith("matplotlib."):
            raise ModuleNotFoundError(f"No module named {name.split('.')[0]!r}", name=name)
        return None
sys.meta_path.insert(0, _NoMatplotlib())
'''


class _Text(_Doc):
    """The report's text, images and cells (:class:`test_report_html._Doc`), plus the element
    ids and the text outside the figures (``parts``: a figure's caption goes with it)."""

    def __init__(self):
        super().__init__()
        self.parts, self.ids, self.in_figure = [], [], False

    def handle_starttag(self, tag, attrs):
        super().handle_starttag(tag, attrs)
        self.in_figure |= tag == "figure"
        if dict(attrs).get("id"):
            self.ids.append(dict(attrs)["id"])

    def handle_endtag(self, tag):
        super().handle_endtag(tag)
        self.in_figure &= tag != "figure"

    def handle_data(self, data):
        super().handle_data(data)
        if not self.in_figure:
            self.parts.append(data)


def _parse(text):
    return _parse_html(text, _Text())


@pytest.fixture(scope="module")
def sample():
    p = read_project(str(SAMPLE))
    return p, bundle_adjust(p, BundleOptions(snoop=True))


@pytest.fixture
def no_matplotlib(monkeypatch):
    for name in MPL_MODULES:
        monkeypatch.setitem(sys.modules, name, None)


def test_plot_library_missing_names_the_import_error(no_matplotlib):
    why = rp.plot_library_missing()
    assert why and "matplotlib" in why


def test_html_report_without_matplotlib_has_the_tables_and_a_note(sample, no_matplotlib, tmp_path):
    p, r = sample
    out = rh.write_html_report(tmp_path / "r.html", p, r)
    doc = _parse(pathlib.Path(out).read_text(encoding="utf-8"))
    assert not doc.imgs
    assert "no-plots" in doc.ids and "figures of this report are left out" in doc.alltext
    assert "pip install matplotlib" in doc.alltext and "Traceback" not in doc.alltext
    # the tables are all there: σ0 with its printed digits, the exterior orientation of every image
    assert f"{r.sigma0:.4f}" in doc.alltext and all(iid in doc.alltext for iid in p.images)
    n_notes = doc.alltext.count("left out (no plot library")
    assert n_notes >= 3  # layout, error ellipses, residual vectors, histogram …
    assert os.listdir(tmp_path) == ["r.html"]


def test_same_tables_with_and_without_matplotlib(sample, tmp_path, monkeypatch):
    """Without the plot library only the figures (and their notes) differ."""
    p, r = sample
    with_figs = _parse(rh.html_report(p, r))
    for name in MPL_MODULES:
        monkeypatch.setitem(sys.modules, name, None)
    without = _parse(rh.html_report(p, r))

    def tables(doc):
        return [t for t in doc.parts if "generated" not in t and "left out" not in t and t.strip()]
    assert len(with_figs.imgs) >= 3 and not without.imgs
    extra = set(tables(without)) - set(tables(with_figs))
    assert extra == set(), extra
    missing = [t for t in tables(with_figs) if t not in set(tables(without))]
    assert missing == [], missing


def test_pdf_report_without_matplotlib_is_a_named_error(sample, no_matplotlib, tmp_path):
    p, r = sample
    with pytest.raises(InputError, match=r"pdf: .*matplotlib.*pip install matplotlib") as e:
        rh.write_pdf_report(tmp_path / "r.pdf", p, r)
    assert e.value.field == "pdf"
    assert os.listdir(tmp_path) == []


def test_no_plots_option_needs_no_note(sample, no_matplotlib):
    p, r = sample
    doc = _parse(rh.html_report(p, r, plots=False))
    assert "no-plots" not in doc.ids and "left out" not in doc.alltext


def test_cli_report_in_a_python_without_matplotlib(tmp_path):
    """``pglab report`` in a subprocess where importing matplotlib fails as in a stock Python."""
    html_path, pdf_path, js = tmp_path / "r.html", tmp_path / "r.pdf", tmp_path / "r.json"
    code = BLOCK + (
        "from engine.cli import main\n"
        "rc1 = main(['report', sys.argv[1], '--out', sys.argv[2], '--json', sys.argv[4]])\n"
        "rc2 = main(['report', sys.argv[1], '--out', sys.argv[2] + '2.html', '--pdf', sys.argv[3]])\n"
        "print('RC', rc1, rc2, 'matplotlib' in sys.modules)\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-c", code, str(SAMPLE), str(html_path), str(pdf_path), str(js)],
                          capture_output=True, text=True, cwd=str(tmp_path), env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "RC 0 2 False" in proc.stdout, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    assert "pglab: error:" in proc.stderr and "No module named 'matplotlib'" in proc.stderr
    assert "pip install matplotlib" in proc.stderr
    doc = _parse(html_path.read_text(encoding="utf-8"))
    assert not doc.imgs and "No module named 'matplotlib'" in doc.alltext
    assert json.loads(js.read_text())["report"]["html"] == str(html_path.resolve())
    assert not pdf_path.exists() and not [f for f in os.listdir(tmp_path) if f.endswith(".tmp")]


@pytest.mark.bpy
def test_addon_export_report_and_model_without_matplotlib(blender, tmp_path, monkeypatch):
    """In a Blender without matplotlib, Export Report and Export Model (its report option on by
    default) finish, write the HTML without figures and with the note, and change nothing in
    the scene."""
    import bpy
    from addon import api
    from addon.scene_project import store_project
    from test_addon import _photos, _synthetic
    from test_addon_guard import _assert_same, _scene_state
    from test_addon_surface import textured_mesh

    p, truth = _synthetic(noise_px=0.2)
    store_project(bpy.context.scene, p, filepaths=_photos(tmp_path / "photos", list(truth)))
    assert bpy.ops.pglab.orient(method="bundle") == {'FINISHED'}
    mesh = textured_mesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.2]], [[0, 1, 2], [0, 2, 3]], (0.5, 0.5, 0.0))
    api.select([mesh])
    for name in MPL_MODULES:
        monkeypatch.setitem(sys.modules, name, None)
    bpy.context.view_layer.update()  # the mesh's matrix_world from its location
    before = _scene_state()
    assert bpy.ops.pglab.export_report(filepath=str(tmp_path / "report")) == {'FINISHED'}
    _assert_same(_scene_state(), before)
    assert "Wrote report_adjustment.json, report_adjustment.html" in bpy.context.scene.pglab.status
    doc = _parse((tmp_path / "report_adjustment.html").read_text(encoding="utf-8"))
    assert not doc.imgs and "no-plots" in doc.ids and "matplotlib" in doc.alltext
    assert f"{bpy.context.scene.pglab.result.sigma0:.4f}" in doc.alltext
    assert bpy.ops.pglab.export_model(filepath=str(tmp_path / "model.obj"), selected_only=True) == {'FINISHED'}
    _assert_same(_scene_state(), before)
    assert "report model_adjustment.json, model_adjustment.html" in bpy.context.scene.pglab.status
    assert (tmp_path / "model.obj").is_file() and "no-plots" in _parse(
        (tmp_path / "model_adjustment.html").read_text(encoding="utf-8")).ids
