"""Photos SfM left out (engine.sfm.recovery): a weak photo the incremental mapper skips is
registered by resection, two models with a known similarity are merged, a photo that still fails
gets its reason; the principal-point default of run_sfm (principal_point_trial)."""
from __future__ import annotations

import os

import numpy as np
import pytest

pycolmap = pytest.importorskip("pycolmap")

pytestmark = pytest.mark.pycolmap

from engine.adjustment.bundle import BundleOptions, bundle_adjust  # noqa: E402
from engine.geometry.transform3d import fit_similarity3d  # noqa: E402
from engine.sfm.options import SfMOptions  # noqa: E402
from engine.sfm.reconstruction import principal_point_trial  # noqa: E402
from engine.sfm.recovery import (DatabaseMatches, merge_model, model_from_reconstruction, recover,  # noqa: E402
                                 register_images)
from engine.synthetic.blocks import close_range  # noqa: E402

WEAK = 5  # COLMAP image id of the weak photo (camera000001_frame000004.png)


def _dataset(tmp_path, n_frames=8, n_points=300, seed=3):
    """A synthetic COLMAP database (keypoints, verified matches, no noise) and its truth."""
    o = pycolmap.SyntheticDatasetOptions()
    o.num_rigs, o.num_cameras_per_rig, o.num_frames_per_rig, o.num_points3D = 1, 1, n_frames, n_points
    pycolmap.set_random_seed(seed)
    path = os.path.join(str(tmp_path), "database.db")
    db = pycolmap.Database.open(path)
    try:
        truth = pycolmap.synthesize_dataset(o, db)
    finally:
        db.close()
    return path, truth


def _weaken(path, image_id, keypoints):
    """Keep only the matches of ``image_id`` that involve ``keypoints`` (a weak photo)."""
    db = pycolmap.Database.open(path)
    try:
        for pid, g in zip(*db.read_two_view_geometries()):
            i, j = pycolmap.pair_id_to_image_pair(pid)
            if image_id in (i, j):
                m = np.asarray(g.inlier_matches)
                g.inlier_matches = m[np.isin(m[:, 0 if i == image_id else 1], list(keypoints))]
                db.update_two_view_geometry(i, j, g)
    finally:
        db.close()


def _map(path, tmp_path):
    mp = pycolmap.IncrementalPipelineOptions()
    mp.num_threads, mp.min_model_size = 2, 2
    mp.random_seed = mp.mapper.random_seed = mp.triangulation.random_seed = 0
    out = os.path.join(str(tmp_path), "sparse")
    os.makedirs(out, exist_ok=True)
    return pycolmap.incremental_mapping(path, str(tmp_path), out, mp)


def _split(truth, first):
    """Two copies of ``truth``: one with the photos ``first`` only, one with all the others."""
    a, b = pycolmap.Reconstruction(truth), pycolmap.Reconstruction(truth)
    for rec, keep in ((a, True), (b, False)):
        for im in list(rec.images.values()):
            if (im.name in first) != keep:
                rec.deregister_frame(im.frame_id)
    return a, b


def _centre_errors(project, truth):
    """|X0 − truth| per image after a similarity fitted to all centres (the SfM frame is arbitrary)."""
    names = sorted(project.images)
    src = np.array([project.images[n].X0 for n in names])
    dst = np.array([truth.find_image_with_name(n).projection_center() for n in names])
    T = fit_similarity3d(src, dst)
    return dict(zip(names, np.linalg.norm(T.apply(src) - dst, axis=1)))


def test_weak_photo_left_out_by_the_mapper_is_registered(tmp_path):
    path, truth = _dataset(tmp_path)
    weak = truth.images[WEAK].name
    _weaken(path, WEAK, range(0, 300, 15))  # 20 keypoints: fewer than COLMAP's 30 inliers
    recs = _map(path, tmp_path)
    assert len(recs) == 1
    rec = recs[0]
    assert rec.num_reg_images() == 7 and not any(im.name == weak for im in rec.images.values() if im.has_pose)
    names = sorted(im.name for im in truth.images.values())
    model, info = recover(recs, path, names)
    assert info["registered"] == [weak] and info["reasons"] == {} and info["merged_models"] == []
    prj = model.project
    assert sorted(prj.images) == names
    obs = [o for o in prj.observations if o.image == weak]
    assert len(obs) == 20  # one observation per matched keypoint, all inliers
    err = _centre_errors(prj, truth)
    ring = np.median(np.linalg.norm([truth.find_image_with_name(n).projection_center() for n in names], axis=1))
    assert err[weak] < 1e-6 * ring  # noise-free data: the resection is exact
    # and our bundle takes the recovered photo along
    r = bundle_adjust(prj, BundleOptions(datum="free"))
    assert r.converged and r.image_rms[weak]["n"] == 20 and r.image_rms[weak]["rms_px"] < 1e-3


def test_photo_that_still_fails_gets_its_reason(tmp_path):
    path, truth = _dataset(tmp_path)
    weak = truth.images[WEAK].name
    rec = pycolmap.Reconstruction(truth)
    rec.deregister_frame(truth.images[WEAK].frame_id)
    model = model_from_reconstruction(rec)
    db = DatabaseMatches(path)
    # one pair left: 25 correct matches to the model, 35 scrambled ones; RANSAC keeps ~25
    rng = np.random.default_rng(0)
    nb, m = next(iter(db.pairs[weak].items()))
    m = m[:60].copy()
    m[25:, 1] = rng.permutation(m[25:, 1])
    db.pairs[weak] = {nb: m}
    done, reasons = register_images(model, db, [weak], min_inliers=40)
    assert done == [] and weak not in model.project.images
    text = reasons[weak]
    n_matches, n_inl = (int(t) for t in text.split(": ")[1].replace(",", "").split()[0:6:5])
    assert text == f"{weak}: {n_matches} matches to the model, {n_inl} inliers after RANSAC (needs 40)"
    assert 25 <= n_inl < 40 and n_matches >= 60
    # the same photo with the default 12 inliers is registered
    done, reasons = register_images(model, db, [weak])
    assert done == [weak] and reasons == {}
    # a photo without any match to an oriented photo
    db.pairs[weak] = {}
    model.project.images.pop(weak)
    done, reasons = register_images(model, db, [weak])
    assert reasons[weak].startswith(f"{weak}: no verified match with an oriented photo")


def test_merge_of_two_models_with_a_known_similarity(tmp_path):
    path, truth = _dataset(tmp_path)
    names = sorted(im.name for im in truth.images.values())
    a, b = _split(truth, names[:4])  # no photo in common: linked by matches only
    q = np.array([0.1, 0.2, 0.3, 0.9])
    S = pycolmap.Sim3d(2.5, pycolmap.Rotation3d(q / np.linalg.norm(q)), np.array([1.0, -2.0, 3.0]))
    b.transform(S)
    ma, mb = model_from_reconstruction(a), model_from_reconstruction(b, prefix="m1_")
    info = merge_model(ma, mb, DatabaseMatches(path))
    assert info["merged"] and info["common_points"] == 300 and info["inliers"] == 300
    assert info["scale"] == pytest.approx(1 / 2.5, rel=1e-9) and info["rms_rel"] < 1e-9
    assert sorted(info["added_images"]) == names[4:]
    prj = ma.project
    assert sorted(prj.images) == names and len(prj.points) == 300  # common points became one
    for n in names:
        np.testing.assert_allclose(prj.images[n].X0, truth.find_image_with_name(n).projection_center(), atol=1e-9)
    assert max(len([o for o in prj.observations if o.point == k]) for k in prj.points) == 8
    r = bundle_adjust(prj, BundleOptions(datum="free"))  # the joint bundle
    assert r.converged and max(v["rms_px"] for v in r.image_rms.values()) < 1e-3


def test_second_model_of_the_mapper_is_merged(tmp_path):
    # two groups of 5 photos linked by only 12 matches per cross pair (below COLMAP's
    # min_num_matches = 15): the mapper builds two models, the merge ties them by those matches
    path, truth = _dataset(tmp_path, n_frames=10)
    db = pycolmap.Database.open(path)
    try:
        for pid, g in zip(*db.read_two_view_geometries()):
            i, j = pycolmap.pair_id_to_image_pair(pid)
            if (i <= 5) != (j <= 5):
                g.inlier_matches = np.asarray(g.inlier_matches)[:12]
                db.update_two_view_geometry(i, j, g)
    finally:
        db.close()
    recs = _map(path, tmp_path)
    assert sorted(r.num_reg_images() for r in recs.values()) == [5, 5]
    names = sorted(im.name for im in truth.images.values())
    model, info = recover(recs, path, names)
    (m,) = info["merged_models"]
    assert m["merged"] and m["inliers"] == m["common_points"] >= 30 and m["rms_rel"] < 1e-5
    assert len(m["added_images"]) == 5 and info["registered"] == [] and info["reasons"] == {}
    err = _centre_errors(model.project, truth)
    assert sorted(err) == names and max(err.values()) < 1e-5
    r = bundle_adjust(model.project, BundleOptions(datum="free"))  # the joint bundle
    assert r.converged and max(v["rms_px"] for v in r.image_rms.values()) < 1e-3


def test_merge_refused_without_common_points(tmp_path):
    path, truth = _dataset(tmp_path)
    names = sorted(im.name for im in truth.images.values())
    a, b = _split(truth, names[:4])
    db = DatabaseMatches(path)
    for n in names[4:]:  # no matches between the two groups
        for m in names[:4]:
            db.pairs[n].pop(m, None)
            db.pairs[m].pop(n, None)
    ma, mb = model_from_reconstruction(a), model_from_reconstruction(b, prefix="m1_")
    info = merge_model(ma, mb, db)
    assert not info["merged"] and info["reason"] == "0 common points with the main model (needs 6)"
    assert sorted(ma.project.images) == names[:4]


def test_sfm_options_recovery_fields():
    o = SfMOptions().validate()
    assert o.recover is True and o.recover_min_inliers == 12 and str(o.principal_point) == "auto"
    for field, bad in (("recover_min_inliers", 3), ("recover_max_error_px", 0.0), ("recover", "yes"),
                       ("principal_point", "sometimes")):
        with pytest.raises(Exception, match=field):
            SfMOptions(**{field: bad}).validate()


# ============================================================================ principal point
def _bopts(names, progress):
    return BundleOptions(self_calibrate=names, datum="free", progress=progress)


def test_principal_point_default_on_a_convergent_block():
    # ring of 12 rolled photos; the principal point starts 18 px (in x) from the truth
    p, _, _ = close_range(seed=1, n_img=12, n_pts=150, scale_bar=False)
    true_cx, true_cy = p.cameras["nikon"].cx, p.cameras["nikon"].cy
    p.cameras["nikon"].cx += 18.0
    r = bundle_adjust(p, _bopts(("f", "k1"), None))
    rec = {}
    r2 = principal_point_trial(p, r, ("f", "k1"), _bopts, None, rec)
    assert rec["estimated"] and r2 is not r
    assert "cx" in r2.cameras["nikon"]["estimated"] and "cy" in r2.cameras["nikon"]["estimated"]
    c = p.cameras["nikon"]
    assert abs(c.cx - true_cx) < 1.0 and abs(c.cy - true_cy) < 1.0
    s = rec["cameras"]["nikon"]
    assert s["sigma_cx"] < s["limit_px"] == pytest.approx(0.0025 * 6000)


def test_principal_point_held_when_p1_p2_take_it():
    # the same ring with p1, p2: cx, cy cannot be separated from them and the EO: held, with why
    p, _, _ = close_range(seed=1, n_img=12, n_pts=150, scale_bar=False)
    cx0 = p.cameras["nikon"].cx
    calib = ("f", "k1", "p1", "p2")
    r = bundle_adjust(p, _bopts(calib, None))
    rec = {}
    r2 = principal_point_trial(p, r, calib, _bopts, None, rec)
    assert not rec["estimated"] and r2 is r and p.cameras["nikon"].cx == cx0
    assert "high correlation" in rec["reason"]
    assert any(w.startswith("principal point held at the image centre") for w in r.warnings)
