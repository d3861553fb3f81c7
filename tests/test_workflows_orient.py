"""engine.workflows.orient: every method through ``orient_project`` / ``orient_photos`` gives the
numbers of the direct engine calls; residual rows are pixels with v = computed − observed
(u right, v down, checked against a hand projection); the georeferencing policies; bad options
raise InputError naming the field.

Synthetic truth with fixed seeds (engine.synthetic.blocks.close_range: a convergent ring of 6 photos
around a 2 m object, 0.3 px noise); structure from motion is replaced by a stand-in that returns
the true block in an arbitrary similarity frame (the real pycolmap runs are tests/test_sfm.py).
"""
from __future__ import annotations

import copy
import dataclasses
import json

import numpy as np
import pytest

from engine.synthetic.blocks import close_range
from engine.adjustment.bundle import BundleOptions, bundle_adjust
from engine.errors import Cancelled, InputError
from engine.geometry.collinearity import project_pixels
from engine.geometry.rotation import matrix_from_opk, opk_from_matrix
from engine.project import Image, ObjectPoint, Observation, Project
from engine.sfm.options import SfMOptions
from engine.workflows.orient import (GeoreferencePolicy, OrientMethod, OrientOptions, add_control, orient_photos,
                                     orient_project)

N_CONTROL, N_CHECK = 10, 3
OFFSET = np.array([512000.0, 5402000.0, 310.0])  # survey frame = truth + OFFSET (UTM-sized)


def _block(seed=3, noise_px=0.3):
    """Ring block: the first N_CONTROL points control (σ 1 mm), the next N_CHECK check, the rest
    tie points without coordinates.  Returns (project, truth EO {id: (X0, opk)}, truth points)."""
    p, eo, pts = close_range(seed=seed, n_img=6, n_pts=40, noise_px=noise_px, scale_bar=False)
    for k, (pid, X) in enumerate(pts.items()):
        pt = p.points[pid]
        if k < N_CONTROL:
            pt.XYZ, pt.role, pt.sigma = X.copy(), "control", np.full(3, 0.001)
        elif k < N_CONTROL + N_CHECK:
            pt.XYZ, pt.role = X.copy(), "check"
        else:
            pt.XYZ = None
    return p, eo, pts


# ============================================================================ the methods
def test_resection_equals_engine_and_rows_are_pixels():
    from engine.orientation.resection import resect_image
    p, eo, _ = _block()
    ref = copy.deepcopy(p)
    res = orient_project(p, "resection")
    assert res.method == OrientMethod.RESECTION and res.n_oriented == 6 and res.sigma0_unit == "px"
    parts = []
    for iid in eo:
        r = resect_image(ref, iid, use_initial=True)
        np.testing.assert_allclose(p.images[iid].X0, r.X0, atol=1e-12)
        np.testing.assert_allclose(p.images[iid].opk, r.opk, atol=1e-14)
        parts.append((r.sigma0, r.redundancy))
        assert np.linalg.norm(r.X0 - eo[iid][0]) < 0.01
    red = sum(r for _, r in parts)
    assert res.redundancy == red == 6 * (2 * N_CONTROL - 6)
    assert res.sigma0 == pytest.approx(np.sqrt(sum(s * s * r for s, r in parts) / red), rel=1e-12)
    # rows: pixels, v = computed − observed, u right / v down (no distortion: exact)
    obs = {(o.image, o.point): o.uv for o in ref.observations}
    assert len(res.image_residuals) == 6 * N_CONTROL
    for row in res.image_residuals:
        im, cam = p.images[row.image], p.camera_of(row.image)
        uv = project_pixels(cam, im.R(), im.X0, p.points[row.point].XYZ[None])[0]
        np.testing.assert_allclose([row.vx, row.vy], uv - obs[row.image, row.point], atol=1e-6)
    assert max(abs(r.vy) for r in res.image_residuals) > 0.05  # the noise shows, so the sign is tested
    # tie points intersected; check points intersected from the oriented photos
    assert res.detail.tie_points_intersected == 40 - N_CONTROL - N_CHECK
    assert sorted(r.point for r in res.point_residuals) == sorted(list(p.points)[N_CONTROL:N_CONTROL + N_CHECK])
    assert all(r.kind == "check" for r in res.point_residuals) and max(res.check_rmse) < 2e-3
    d = json.loads(json.dumps(res.to_dict()))
    assert d["method"] == "resection" and "omega_deg" in d["detail"]["images"]["I00"]
    assert d["image_residuals"][0] == res.image_residuals[0].to_dict()


def test_dlt_equals_engine_and_rows_are_pixels():
    from engine.orientation.dlt import dlt
    p, eo, _ = _block(noise_px=0.1)
    ref = copy.deepcopy(p)
    res = orient_project(p, "dlt", OrientOptions(images=("I01", "I02")))
    assert res.n_oriented == 6  # the others keep their approximate EO
    obs = {(o.image, o.point): o.uv for o in ref.observations}
    for iid in ("I01", "I02"):
        cam = ref.camera_of(iid)
        ids, uv, XYZ = ref.image_points(iid)
        xy = np.column_stack([uv[:, 0] - cam.width / 2.0, cam.height / 2.0 - uv[:, 1]])
        r = dlt(xy, XYZ, ids=ids)
        np.testing.assert_allclose(p.images[iid].X0, r.decomposition.X0, atol=1e-12)
        got = res.detail.results[iid]
        np.testing.assert_allclose(got.L, r.L, rtol=1e-12)
        cx, cy = res.detail.principal_point_px[iid]
        assert (cx, cy) == pytest.approx((cam.width / 2 + r.decomposition.x0, cam.height / 2 - r.decomposition.y0))
        # hand computation: the DLT's own projection (photo frame about the centre, y up) in pixels
        for row in (x for x in res.image_residuals if x.image == iid):
            x, y = r.project(ref.points[row.point].XYZ[None])[0]
            computed = np.array([x + cam.width / 2.0, cam.height / 2.0 - y])
            np.testing.assert_allclose([row.vx, row.vy], computed - obs[iid, row.point], atol=1e-7)
    assert res.redundancy == 2 * (2 * N_CONTROL - 11)


def test_bundle_equals_engine_and_rows_are_pixels():
    p, eo, _ = _block()
    ref = copy.deepcopy(p)
    opts = OrientOptions(bundle=BundleOptions(self_calibrate=("f",), snoop=True))
    res = orient_project(p, "bundle", opts)
    b = bundle_adjust(ref, BundleOptions(self_calibrate=("f",), snoop=True))
    assert res.sigma0 == pytest.approx(b.sigma0, rel=1e-12) and res.redundancy == b.redundancy
    np.testing.assert_allclose(res.check_rmse, b.check_rmse, rtol=1e-12)
    np.testing.assert_allclose(res.control_rmse, b.control_rmse, rtol=1e-12)
    assert res.bundle is res.detail and len(res.image_residuals) == len(b.residuals)
    for iid in eo:
        np.testing.assert_allclose(p.images[iid].X0, ref.images[iid].X0, atol=1e-12)
    obs = {(o.image, o.point): o.uv for o in ref.observations}
    for row in res.image_residuals[::7]:  # adjusted EO, IO and point (control points move within σ)
        im, cam, X = p.images[row.image], p.camera_of(row.image), res.bundle.points[row.point]
        uv = project_pixels(cam, im.R(), im.X0, np.array([[X["X"], X["Y"], X["Z"]]]))[0]
        np.testing.assert_allclose([row.vx, row.vy], uv - obs[row.image, row.point], atol=1e-6)
    kinds = [r.kind for r in res.point_residuals]
    assert kinds.count("control") == N_CONTROL and kinds.count("check") == N_CHECK
    assert json.loads(json.dumps(res.to_dict()))["bundle"]["redundancy"] == b.redundancy


def test_stepwise_equals_engine():
    from engine.orientation.absolute_orientation import absolute_orientation, orient_model
    from engine.orientation.model import form_model
    from engine.orientation.relative_orientation import pair_photo_coords, relative_orientation
    p, eo, _ = _block(noise_px=0.1)
    ref = copy.deepcopy(p)
    res = orient_project(p, "stepwise", OrientOptions(left="I00", right="I01"))
    ids, xl, xr, fl, fr = pair_photo_coords(ref, "I00", "I01")
    ro = relative_orientation(xl, xr, fl, fr, method="dependent", ids=ids)
    m = form_model(xl, xr, *ro.model_cameras(), fl, fr, ids=ids, names=("I00", "I01"), orientation_dof=5)
    known = [i for i in m.ids if ref.points[i].XYZ is not None]
    ao = absolute_orientation(m.xyz[[m.ids.index(i) for i in known]], np.array([ref.points[i].XYZ for i in known]),
                              ids=known, check_ids=[i for i in known if ref.points[i].role == "check"])
    om = orient_model(m, ao)
    for iid in ("I00", "I01"):
        np.testing.assert_allclose(p.images[iid].X0, om.eo[iid]["X0"], atol=1e-12)
        assert np.linalg.norm(p.images[iid].X0 - eo[iid][0]) < 0.01
    assert res.sigma0 == pytest.approx(ao.sigma0, rel=1e-12) and res.sigma0_unit == "m"
    assert res.redundancy == ao.redundancy
    np.testing.assert_allclose(res.check_rmse, ao.rmse_check, rtol=1e-12)
    # the relative orientation's corrections (photo frame, y up) as pixel rows (v down)
    rows = {(r.image, r.point): r for r in res.image_residuals}
    for pid, v in zip(ro.ids, ro.residuals):
        assert (rows["I00", pid].vx, rows["I00", pid].vy) == pytest.approx((v[0], -v[1]), abs=1e-12)
        assert (rows["I01", pid].vx, rows["I01", pid].vy) == pytest.approx((v[2], -v[3]), abs=1e-12)
    assert res.detail.to_dict()["absolute"]["eo"]["I00"]["omega_deg"] == pytest.approx(
        np.degrees(om.eo["I00"]["opk"][0]))


def test_progress_and_cancel():
    p, _, _ = _block()
    seen = []
    orient_project(p, "resection", progress=lambda f, m: seen.append(f) or True)
    assert seen[-1] == 1.0 and seen == sorted(seen)
    with pytest.raises(Cancelled):
        orient_project(copy.deepcopy(p), "dlt", progress=lambda f, m: False)


# ============================================================================ bad options
@pytest.mark.parametrize("method,kw,field", [
    ("nope", {}, "method"),
    ("resection", {"images": ("NOPE",)}, "images"),
    ("resection", {"roles": ("ctrl",)}, "roles"),
    ("stepwise", {"left": "I00", "right": "NOPE"}, "right"),
    ("stepwise", {"left": "I00", "right": "I00"}, "right"),
    ("stepwise", {"left": "", "right": "I00"}, "left"),
    ("stepwise", {"left": "I00", "right": "I01", "relative_method": "x"}, "relative_method"),
    ("stepwise", {"left": "I00", "right": "I01", "bx": 0.0}, "bx"),
    ("bundle", {"bundle": {"robust": "huber"}}, "bundle"),
    ("bundle", {"control_sigma_m": -1.0}, "control_sigma_m"),
    ("georeference", {"georeference": "gcp_list"}, "gcp_file"),
    ("georeference", {"georeference": "nope"}, "georeference"),
    ("georeference", {"georeference": "none"}, "georeference"),
    ("bundle", {"sfm": SfMOptions(max_image_size=0)}, "max_image_size"),
    ("bundle", {"sfm": SfMOptions(matcher="vocab")}, "matcher"),
    ("bundle", {"sfm": SfMOptions(self_calibrate=("f", "zz"))}, "self_calibrate"),
    ("bundle", {"sfm": SfMOptions(camera_model="FISHEYE")}, "camera_model"),
])
def test_bad_options_name_the_field(method, kw, field):
    p, _, _ = _block()
    with pytest.raises(InputError) as e:
        orient_project(p, method, OrientOptions(**kw))
    assert e.value.field == field and e.value.file == "<options>"


# ============================================================================ georeferencing
def _sfm_frame():
    """A similarity survey → SfM frame (scale, rotation, shift): the stand-in SfM's arbitrary frame."""
    Q = matrix_from_opk(0.4, -0.25, 1.3)
    s, t = 0.37, np.array([3.0, -1.0, 2.5])
    return lambda X: s * (np.asarray(X, float) - OFFSET) @ Q.T + t, Q


def _scene_and_sfm():
    """(scene project: photos I00.. with the control in the survey frame + its measurements,
    stand-in SfM result: the block in the SfM frame with ids I00.jpg.., tie points only)."""
    from engine.sfm.reconstruction import SfMResult
    p, eo, pts = _block(seed=4, noise_px=0.2)
    T, Q = _sfm_frame()
    cam = p.cameras["nikon"]
    scene = Project(cameras={cam.id: cam})
    sfm = Project(cameras={"1": dataclasses.replace(cam, id="1")})
    for iid, (X0, opk) in eo.items():
        scene.images[iid] = Image(iid, cam.id, f"{iid}.jpg")
        sfm.images[f"{iid}.jpg"] = Image(f"{iid}.jpg", "1", f"/photos/{iid}.jpg", X0=T(X0 + OFFSET),
                                         opk=np.array(opk_from_matrix(Q @ matrix_from_opk(*opk))))
    for k, (pid, X) in enumerate(pts.items()):
        role = p.points[pid].role
        if role == "tie":
            sfm.points[pid] = ObjectPoint(pid, T(X + OFFSET), None, "tie")
        else:
            scene.points[pid] = ObjectPoint(pid, X + OFFSET, p.points[pid].sigma, role)
    for o in p.observations:
        if p.points[o.point].role == "tie":
            sfm.observations.append(Observation(f"{o.image}.jpg", o.point, o.uv.copy()))
        else:
            scene.observations.append(Observation(o.image, o.point, o.uv.copy()))
    return scene, (lambda: SfMResult(copy.deepcopy(sfm), None, list(sfm.images), [], {})), eo


@pytest.fixture
def fake_sfm(monkeypatch):
    import engine.sfm.reconstruction as rec
    scene, make, eo = _scene_and_sfm()
    calls = []

    def run_sfm(images, options):
        calls.append((images, options))
        options.progress is None or options.progress(0.5, "features: stand-in")
        return make()
    monkeypatch.setattr(rec, "run_sfm", run_sfm)
    return scene, make, eo, calls


def test_sfm_auto_georeferences_to_the_projects_control(fake_sfm):
    from engine.sfm.reconstruction import georeference
    scene, make, eo, calls = fake_sfm
    photos = {iid: f"/photos/{iid}.jpg" for iid in scene.images}
    seen = []
    res = orient_project(scene, "sfm", progress=lambda f, m: seen.append((f, m)) or True, photos=photos)
    assert calls[0][0] == list(photos.values()) and seen[0] == (0.45, "features: stand-in") and seen[-1][0] == 1.0
    assert res.method == OrientMethod.SFM and res.georeference == GeoreferencePolicy.CONTROL
    assert sorted(res.project.images) == sorted(scene.images) and res.registered == [f"{i}.jpg" for i in eo]
    for iid, (X0, opk) in eo.items():
        assert np.linalg.norm(res.project.images[iid].X0 - (X0 + OFFSET)) < 2e-3
        assert res.project.images[iid].file == f"/photos/{iid}.jpg"  # the photo's path from SfM
    # the same numbers as the direct engine call (in the SfM's image ids)
    r = make()
    ctrl = {k: p.XYZ for k, p in scene.points.items()}
    obs = [(f"{o.image}.jpg", o.point, *o.uv) for o in scene.observations]
    g = georeference(r.project, ctrl, obs, check_ids=[k for k, p in scene.points.items() if p.role == "check"],
                     sigma={k: p.sigma if p.sigma is not None else 0.01 for k, p in scene.points.items()})
    assert res.sigma0 == pytest.approx(g.bundle.sigma0, rel=1e-12) and res.redundancy == g.bundle.redundancy
    np.testing.assert_allclose(res.check_rmse, g.bundle.check_rmse, rtol=1e-12)
    for iid in eo:
        np.testing.assert_allclose(res.project.images[iid].X0, r.project.images[f"{iid}.jpg"].X0, atol=1e-9)
    assert res.detail.georeference.result.similarity.m == pytest.approx(1 / 0.37, rel=1e-4)
    d = json.loads(json.dumps(res.to_dict()))
    assert d["georeference"] == "control" and "similarity" in d["detail"]["georeference"]


def test_sfm_auto_without_enough_control_stays_free(fake_sfm):
    scene, make, eo, calls = fake_sfm
    ctrl = [k for k, p in scene.points.items() if p.role == "control"]
    scene.observations = [o for o in scene.observations if o.point not in ctrl[2:]]
    res = orient_project(scene, "sfm", photos={iid: f"/photos/{iid}.jpg" for iid in scene.images})
    assert res.georeference == GeoreferencePolicy.NONE and res.sigma0 is None
    assert any(w.startswith("not georeferenced: 2 control point(s)") for w in res.warnings)
    assert set(scene.points) <= set(res.project.points)  # the control stays in the project
    # the control policy refuses before SfM runs
    calls.clear()
    with pytest.raises(InputError) as e:
        orient_project(scene, "sfm", OrientOptions(georeference="control"), photos={"I00": "/a.jpg", "I01": "/b.jpg"})
    assert e.value.field == "georeference" and not calls


def test_sfm_none_and_gcp_list(fake_sfm, tmp_path):
    from engine.io.odm import metric_gcps, read_gcp_list
    from engine.sfm.reconstruction import georeference
    scene, make, eo, calls = fake_sfm
    free = orient_photos(["/photos/I00.jpg", "/photos/I01.jpg"], OrientOptions(georeference="none"))
    assert free.georeference == GeoreferencePolicy.NONE and sorted(free.project.images) == sorted(make().project.images)
    # an ODM gcp_list.txt: pixel centres (0, 0) = engine (0.5, 0.5)
    lines = ["WGS84 UTM 32N"]
    for o in scene.observations:
        X = scene.points[o.point].XYZ
        lines.append(f"{X[0]!r} {X[1]!r} {X[2]!r} {o.uv[0] - 0.5!r} {o.uv[1] - 0.5!r} {o.image}.jpg {o.point}")
    (tmp_path / "gcp_list.txt").write_text("\n".join(lines) + "\n")
    checks = tuple(k for k, p in scene.points.items() if p.role == "check")
    opts = OrientOptions(georeference="gcp_list", gcp_file=str(tmp_path / "gcp_list.txt"), check_ids=checks,
                         control_sigma_m=0.002)
    res = orient_photos(str(tmp_path), opts)
    assert res.georeference == GeoreferencePolicy.GCP_LIST and res.detail.georeference.crs == "WGS84 UTM 32N"
    gl = read_gcp_list(tmp_path / "gcp_list.txt")
    gcps, _ = metric_gcps(gl)
    r = make()
    g = georeference(r.project, gcps, [(o.image, o.gcp, *o.uv) for o in gl.observations], check_ids=checks,
                     sigma=0.002)
    assert res.sigma0 == pytest.approx(g.bundle.sigma0, rel=1e-12)
    np.testing.assert_allclose(res.check_rmse, g.bundle.check_rmse, rtol=1e-12)
    for iid in eo:
        np.testing.assert_allclose(res.project.images[f"{iid}.jpg"].X0, eo[iid][0] + OFFSET, atol=2e-3)
    # a bad gcp file fails before SfM runs
    calls.clear()
    (tmp_path / "bad.txt").write_text("WGS84 UTM 32N\n1 2 3 4 5\n")
    with pytest.raises(InputError):
        orient_photos(str(tmp_path), dataclasses.replace(opts, gcp_file=str(tmp_path / "bad.txt")))
    assert not calls


@pytest.mark.parametrize("name, text, georeference, field", [
    ("geo.txt", "EPSG:32633\n", "geo_txt", "image_name"),  # only the projection line (the reader's error)
    ("geo.txt", "EPSG:32633\nI00.jpg 500000 5000000 100\n", "geo_txt", "images"),
    ("gcp.txt", "WGS84 UTM 33N\n500000 5000000 100 10 10 I00.jpg A\n", "gcp_list", "gcps"),
])
def test_sfm_inputs_are_checked_before_sfm(fake_sfm, tmp_path, name, text, georeference, field):
    *_, calls = fake_sfm
    (tmp_path / name).write_text(text)
    key = "geo_file" if georeference == "geo_txt" else "gcp_file"
    with pytest.raises(InputError) as e:
        orient_photos(str(tmp_path), OrientOptions(georeference=georeference, **{key: str(tmp_path / name)}))
    assert e.value.field == field and e.value.file == str(tmp_path / name) and not calls
    with pytest.raises(InputError, match="not a folder of photos"):
        orient_photos(str(tmp_path / "nowhere"), OrientOptions(georeference="none"))
    assert not calls


def test_sfm_geo_txt_and_exif_gps(fake_sfm, tmp_path, monkeypatch):
    import engine.io.exif as exif
    from engine.io.odm import geo_txt_to_project
    from engine.sfm.gps import georeference_with_gps
    scene, make, eo, calls = fake_sfm
    rng = np.random.default_rng(9)
    gnss = {f"{iid}.jpg": X0 + OFFSET + rng.normal(0, 0.005, 3) for iid, (X0, _) in eo.items()}
    (tmp_path / "geo.txt").write_text("WGS84 UTM 32N\n" + "".join(
        f"{k} {x[0]!r} {x[1]!r} {x[2]!r} 0 0 0 0.01 0.02\n" for k, x in gnss.items()))
    res = orient_photos(str(tmp_path), OrientOptions(georeference="geo_txt", geo_file=str(tmp_path / "geo.txt")))
    ref = georeference_with_gps(make(), geo_txt_to_project(tmp_path / "geo.txt"), frame="utm", self_calibrate=())
    assert res.georeference == GeoreferencePolicy.GEO_TXT
    assert res.detail.georeference.result.gps_rms == pytest.approx(ref.gps_rms, rel=1e-12)
    assert res.sigma0 == pytest.approx(ref.bundle.sigma0, rel=1e-12)
    for iid in eo:
        np.testing.assert_allclose(res.project.images[f"{iid}.jpg"].X0, ref.project.images[f"{iid}.jpg"].X0,
                                   atol=1e-9)
    # EXIF GPS: the photos SfM ran on are read (local east-north-up frame)
    asked = []

    def images_from_exif(photos, frame="enu", **kw):
        asked.append((photos, frame))
        g = Project()
        for k, x in gnss.items():
            g.images[k] = Image(k, "", k, X0=x - OFFSET, sigma_X0=np.array([0.01, 0.01, 0.02]))
        return g, {"frame": {"type": "enu"}}
    monkeypatch.setattr(exif, "images_from_exif", images_from_exif)
    res = orient_photos(str(tmp_path), OrientOptions(georeference="exif_gps"))
    assert asked == [(str(tmp_path), "enu")] and res.georeference == GeoreferencePolicy.EXIF_GPS
    for iid, (X0, _) in eo.items():
        assert np.linalg.norm(res.project.images[f"{iid}.jpg"].X0 - X0) < 0.02


def test_georeference_method_similarity_then_bundle():
    """The georeferencing step alone on an oriented block with its control (the sample pipeline's
    chain): similarity only, then with the bundle and per-measurement σ — the numbers of
    engine.sfm.reconstruction.georeference."""
    from engine.sfm.reconstruction import georeference
    scene, make, eo = _scene_and_sfm()
    sigma = np.array([0.3, 0.4])
    ctrl = {k: p.XYZ.copy() for k, p in scene.points.items()}
    obs = [Observation(f"{o.image}.jpg", o.point, o.uv.copy(), sigma) for o in scene.observations]
    checks = [k for k, p in scene.points.items() if p.role == "check"]
    sig = {k: p.sigma if p.sigma is not None else 0.001 for k, p in scene.points.items()}
    # similarity only
    p = add_control(make().project, copy.deepcopy(list(scene.points.values())), copy.deepcopy(obs))
    res = orient_project(p, "georeference", OrientOptions(georeference="control", control_sigma_m=0.001,
                                                          georeference_bundle=False))
    g = georeference(make().project, ctrl, [(o.image, o.point, *o.uv) for o in obs],
                     check_ids=checks, sigma=sig, run_bundle=False)
    assert res.bundle is None and res.sigma0 is None
    np.testing.assert_allclose(res.check_rmse, g.similarity_check["rmse"], rtol=1e-12)
    np.testing.assert_allclose(res.detail.result.similarity.rotation, g.similarity.rotation, atol=1e-14)
    assert {r.point for r in res.point_residuals} == set(scene.points)
    # with the bundle (snooping on, measurement σ kept)
    bopt = BundleOptions(self_calibrate=("f", "k1"), snoop=True)
    p = add_control(make().project, copy.deepcopy(list(scene.points.values())), copy.deepcopy(obs))
    res = orient_project(p, "georeference", OrientOptions(georeference="control", control_sigma_m=0.001, bundle=bopt))
    q = make().project
    g = georeference(q, ctrl, [(o.image, o.point, *o.uv) for o in obs],
                     check_ids=checks, sigma=sig, run_bundle=False)
    for o in q.observations:
        if o.point in sig:
            o.sigma = sigma
    oriented = {k: v for k, v in q.images.items() if v.oriented}
    b = bundle_adjust(Project(cameras=q.cameras, images=oriented, points=q.points, observations=q.observations),
                      dataclasses.replace(bopt, datum="control"))
    assert res.sigma0 == pytest.approx(b.sigma0, rel=1e-12) and res.redundancy == b.redundancy
    np.testing.assert_allclose(res.check_rmse, b.check_rmse, rtol=1e-12)
    assert res.bundle.datum == "control" and res.bundle.blunders == b.blunders
    # a control id that is a tie point is refused
    with pytest.raises(InputError) as e:
        add_control(make().project, [ObjectPoint(next(iter(make().project.points)), np.zeros(3), role="control")])
    assert e.value.field == "point"


def test_sfm_reports_each_left_out_photo_with_its_reason(fake_sfm, monkeypatch):
    import engine.sfm.reconstruction as rec
    scene, make, eo, calls = fake_sfm

    def run_sfm(images, options):
        r = make()
        r.unregistered = ["I99.jpg"]
        r.unregistered_reasons = {"I99.jpg": "I99.jpg: 11 matches to the model, 6 inliers after RANSAC (needs 12)"}
        return r
    monkeypatch.setattr(rec, "run_sfm", run_sfm)
    res = orient_photos(["/photos/I00.jpg", "/photos/I01.jpg"], OrientOptions(georeference="none"))
    n = len(res.registered)
    assert f"1 of {n + 1} photo(s) not oriented: I99.jpg" in res.warnings
    assert "I99.jpg: 11 matches to the model, 6 inliers after RANSAC (needs 12)" in res.warnings
