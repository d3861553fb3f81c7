"""The adjustment report (engine.report.html, engine.report.plots, pglab report).

On the embedded sample (blend_samples/tombstone_targets, adjusted as run_sample does: control
weighted, calibrated camera held, data snooping) and on a synthetic convergent block with
control, check points, a 3.6 px blunder and self-calibration (k1-k2 correlated): the HTML
parses, is self-contained, shows σ0 and the RMSE values with the printed digits, embeds one
valid PNG per plot, escapes ids, and the CLI writes HTML, PDF and JSON.
"""
from __future__ import annotations

import base64
import json
import math
import os
import pathlib
import struct
import subprocess
import sys
from html.parser import HTMLParser

import numpy as np
import pytest

from engine import ObjectPoint
from engine.adjustment.bundle import BundleOptions, bundle_adjust
from engine.cli import main
from engine.errors import InputError
from engine.io.project_csv import read_project
from engine.report.html import html_report, rmse_3d, write_html_report
from engine.report import plots as rp
from engine.synthetic.blocks import close_range

ROOT = pathlib.Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "blend_samples" / "tombstone_targets"

PNG_SIG = b"\x89PNG\r\n\x1a\n"
EVIL = "<b>&"


class _Doc(HTMLParser):
    """Collects the text, the <img> tags and the cells with a class."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.text, self.imgs, self.cls_cells, self.tags = [], [], [], []
        self._cls = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags.append(tag)
        if tag == "img":
            self.imgs.append(a)
        if tag == "td":
            self._cls = a.get("class")
        if tag in ("script", "link", "iframe"):
            raise AssertionError(f"external / active element <{tag}> in the report")

    def handle_endtag(self, tag):
        if tag == "td":
            self._cls = None

    def handle_data(self, data):
        self.text.append(data)
        if self._cls:
            self.cls_cells.append((self._cls, data))


def _parse(text, doc=None):
    """``text`` fed to ``doc`` (default a new :class:`_Doc`), with ``alltext`` set."""
    doc = _Doc() if doc is None else doc
    doc.feed(text)
    doc.close()
    doc.alltext = "\n".join(doc.text)
    return doc


def _png_size(b: bytes):
    assert b[:8] == PNG_SIG
    assert b[12:16] == b"IHDR"
    return struct.unpack(">II", b[16:24])


def _imgs_png(doc):
    out = []
    for a in doc.imgs:
        src = a["src"]
        assert src.startswith("data:image/png;base64,"), src[:40]
        out.append((a.get("alt"), base64.b64decode(src.split(",", 1)[1], validate=True)))
    return out


@pytest.fixture(scope="module")
def sample():
    p = read_project(str(SAMPLE))
    r = bundle_adjust(p, BundleOptions(snoop=True))
    truth = json.loads((SAMPLE / "truth.json").read_text())
    return p, r, truth


@pytest.fixture(scope="module")
def synth():
    """Convergent ring of 8 photos, 8 control, 4 check, one blunder, the point P005 renamed <b>&."""
    p, truth_eo, truth_pts = close_range(seed=4, n_img=8, n_pts=60, camera_kw=dict(k1=-0.1, k2=0.05),
                                         scale_bar=False)
    for j, (k, X) in enumerate(truth_pts.items()):
        if j < 8:
            p.points[k] = ObjectPoint(k, X.copy(), np.full(3, 1e-4), "control")
        elif j < 12:
            p.points[k] = ObjectPoint(k, X.copy(), None, "check")
    pt = p.points.pop("P020")
    pt.id = EVIL
    p.points[EVIL] = pt
    for o in p.observations:
        if o.point == "P020":
            o.point = EVIL
    p.observations[30].uv = p.observations[30].uv + [3.0, -2.0]  # 12 σ blunder (σ 0.3 px)
    bad = (p.observations[30].image, p.observations[30].point)
    r = bundle_adjust(p, BundleOptions(self_calibrate=("f", "cx", "cy", "k1", "k2"), snoop=True))
    return p, r, bad


def test_sample_report_numbers_plots_and_truth(sample, tmp_path):
    p, r, truth = sample
    out = write_html_report(tmp_path / "sample.html", p, r, truth=truth)
    assert os.path.exists(out)
    text = pathlib.Path(out).read_text(encoding="utf-8")
    doc = _parse(text)
    assert doc.tags[0] == "html" and "style" in doc.tags and "http" not in text.split("<body>")[0].replace(
        'name="viewport"', "")
    # σ0 with the digits of the text report (.4f), redundancy, iterations
    assert f"{r.sigma0:.4f}" in doc.alltext and str(r.redundancy) in doc.alltext
    assert r.reason in doc.alltext
    # check and control RMSE (mm, 3 decimals) incl. 3D, as in the result
    assert len(r.check) >= 10
    for v in list(r.check_rmse) + [rmse_3d(r.check_rmse)]:
        assert f"{v * 1000:.3f}" in doc.alltext
    for v in r.control_rmse:
        assert f"{v * 1000:.3f}" in doc.alltext
    # the sample meets its accuracy statement: check RMSE 3D below 1/5000 of the 1.7 m object
    assert rmse_3d(r.check_rmse) < 1.7 / 5000
    # every check point's intersected error appears in its row
    c = r.check[0]
    assert f"{c['dX'] * 1000:.3f}" in doc.alltext
    # EO std in mm and arc-seconds
    e = r.images["IMG_0003"]  # σ of the angles in radians in memory
    assert f"{e['sX0'] * 1000:.3f}" in doc.alltext and f"{np.degrees(e['somega']) * 3600:.1f}" in doc.alltext
    # accuracy against the generator's truth: camera-position RMSE per axis, recomputed here
    d = np.array([[r.images[i]["X0"], r.images[i]["Y0"], r.images[i]["Z0"]] for i in truth["images"]]) - \
        np.array([truth["images"][i]["X0"] for i in truth["images"]])
    rm = np.sqrt(np.mean(d ** 2, axis=0))
    assert np.linalg.norm(rm) < 2e-3  # the sample's bound on the camera positions
    for v in rm:
        assert f"{v * 1000:.3f}" in doc.alltext
    assert "Accuracy against the truth" in doc.alltext
    # plots: residual vectors (6 images → one figure), histogram, layout, ellipses; no IO
    # correlation (camera held)
    imgs = _imgs_png(doc)
    alts = [a for a, _ in imgs]
    assert alts == ["Residual vectors 1", "Normalised residuals", "Layout", "Error ellipses"]
    sizes = {a: _png_size(b) for a, b in imgs}
    assert sizes["Layout"] == (round(12.0 * rp.DPI), round(4.4 * rp.DPI))
    assert sizes["Normalised residuals"] == (round(8.0 * rp.DPI), round(4.5 * rp.DPI))
    assert sizes["Error ellipses"] == (round(8.0 * rp.DPI), round(6.4 * rp.DPI))
    assert sizes["Residual vectors 1"] == (round((3.0 * 4 + 0.4) * rp.DPI), round((2.6 * 2 + 0.6) * rp.DPI))
    assert all(len(b) > 5000 for _, b in imgs)
    assert len(text) < 2_000_000


def test_synthetic_report_escaping_correlations_blunders(synth, tmp_path):
    p, r, bad = synth
    assert any("high correlation" in w for w in r.warnings)
    extra = [("Dense <cloud>", {"points": 12345, "note": "<script>x</script>"}),
             ("Mesh", {"headers": ["stat", "value"], "rows": [["faces", 1000], ["p95 [mm]", 1.25]]}),
             ("Raw", "<p id='raw'>pipeline <em>HTML</em></p>")]
    text = html_report(p, r, title="Block <&>", extra_sections=extra)
    doc = _parse(text)
    # escaping: the id never appears raw, its escaped form does, and the parser gets it back
    assert EVIL not in text and "&lt;b&gt;&amp;" in text
    assert EVIL in doc.text or any(EVIL in t for t in doc.text)
    assert "<script>" not in text and "Block &lt;&amp;&gt;" in text
    assert "<em>HTML</em>" in text  # caller's HTML kept
    assert "12345" in doc.alltext and "1.25" in doc.alltext
    # σ0 and check RMSE
    assert f"{r.sigma0:.4f}" in doc.alltext
    for v in r.check_rmse:
        assert f"{v * 1000:.3f}" in doc.alltext
    # the k1-k2 correlation (> 0.9) is highlighted, the others are not
    M = np.array(r.io_correlation["nikon"]["matrix"])
    names = r.io_correlation["nikon"]["params"]
    rho = M[names.index("k1"), names.index("k2")]
    assert abs(rho) > 0.9
    hi = [t for c, t in doc.cls_cells if c == "hi"]
    assert f"{rho:+.3f}" in hi
    n_high = int(np.sum(np.abs(M - np.eye(len(M))) > 0.9))
    assert len([t for t in hi if t.startswith(("+", "-")) and "." in t and len(t) == 6]) == n_high
    # the blunder is the worst w-test and listed with its w
    b = r.blunders[0]
    assert (b["image"], b["point"]) == bad and abs(b["w"]) > 3.29
    assert f"{b['w']:+.2f}" in hi
    # one PNG per plot: residual vectors, histogram, IO correlations, layout, ellipses
    imgs = _imgs_png(doc)
    assert [a for a, _ in imgs] == ["IO correlations", "Residual vectors 1", "Normalised residuals", "Layout",
                                    "Error ellipses"]
    for _, png in imgs:
        w, h = _png_size(png)
        assert 300 <= w <= 2000 and 200 <= h <= 2000


def test_plot_functions_return_png(synth):
    p, r, _ = synth
    d = r.to_dict()
    for png, size in ((rp.layout_png(p, d), (12.0, 4.4)), (rp.error_ellipses_png(d), (8.0, 6.4)),
                      (rp.normalized_residuals_png(p, r), (8.0, 4.5)), (rp.io_correlation_png(r), (4.6 + 0.8, 4.2)),
                      (rp.residual_vectors_png(p, r, ["I00", "I01"]), (3.0 * 2 + 0.4, 2.6 + 0.6))):
        assert _png_size(png) == (round(size[0] * rp.DPI), round(size[1] * rp.DPI))
    # normalised residuals are the w-tests of the result (snooping on): mean ≈ 0, std ≈ 1
    w, is_w = rp.normalized_residuals(p, r)
    assert is_w and len(w) == 2 * len(r.residuals)
    wc = w[np.abs(w) < 3.29]
    assert abs(np.mean(wc)) < 0.1 and 0.8 < np.std(wc) < 1.2
    # without w-tests: v / σ of the measurement (σ = 0.3 px)
    d2 = dict(d)
    d2["residuals"] = [{k: v for k, v in row.items() if k in ("image", "point", "vx", "vy")} for row in d["residuals"]]
    v, is_w = rp.normalized_residuals(p, d2)
    assert not is_w and v[0] == pytest.approx(d["residuals"][0]["vx"] / 0.3)
    with pytest.raises(ValueError):
        rp.io_correlation_png({"io_correlation": {}})


def test_ellipse_axes_and_nice_number():
    t = math.radians(30.0)
    Rm = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
    C = Rm @ np.diag([4.0, 1.0]) @ Rm.T
    a, b, ang = rp.ellipse_axes(np.stack([C, np.diag([1.0, 9.0])]))
    assert a == pytest.approx([2.0, 3.0]) and b == pytest.approx([1.0, 1.0])
    assert ang[0] == pytest.approx(30.0) and abs(abs(ang[1]) - 90.0) < 1e-9
    assert [rp.nice_number(x) for x in (0.37, 7.0, 1.0, 2.5, 0.0012)] == pytest.approx([0.2, 5.0, 1.0, 2.0, 0.001])


def test_cli_report_adjusts_and_reports_a_result(sample, tmp_path):
    _, r, _ = sample
    html_path, pdf_path, js = tmp_path / "r.html", tmp_path / "r.pdf", tmp_path / "r.json"
    assert main(["report", str(SAMPLE), "--snoop", "--out", str(html_path), "--pdf", str(pdf_path),
                 "--truth", str(SAMPLE / "truth.json"), "--json", str(js)]) == 0
    doc = _parse(html_path.read_text(encoding="utf-8"))
    assert f"{r.sigma0:.4f}" in doc.alltext and "Accuracy against the truth" in doc.alltext
    data = pdf_path.read_bytes()  # write_pdf_report: tables as text pages + the figures
    assert data[:5] == b"%PDF-" and data.rstrip().endswith(b"%%EOF") and len(data) > 20000
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".tmp")]
    res = json.loads(js.read_text())
    assert res["report"]["html"] == str(html_path.resolve()) and res["sigma0"] == pytest.approx(r.sigma0)
    # report an existing result of `pglab adjust --json`
    adj = tmp_path / "adj.json"
    assert main(["adjust", str(SAMPLE), "--json", str(adj)]) == 0
    h2 = tmp_path / "r2.html"
    assert main(["report", str(SAMPLE), "--result", str(adj), "--out", str(h2), "--angle-unit", "mgon",
                 "--no-plots"]) == 0
    d = json.loads(adj.read_text())
    doc2 = _parse(h2.read_text(encoding="utf-8"))
    assert f"{d['sigma0']:.4f}" in doc2.alltext and "σω [mgon]" in doc2.alltext and not doc2.imgs
    e = d["images"]["IMG_0001"]  # degrees in the JSON
    assert "omega" not in e and f"{e['somega_deg'] * 400 / 360 * 1000:.2f}" in doc2.alltext
    # a result JSON written before the angles had _deg keys (omega … skappa in degrees) reports the same
    old = dict(d, images={i: {k.removesuffix("_deg"): v for k, v in im.items()} for i, im in d["images"].items()})
    h3 = tmp_path / "r3.html"
    assert main(["report", str(SAMPLE), "--result", _write(tmp_path / "old.json", json.dumps(old)), "--out", str(h3),
                 "--angle-unit", "mgon", "--no-plots"]) == 0
    doc3 = _parse(h3.read_text(encoding="utf-8"))
    assert [t for t in doc3.text if "generated" not in t] == [t for t in doc2.text if "generated" not in t]
    # bad inputs → exit 2 with file: field: problem
    bad = tmp_path / "bad.json"
    bad.write_text('{"sigma0": 1.0}')
    assert main(["report", str(SAMPLE), "--result", str(bad), "--out", str(tmp_path / "x.html")]) == 2
    bad.write_text("{not json")
    assert main(["report", str(SAMPLE), "--result", str(bad), "--out", str(tmp_path / "x.html")]) == 2
    assert not (tmp_path / "x.html").exists()
    from engine.cli.report import load_result_json
    with pytest.raises(InputError, match="not a bundle result"):
        load_result_json(_write(tmp_path / "b2.json", '{"images": {}}'))
    assert load_result_json(_write(tmp_path / "b3.json", json.dumps({"bundle": d})))["sigma0"] == d["sigma0"]


def _write(path, text):
    path.write_text(text)
    return str(path)


def test_report_modules_do_not_import_matplotlib_at_import_time():
    code = ("import sys, engine, engine.report.html, engine.report.plots, engine.cli.report, engine.cli.app;"
            "engine.cli.app.build_parser(); print('matplotlib' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_free_network_without_scale_reads_unscaled(tmp_path):
    """No control, no GNSS, no scale bar: the report says the scale is arbitrary (issue 14)."""
    from engine.report.html import UNSCALED_NOTE
    p, _, _ = close_range(seed=4, n_img=8, n_pts=40, scale_bar=False)
    assert not p.distances and not any(q.role == "control" for q in p.points.values())
    r = bundle_adjust(p, BundleOptions(datum="free"))
    text = pathlib.Path(write_html_report(tmp_path / "free.html", p, r)).read_text(encoding="utf-8")
    assert "unscaled (free network without control, GNSS or scale bars)" in text
    assert UNSCALED_NOTE.split(":")[0] in text
    scaled, _, _ = close_range(seed=4, n_img=8, n_pts=40, scale_bar=True)
    r2 = bundle_adjust(scaled, BundleOptions(datum="free"))
    text2 = pathlib.Path(write_html_report(tmp_path / "bar.html", scaled, r2)).read_text(encoding="utf-8")
    assert "known (control, GNSS positions or scale bars)" in text2 and "unscaled (" not in text2
