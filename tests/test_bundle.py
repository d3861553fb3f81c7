"""Bundle block adjustment: Jacobians, Schur statistics vs the full normal matrix, datum
options, self-calibration, GNSS lever arm, scale bars, data snooping, robust loss, RC-30."""
import copy

import numpy as np
import pytest
import yaml

from engine import Camera, Image, ObjectPoint, Observation, Project
from engine.adjustment.bundle import BundleOptions, bundle_adjust, build_problem
from engine.adjustment.bundle.model import _extra_rows, _point_priors
from engine.adjustment.bundle.normals import _Normals
from engine.adjustment.bundle.solver import _apply
from engine.adjustment.bundle.statistics import _point_covariances, _reduced_covariance, _redundancy_numbers
from engine.adjustment.bundle.options import Datum, RobustLoss, SchurMode
from engine.errors import DatumError, InputError
from engine.geometry.rotation import matrix_from_opk, opk_from_matrix, rotvec_from_matrix

import _bundle_reference
from engine.synthetic.blocks import aerial_block, close_range


def _eo_errors(p, truth_eo):
    dX, dA = [], []
    for iid, (X0, opk) in truth_eo.items():
        img = p.images[iid]
        dX.append(img.X0 - X0)
        dA.append(np.linalg.norm(rotvec_from_matrix(img.R().T @ matrix_from_opk(*opk))))
    return np.array(dX), np.array(dA)


def _full_system(prob, N):
    """Dense full normal matrix [[U, W], [Wᵀ, V]] assembled from the same Jacobian blocks."""
    n = prob.n_red
    elim = np.where(prob.pt_elim)[0]
    pcol = {p: n + 3 * i for i, p in enumerate(elim)}
    tot = n + 3 * len(elim)
    rows = []
    for k in range(len(N.pidx)):
        for a in range(2):
            row = np.zeros(tot)
            for j, c in enumerate(N.cols[k]):
                if c >= 0:
                    row[c] += N.Jc[k, a, j]
            p = N.pidx[k]
            if prob.pt_elim[p]:
                row[pcol[p]:pcol[p] + 3] += N.Jp[k, a]
            rows.append(row)
    er, erows, ecols, evals = N.extra
    for e in range(len(er)):
        row = np.zeros(tot)
        m = erows == e
        np.add.at(row, ecols[m], evals[m])
        rows.append(row)
    for p in elim:
        for a in range(3):
            if prob.ctrl_w[p, a] > 0:
                row = np.zeros(tot)
                row[pcol[p] + a] = np.sqrt(prob.ctrl_w[p, a])
                rows.append(row)
    A = np.array(rows)
    return A, pcol


def test_jacobians_against_finite_differences():
    p, _, _ = aerial_block(seed=3, strips=2, per_strip=3, n_tie=20, n_gcp=4,
                           camera_kw=dict(k1=-0.05, k2=0.02, p1=1e-4, p2=-2e-4, b1=0.5, b2=-0.3))
    from engine.adjustment.bundle.initial import initialize
    initialize(p)
    opt = BundleOptions(self_calibrate=("f", "cx", "cy", "k1", "k2", "k3", "p1", "p2", "b1", "b2"))
    prob = build_problem(p, opt)
    r0, Jc, cols, Jp, _ = _bundle_reference.image_residuals(prob)
    n = prob.n_red
    # step per column: 1 mm / 1e-3 px for positions and f, cx, cy, b1, b2 (survey-size
    # coordinates lose digits for smaller steps), 1e-7 for angles and distortion coefficients
    big = set(prob.eo_col[:, :3].ravel()) | {prob.io_col[0, j] for j in (0, 1, 2, 8, 9)}
    for col in range(n):
        h = 1e-3 if col in big else 1e-7
        dx = np.zeros(n)
        dx[col] = h
        old = _apply(prob, dx, np.zeros_like(prob.XYZ))
        r1 = _bundle_reference.image_residuals(prob, need_jac=False)[0]
        prob.X0, prob.R, prob.io, prob.XYZ, prob.lever = old
        dx[col] = -h
        old = _apply(prob, dx, np.zeros_like(prob.XYZ))
        r2 = _bundle_reference.image_residuals(prob, need_jac=False)[0]
        prob.X0, prob.R, prob.io, prob.XYZ, prob.lever = old
        num = (r1 - r2) / (2 * h)
        ana = np.einsum("kaj,kj->ka", Jc, (cols == col).astype(float))
        scale = max(np.abs(num).max(), 1e-6)
        assert np.abs(num - ana).max() < 1e-5 * scale + 1e-7, col
    for a in range(3):
        dy = np.zeros_like(prob.XYZ)
        dy[:, a] = 1e-4
        old = _apply(prob, np.zeros(n), dy)
        r1 = _bundle_reference.image_residuals(prob, need_jac=False)[0]
        prob.X0, prob.R, prob.io, prob.XYZ, prob.lever = old
        old = _apply(prob, np.zeros(n), -dy)
        r2 = _bundle_reference.image_residuals(prob, need_jac=False)[0]
        prob.X0, prob.R, prob.io, prob.XYZ, prob.lever = old
        num = (r1 - r2) / 2e-4
        assert np.allclose(num, Jp[:, :, a], rtol=1e-5, atol=1e-7)


def test_aerial_block_recovers_truth_and_schur_statistics_match_full_matrix():
    p, truth_eo, truth_pts = aerial_block(seed=0)
    from engine.adjustment.bundle.initial import initialize
    initialize(p)
    r = bundle_adjust(p, BundleOptions(snoop=True))
    assert r.converged
    # σ0 ≈ 1 for correctly stated σ (r ≈ 2000): within 10 %
    assert abs(r.sigma0 - 1.0) < 0.1, r.sigma0
    dX, dA = _eo_errors(p, truth_eo)
    sX = np.array([[r.images[i]["sX0"], r.images[i]["sY0"], r.images[i]["sZ0"]] for i in truth_eo])
    assert np.all(np.abs(dX) < 4 * sX)  # every EO element within 4 σ
    tie = [k for k in truth_pts if k.startswith("T") and k in r.points]
    err = np.array([[r.points[k][a] - truth_pts[k][i] for i, a in enumerate("XYZ")] for k in tie])
    sd = np.array([[r.points[k]["s" + a] for a in "XYZ"] for k in tie])
    z = err / sd
    assert 0.75 < np.sqrt(np.mean(z ** 2)) < 1.25  # errors are consistent with the reported std
    # ---- the Schur-complement covariances equal the inverse of the full normal matrix
    prob = build_problem(p, BundleOptions())
    N = _Normals(prob, BundleOptions())
    A, pcol = _full_system(prob, N)
    Qfull = np.linalg.inv(A.T @ A)
    Q = _reduced_covariance(N, prob)
    n = prob.n_red
    assert np.allclose(Q, Qfull[:n, :n], rtol=1e-6, atol=1e-12 * np.abs(Q).max())
    Qpp = _point_covariances(N, prob, Q)
    for pnum in list(pcol)[:40]:
        c = pcol[pnum]
        assert np.allclose(Qpp[pnum], Qfull[c:c + 3, c:c + 3], rtol=1e-6, atol=1e-14)
    # redundancy numbers: diag(I − A Q Aᵀ) for the image rows
    rn = _redundancy_numbers(N, prob, Q, Qpp)
    H = np.einsum("ij,jk,ik->i", A, Qfull, A)
    assert np.allclose(rn.reshape(-1), 1 - H[:rn.size], atol=1e-8)
    assert abs(rn.sum() + (1 - H[rn.size:]).sum() - r.redundancy) < 1e-6  # Σ r_i = redundancy


def test_gnss_only_datum():
    """Camera positions from GNSS (σ 2 cm) are the only datum: the block lands within ~σ."""
    p, truth_eo, truth_pts = aerial_block(seed=5, n_gcp=0, gnss_sigma=0.02)
    r = bundle_adjust(p, BundleOptions())
    assert r.datum == "gnss" and r.converged and abs(r.sigma0 - 1) < 0.1
    dX, _ = _eo_errors(p, truth_eo)
    assert np.sqrt(np.mean(dX ** 2)) < 0.03
    tie = [k for k in truth_pts if k in r.points]
    err = np.array([[r.points[k][a] - truth_pts[k][i] for i, a in enumerate("XYZ")] for k in tie])
    sd = np.array([[r.points[k]["s" + a] for a in "XYZ"] for k in tie])
    assert 0.7 < np.sqrt(np.mean((err / sd) ** 2)) < 1.3  # errors consistent with the reported std


def test_gnss_lever_arm_estimated_with_a_few_gcps():
    """X_GNSS = X0 + R·a (seed 964-1038).  For a vertical block the lever arm's z is only
    separable from the datum with ground control (4 GCPs here); alternating flight directions
    separate x and y (weakly: σ of the horizontal components ~0.1-0.3 m with 5 mm GNSS)."""
    lever = np.array([0.1, -0.2, 1.5])
    p, truth_eo, _ = aerial_block(seed=5, strips=4, n_gcp=4, gnss_sigma=0.005, lever=lever)
    r = bundle_adjust(p, BundleOptions(estimate_lever_arm=True))
    assert r.converged
    est, sd = np.array(r.lever_arm["dmc"]), np.array(r.lever_arm["dmc_std"])
    assert np.all(np.abs(est - lever) < 3 * sd), (est, sd)
    assert sd[2] < 0.15  # determined at all only thanks to the 4 GCPs (~0.1 m here)
    dX, _ = _eo_errors(p, truth_eo)
    sX = np.array([[r.images[i]["sX0"], r.images[i]["sY0"], r.images[i]["sZ0"]] for i in truth_eo])
    assert np.all(np.abs(dX) < 4 * sX)  # the projection centres inherit the lever arm's weakness
    # without estimating it, the known lever arm can be given
    q, truth_eo, _ = aerial_block(seed=5, strips=4, n_gcp=4, gnss_sigma=0.005, lever=lever)
    r2 = bundle_adjust(q, BundleOptions(lever_arm={"dmc": lever}))
    assert np.sqrt(np.mean(_eo_errors(q, truth_eo)[0] ** 2)) < 0.02 and abs(r2.sigma0 - 1) < 0.1


def test_missing_datum_raises():
    p, _, _ = aerial_block(seed=6, n_gcp=0)
    with pytest.raises(DatumError):
        bundle_adjust(p, BundleOptions())


@pytest.mark.parametrize("field,value", [
    ("robust", "l1"), ("datum", "gps"), ("schur_mode", "dense"), ("self_calibrate", ("f", "k4")),
    ("self_calibrate", "f,k1"), ("self_calibrate", {"dmc": ("fx",)}), ("io_prior_sigma", {"f": 0.0}),
    ("io_prior_sigma", {"zz": 1.0}), ("image_sigma_px", 0.0), ("image_sigma_px", float("nan")),
    ("robust_scale", -1.0), ("w_critical", float("inf")), ("tol", -1e-3), ("function_tolerance", -1e-8),
    ("function_tolerance", float("nan")), ("function_tolerance", "1e-8"), ("max_iterations", 0),
    ("max_iterations", 10.0), ("max_removed", -1), ("dense_limit", -5), ("snoop", "yes"),
    ("fixed_image", 3), ("lever_arm", {"dmc": (0.0, 0.1)}), ("progress", 42)])
def test_bad_option_raises_input_error_naming_the_field(field, value):
    p, _, _ = aerial_block(seed=6, strips=1, per_strip=3, n_tie=20)
    before = copy.deepcopy(p.images)
    opt = BundleOptions(**{field: value})
    for call in (lambda: opt.validate(), lambda: bundle_adjust(p, opt), lambda: build_problem(p, opt)):
        with pytest.raises(InputError) as e:
            call()
        assert (e.value.file, e.value.line, e.value.field) == ("<options>", None, field)
        assert str(e.value).startswith(f"<options>: {field}: ")
    assert all(np.array_equal(p.images[i].X0, before[i].X0) for i in before)  # nothing was adjusted


def test_option_choices_are_enums_and_accept_plain_strings():
    opt = BundleOptions(robust="huber", datum="free", schur_mode="syrk").validate()
    assert opt.robust is RobustLoss.HUBER and opt.datum is Datum.FREE and opt.schur_mode is SchurMode.SYRK
    assert BundleOptions().validate() == BundleOptions(robust="none", datum="auto", schur_mode="auto")
    p, truth_eo, _ = aerial_block(seed=6, strips=2, per_strip=3, n_tie=40)
    r = bundle_adjust(p, BundleOptions())
    assert r.datum is Datum.CONTROL
    d = r.to_dict()
    assert type(d["datum"]) is str and d["datum"] == "control"
    # angles: radians in memory (as the project's ω φ κ), degrees as *_deg in the dict
    for iid, e in r.images.items():
        assert np.array_equal([e["omega"], e["phi"], e["kappa"]], p.images[iid].opk)
        j = d["images"][iid]
        for k in ("omega", "phi", "kappa", "somega", "sphi", "skappa"):
            assert j[k + "_deg"] == np.degrees(e[k]) and k not in j


def test_free_network_and_fixed_image_with_scale_bar():
    p, truth_eo, truth_pts = close_range(seed=2)
    q = copy.deepcopy(p)
    r = bundle_adjust(p, BundleOptions(datum="free"))
    assert r.converged and abs(r.sigma0 - 1) < 0.15
    # the shape is right: distances between points agree with the truth (scale bar gives scale)
    ids = sorted(truth_pts)[:30]
    est = np.array([[r.points[i][a] for a in "XYZ"] for i in ids])
    tru = np.array([truth_pts[i] for i in ids])
    d_est = np.linalg.norm(est[:, None] - est[None], axis=2)
    d_tru = np.linalg.norm(tru[:, None] - tru[None], axis=2)
    # scale from one 0.70 m scale bar (σ 0.1 mm) plus its end points' ~0.2 mm precision:
    # ~4e-4 relative, i.e. ~0.8 mm over the 2 m object; bound 2.5 mm ≈ 3 σ
    assert np.abs(d_est - d_tru).max() < 2.5e-3
    assert all("sX" in r.points[i] for i in ids)
    # dependent relative orientation datum: fixed first image, scale from the scale bar too
    r2 = bundle_adjust(q, BundleOptions(datum="fixed_image", fixed_image="I00"))
    assert r2.converged
    assert np.allclose([r2.images["I00"][k] for k in ("X0", "Y0", "Z0")], p.images["I00"].X0, atol=0.2)
    assert abs(r2.sigma0 - r.sigma0) < 1e-3  # same minimum, another datum


def test_self_calibration_recovers_camera():
    kw = dict(k1=-0.1, k2=0.05, p1=2e-4, p2=-1e-4)
    p, truth_eo, _ = close_range(seed=4, n_img=14, n_pts=150, camera_kw=kw)
    true_cam = copy.deepcopy(p.cameras["nikon"])
    c = p.cameras["nikon"]
    p.cameras["nikon"] = Camera(c.id, c.width, c.height, 5050.0, 3010.0, 1990.0)  # wrong start, no distortion
    r = bundle_adjust(p, BundleOptions(datum="free", self_calibrate=("f", "cx", "cy", "k1", "k2", "p1", "p2")))
    cam = r.cameras["nikon"]
    for name in ("f", "cx", "cy", "k1", "k2", "p1", "p2"):
        assert abs(cam[name] - getattr(true_cam, name)) < 4 * cam["std"][name], name
    assert abs(r.sigma0 - 1) < 0.15


def test_data_snooping_finds_and_removes_a_blunder():
    p, _, _ = aerial_block(seed=7)
    from engine.adjustment.bundle.initial import initialize
    initialize(p)
    k = 100
    p.observations[k].uv = p.observations[k].uv + [6.0, -4.0]  # 14 σ blunder
    bad = (p.observations[k].image, p.observations[k].point)
    q = copy.deepcopy(p)
    r = bundle_adjust(p, BundleOptions(snoop=True))
    assert (r.blunders[0]["image"], r.blunders[0]["point"]) == bad
    # w ≈ √r_i · |blunder| / σ: a 12 σ error on a ray with redundancy number ~0.25-0.6
    assert abs(r.blunders[0]["w"]) > 5 and len(r.blunders) <= 3
    r2 = bundle_adjust(q, BundleOptions(snoop=True, remove_blunders=True))
    assert [(b["image"], b["point"]) for b in r2.removed] == [bad]
    assert not r2.blunders and abs(r2.sigma0 - 1) < 0.1


def test_robust_loss_downweights_blunders():
    p, truth_eo, _ = aerial_block(seed=8)
    from engine.adjustment.bundle.initial import initialize
    initialize(p)
    rng = np.random.default_rng(0)
    for k in rng.choice(len(p.observations), 15, replace=False):
        p.observations[k].uv = p.observations[k].uv + rng.normal(0, 20, 2)
    q = copy.deepcopy(p)
    bundle_adjust(p, BundleOptions())
    bundle_adjust(q, BundleOptions(robust="cauchy", robust_scale=2.0))
    e_ls = np.sqrt(np.mean(_eo_errors(p, truth_eo)[0] ** 2))
    e_rb = np.sqrt(np.mean(_eo_errors(q, truth_eo)[0] ** 2))
    assert e_rb < 0.5 * e_ls


def _rc30_project(rc30):
    y = yaml.safe_load(open(rc30 / "Block_62_63_6TP_TLE2020px.yml"))
    pix = 0.015  # mm, scan resolution
    f_mm = float(y["Project"]["FocLen"])
    p = Project()
    # the affine fiducial IO maps measured (column, −row) px to photo mm; the engine camera is an
    # ideal 15 µm-pixel frame with the principal point at its centre
    p.cameras["rc30"] = Camera("rc30", 15100, 15100, f_mm / pix, 7550.0, 7550.0, pixel_size_mm=pix)
    for ph in y["Image"]:
        p.images[ph] = Image(ph, "rc30")
    for gid, xyz in y["GCP"].items():
        p.points[str(gid)] = ObjectPoint(str(gid), np.array(xyz, float), np.zeros(3), "control")
    for ph, pts in y["Image"].items():
        K = np.array(y["IOP"][ph])
        for pid, px in pts.items():
            mm = (np.linalg.inv(K) @ [px[0], px[1], 1.0])[:2]
            p.observations.append(Observation(ph, str(pid), np.array([mm[0] / pix + 7550.0, 7550.0 - mm[1] / pix])))
    return p


PUBLISHED = {  # README_source_with_published_results.md
    "P62_15": {"X0": 3708.722, "Y0": 2100.745, "Z0": 2258.518, "omega": 2.195479, "phi": -0.432853, "kappa": -2.216337,
               "sX0": 0.168, "sY0": 0.123, "sZ0": 0.056, "somega": 11, "sphi": 17, "skappa": 3},
    "P63_15": {"X0": 4908.050, "Y0": 2089.880, "Z0": 2257.371, "omega": 2.401798, "phi": -0.309380, "kappa": -1.771856,
               "sX0": 0.134, "sY0": 0.119, "sZ0": 0.056, "somega": 10, "sphi": 13, "skappa": 4},
}
PUB_TIE = {"t1": (3881.978, 1486.193, 205.402, 0.034, 0.040, 0.096), "t2": (4199.243, 1737.684, 244.341, 0.028, 0.033, 0.093),
           "t3": (4442.128, 1628.684, 256.297, 0.030, 0.036, 0.096), "t4": (4273.924, 2111.275, 212.606, 0.028, 0.030, 0.095),
           "t5": (4129.187, 2192.282, 208.918, 0.029, 0.030, 0.095), "t6": (4083.634, 2591.685, 309.608, 0.031, 0.038, 0.092)}


def test_rc30_bundle_reproduces_published_solution(rc30):
    """Block_62_63_6TP_TLE2020px.yml: 2 photos, 6 fixed GCPs, 6 tie points.

    Same model (collinearity, affine fiducial IO, fixed GCPs, equal weights), so we compare to
    the printed digits: std devs to their last printed digit (mm, arc-seconds).  The
    coordinates agree to ≤ 3 mm / 0.3″: the published EO drifted by 2 mm between revisions
    of that README (3708.724 → 3708.722), i.e. their iteration stopped short of our tighter
    convergence; ours is the least-squares minimum (the residual cost is lower than with the
    published values, asserted below).
    """
    p = _rc30_project(rc30)
    from engine.adjustment.bundle.initial import initialize
    initialize(p)
    r = bundle_adjust(p, BundleOptions())
    assert r.redundancy == 2 * 24 - 12 - 18 and r.converged
    for ph, pub in PUBLISHED.items():
        d = r.images[ph]
        for k in ("X0", "Y0", "Z0"):
            assert abs(d[k] - pub[k]) < 3e-3, (ph, k, d[k])
            assert abs(d["s" + k] - pub["s" + k]) <= 0.001, (ph, k)
        for k in ("omega", "phi", "kappa"):  # radians in the result, degrees / arc-seconds published
            assert abs(np.degrees(d[k]) - pub[k]) < 1e-4, (ph, k, d[k])  # 0.36″
            assert abs(np.degrees(d["s" + k]) * 3600 - pub["s" + k]) <= 0.6, (ph, k, np.degrees(d["s" + k]) * 3600)
    for t, (X, Y, Z, sX, sY, sZ) in PUB_TIE.items():
        d = r.points[t]
        assert np.allclose([d["X"], d["Y"], d["Z"]], [X, Y, Z], atol=3e-3), t
        assert np.allclose([d["sX"], d["sY"], d["sZ"]], [sX, sY, sZ], atol=6e-4), t
    # residuals: the published table (mm) — 40401 on P62: vx −0.0034, vy +0.0021 (y up)
    row = next(x for x in r.residuals if x["image"] == "P62_15" and x["point"] == "40401")
    assert abs(row["vx"] * 0.015 - (-0.0034)) < 1e-4 and abs(-row["vy"] * 0.015 - 0.0021) < 1e-4
    # our minimum is below the cost of the published orientation
    q = _rc30_project(rc30)
    for ph, pub in PUBLISHED.items():
        q.images[ph].X0 = np.array([pub["X0"], pub["Y0"], pub["Z0"]])
        q.images[ph].opk = np.radians([pub["omega"], pub["phi"], pub["kappa"]])
    for t, v in PUB_TIE.items():
        q.points[t] = ObjectPoint(t, np.array(v[:3]), None, "tie")
    prob = build_problem(q, BundleOptions())
    cost_pub = 0.5 * np.sum(_bundle_reference.image_residuals(prob, need_jac=False)[0] ** 2)
    assert r.final_cost <= cost_pub


def test_xy_only_and_z_only_control_and_check_points():
    """Planimetric-only and height-only control (blank coordinates in points.csv) and check
    points that are never used in the adjustment but intersected and reported afterwards."""
    p, truth_eo, truth_pts = aerial_block(seed=9, n_gcp=10)
    gcps = [k for k in p.points if k.startswith("G")]
    for k in gcps[:4]:  # XY-only
        p.points[k].XYZ[2] = np.nan
        p.points[k].sigma = np.array([0.02, 0.02, np.inf])
    for k in gcps[4:7]:  # Z-only
        p.points[k].XYZ[:2] = np.nan
        p.points[k].sigma = np.array([np.inf, np.inf, 0.03])
    for k in gcps[7:]:  # check points
        p.points[k].role = "check"
    r = bundle_adjust(p, BundleOptions())
    assert r.converged and abs(r.sigma0 - 1) < 0.1
    d = r.to_dict()
    assert {c["point"] for c in d["check"]["residuals"]} == set(gcps[7:])
    assert all(k not in r.points for k in gcps[7:])  # not adjusted
    rm = d["check"]["rmse"]
    # GSD 0.1 m, σ 0.5 px, B/H 0.3: σZ of a 2-3-ray point ≈ 0.15 m, the height datum is 3
    # Z-only points: a few decimetres at most
    assert rm is not None and max(rm[:2]) < 0.15 and rm[2] < 0.6
    ctrl = {c["point"]: c for c in d["control"]["residuals"]}
    assert ctrl[gcps[0]]["vZ"] is None and ctrl[gcps[4]]["vX"] is None
    # XY-only control got a height from the adjustment close to the truth
    assert abs(r.points[gcps[0]]["Z"] - truth_pts[gcps[0]][2]) < 0.5


def test_initial_values_intersect_like_intersect_project():
    """initialize() intersects exactly the tie points without coordinates seen in ≥ 2 oriented
    images (not check points, not points seen once) and gets the coordinates of an independent
    intersect_project of the same rays to 1e-9 relative (strong distortion)."""
    from engine.adjustment.bundle.initial import initialize
    from engine.geometry.intersection import intersect_project

    p, _, _ = close_range(seed=4, n_img=12, camera_kw=dict(k1=-0.15, k2=0.06, k3=-0.01, p1=5e-4, p2=-3e-4))
    for o in p.observations:
        o.sigma = None
    ids = sorted(p.points)
    for k in ids[:40]:
        del p.points[k]  # tie points known only from their observations
    for k in ids[40:60]:
        p.points[k].XYZ = None
    p.points[ids[60]].role = "check"
    p.points[ids[60]].XYZ = None
    lone = p.observations[0].point
    p.observations = [o for o in p.observations if o.point != lone or o.image == p.observations[0].image]
    ref = intersect_project(copy.deepcopy(p), set(ids[:60]) - {lone})
    s = initialize(p)
    assert s["intersected"] == len(ref) and s["resected"] == [] and lone in s["undetermined_points"]
    assert p.points[ids[60]].XYZ is None and (lone not in p.points or p.points[lone].XYZ is None)
    for k, r in ref.items():
        np.testing.assert_allclose(p.points[k].XYZ, r.XYZ, rtol=1e-9, atol=0)


def test_check_points_undistorted_per_image_equal_per_observation():
    """The check points are intersected with one undistortion call per image (adjusted IO); the
    coordinates equal those from one call per observation to 1e-10 relative (strong distortion,
    self-calibration)."""
    from engine.geometry.intersection import intersect_batch

    p, _, _ = aerial_block(seed=9, n_gcp=10, camera_kw=dict(k1=-0.1, k2=0.04, p1=3e-4, p2=-2e-4))
    checks = [k for k in p.points if k.startswith("G")][6:]
    for k in checks:
        p.points[k].role = "check"
    d = bundle_adjust(p, BundleOptions(self_calibrate=("f", "cx", "cy", "k1", "k2", "p1", "p2"))).to_dict()
    got = {c["point"]: [c["X"], c["Y"], c["Z"]] for c in d["check"]["residuals"]}
    assert set(got) == set(checks)
    obs = [o for o in p.observations if o.point in checks]
    idx = np.array([checks.index(o.point) for o in obs])
    cam = p.cameras["dmc"]  # adjusted IO written back
    xy = np.array([cam.pixel_to_photo_corrected(o.uv[None])[0] for o in obs])
    R = np.array([p.images[o.image].R() for o in obs])
    C = np.array([p.images[o.image].X0 for o in obs])
    sig = np.array([o.sigma for o in obs], float)
    ref = intersect_batch(idx, xy, R, C, np.full(len(obs), cam.f), n_points=len(checks), sigma=sig)
    assert ref.ok.all()
    for i, k in enumerate(checks):
        np.testing.assert_allclose(got[k], ref.XYZ[i], rtol=1e-10, atol=0)


def test_ins_attitude_observations_and_io_prior():
    p, truth_eo, _ = aerial_block(seed=10, n_gcp=6)
    rng = np.random.default_rng(1)
    for iid, (X0, opk) in truth_eo.items():
        p.images[iid].opk = opk + rng.normal(0, np.radians(0.005), 3)
        p.images[iid].sigma_opk = np.full(3, np.radians(0.005))
    r = bundle_adjust(p, BundleOptions(self_calibrate=("f",), io_prior_sigma={"f": 2.0}))
    assert r.converged and abs(r.sigma0 - 1) < 0.1
    assert abs(r.cameras["dmc"]["f"] - 8000.0) < 3 * r.cameras["dmc"]["std"]["f"]
    assert r.cameras["dmc"]["std"]["f"] < 2.0  # the prior (σ 2 px) and the data both count
    _, dA = _eo_errors(p, truth_eo)
    assert np.degrees(dA).max() < 0.02


def test_gimbal_lock_orientation_is_handled():
    """φ = ±90° (camera axis along ±X): ω-φ-κ increments would be singular, the local
    rotation-vector update is not."""
    p, truth_eo, truth_pts = close_range(seed=3, n_img=8)
    from engine.geometry.rotation import matrix_from_opk as M
    # rotate the whole scene so that one camera looks along the X axis exactly (φ = 90°)
    iid = "I00"
    R0 = M(*truth_eo[iid][1])
    target = M(0.3, np.pi / 2, 0.2)
    T = target @ R0.T
    for k, (C, opk) in list(truth_eo.items()):
        truth_eo[k] = (T @ C, np.array(opk_from_matrix(T @ M(*opk))))
        p.images[k].X0 = T @ p.images[k].X0
        p.images[k].opk = np.array(opk_from_matrix(T @ p.images[k].R()))
    for k in truth_pts:
        truth_pts[k] = T @ truth_pts[k]
        p.points[k].XYZ = T @ p.points[k].XYZ
    r = bundle_adjust(p, BundleOptions(datum="free"))
    assert r.converged and abs(r.sigma0 - 1) < 0.15
    assert abs(abs(r.images[iid]["phi"]) - np.pi / 2) < np.radians(0.5)


def test_cli_adjust_json_keys(tmp_path, capsys):
    import json
    import shutil
    from engine.cli import main
    src = __import__("pathlib").Path(__file__).resolve().parents[1] / "blend_samples" / "tombstone_targets"
    shutil.copytree(src, tmp_path / "proj")
    js = tmp_path / "r.json"
    code = main(["adjust", str(tmp_path / "proj"), "--self-calibrate", "f,cx,cy,k1,k2", "--snoop",
                 "--json", str(js), "--out", str(tmp_path / "adjusted"), "--colmap", str(tmp_path / "colmap")])
    out = capsys.readouterr().out
    assert code == 0 and "sigma0" in out and "Check points" in out
    d = json.loads(js.read_text())
    for k in ("sigma0", "redundancy", "iterations", "converged", "images", "cameras", "points", "control",
              "check", "blunders"):
        assert k in d, k
    assert set(d["check"]) == {"residuals", "rmse"} and len(d["check"]["rmse"]) == 3
    e = d["images"]["IMG_0003"]  # angles in degrees as *_deg (docs/conventions.md)
    assert {"X0", "Y0", "Z0", "omega_deg", "phi_deg", "kappa_deg", "sX0", "somega_deg", "sphi_deg",
            "skappa_deg"} <= set(e) and not {"omega", "somega"} & set(e)
    assert d["datum"] == "control"
    assert (tmp_path / "adjusted" / "images.csv").exists()
    from engine.io.colmap_text import read_colmap_text
    m = read_colmap_text(tmp_path / "colmap")
    assert len(m.images) == 6
    assert main(["adjust", str(tmp_path / "proj"), "--self-calibrate", "f,zz"]) == 2


def test_camera_calibration_on_a_3d_target_field():
    """Calibration on a fixed 3D target field (all targets surveyed and fixed): f, cx, cy,
    k1..k3, p1, p2, b1, b2 from 10 convergent photos (some rolled by 90°) recover the truth
    within 4 σ, and σ0 ≈ 1."""
    kw = dict(k1=-0.12, k2=0.08, k3=-0.02, p1=3e-4, p2=-2e-4, b1=0.8, b2=-0.4)
    p, truth_eo, truth_pts = close_range(seed=11, n_img=10, n_pts=120, camera_kw=kw, scale_bar=False)
    true_cam = copy.deepcopy(p.cameras["nikon"])
    for k, X in truth_pts.items():
        p.points[k] = ObjectPoint(k, X.copy(), np.zeros(3), "control")
    c = true_cam
    p.cameras["nikon"] = Camera(c.id, c.width, c.height, 5100.0, 3000.0, 2000.0)
    names = ("f", "cx", "cy", "k1", "k2", "k3", "p1", "p2", "b1", "b2")
    r = bundle_adjust(p, BundleOptions(self_calibrate=names))
    assert r.converged and abs(r.sigma0 - 1) < 0.1
    cam = r.cameras["nikon"]
    for name in names:
        assert abs(cam[name] - getattr(true_cam, name)) < 4 * cam["std"][name], (name, cam[name], cam["std"][name])
    assert cam["std"]["f"] < 1.0 and cam["std"]["cx"] < 2.0  # sub-pixel IO from 0.3 px measurements
    assert "nikon" in r.io_correlation and len(r.io_correlation["nikon"]["matrix"]) == 10


def test_sparse_reduced_system_equals_dense():
    """The sparse (SuperLU) path for large blocks gives the dense path's solution."""
    p, _, _ = aerial_block(seed=12, strips=2, per_strip=4, n_tie=80)
    q = copy.deepcopy(p)
    r1 = bundle_adjust(p, BundleOptions(self_calibrate=("f",)))
    r2 = bundle_adjust(q, BundleOptions(self_calibrate=("f",), dense_limit=10))
    assert abs(r1.final_cost - r2.final_cost) < 1e-8 * r1.final_cost
    for iid in p.images:
        assert np.allclose(p.images[iid].X0, q.images[iid].X0, atol=1e-6)
    assert abs(r1.images["S0_00"]["sX0"] - r2.images["S0_00"]["sX0"]) < 1e-9


def test_lm_model_decrease_identity():
    """½‖r‖² − ½‖r + Jh‖² equals ½(−gᵀh + λhᵀDh) for the damped step (used for the gain ratio)."""
    p, _, _ = aerial_block(seed=13, strips=2, per_strip=3, n_tie=40)
    from engine.adjustment.bundle.initial import initialize
    initialize(p)
    opt = BundleOptions(self_calibrate=("f", "k1"))
    prob = build_problem(p, opt)
    N = _Normals(prob, opt)
    for lam in (0.0, 1e-4, 1e-1):
        dx, dy = N.solve(lam)
        assert np.isclose(_bundle_reference.predicted_decrease(N, dx, dy), N.predicted_decrease_lm(dx, dy, lam),
                          rtol=1e-8)


def test_gnss_observation_survives_write_back_and_readjustment(tmp_path):
    """After an adjustment X0 holds the adjusted centre and X0_gnss the GNSS observation; the
    project written and read back re-adjusts to the same solution (the GNSS positions are still
    the observations, not the adjusted centres)."""
    from engine.io.project_csv import read_project, write_project

    p, _, _ = aerial_block(seed=5, n_gcp=0, gnss_sigma=0.02)
    gnss = {k: np.array(im.X0, float) for k, im in p.images.items()}
    r1 = bundle_adjust(p, BundleOptions())
    for k, im in p.images.items():
        assert np.array_equal(im.X0_gnss, gnss[k])
        assert np.abs(im.X0 - gnss[k]).max() > 1e-5
    write_project(p, str(tmp_path / "adj"))
    q = read_project(str(tmp_path / "adj"))
    for k, im in q.images.items():
        assert np.abs(im.X0_gnss - gnss[k]).max() < 1e-9
    r2 = bundle_adjust(q, BundleOptions())
    assert abs(r2.sigma0 - r1.sigma0) < 1e-6
    for k in p.images:
        assert np.abs(q.images[k].X0 - p.images[k].X0).max() < 1e-5


def test_point_covariance_in_result():
    """Every adjusted point carries its full 3×3 covariance (symmetric, PSD, diag = s²)."""
    p, _, _ = aerial_block(seed=2)
    d = bundle_adjust(p, BundleOptions()).to_dict()
    n = 0
    for pt in d["points"].values():
        if "sX" not in pt:
            continue
        C = np.array(pt["cov"])
        assert C.shape == (3, 3) and np.allclose(C, C.T)
        assert np.allclose(np.sqrt(np.diag(C)), [pt["sX"], pt["sY"], pt["sZ"]], rtol=1e-9)
        assert np.linalg.eigvalsh(C).min() > 0
        n += 1
    assert n > 50


def test_undetermined_point_raises_parallel_rays_with_all_ids():
    """A tie point whose rays are parallel (here: measured twice in one photo) raises the named
    ParallelRaysError carrying every such id (SfM drops those tie points and adjusts again)."""
    from engine.errors import ParallelRaysError
    from engine.project import ObjectPoint, Observation

    p, _, _ = close_range(seed=4)
    iid = next(iter(p.images))
    known = next(o for o in p.observations if o.image == iid)
    for k in range(7):
        pid = f"dup{k}"
        p.points[pid] = ObjectPoint(pid, np.array(p.points[known.point].XYZ, float) + 0.01 * k, role="tie")
        p.observations += [Observation(iid, pid, known.uv + k), Observation(iid, pid, known.uv + k + 1e-3)]
    with pytest.raises(ParallelRaysError) as e:
        bundle_adjust(p, BundleOptions(datum="free"))
    assert sorted(e.value.point_ids) == [f"dup{k}" for k in range(7)]
    assert "…" in str(e.value)  # the message names the first five


def test_result_accessors_give_the_adjusted_values_of_the_stored_dict():
    """``BundleResult.from_dict`` of the JSON a front end stores, and the typed accessors the
    add-on draws with: exactly the dict's numbers (angles from ``*_deg`` back to radians)."""
    import json

    from engine.adjustment.bundle.result import BundleResult, point_covariance
    from engine.io.jsonio import dumps

    p, _, _ = aerial_block(seed=2, strips=2, per_strip=4, n_tie=60, n_gcp=6)
    first_gcp = next(pid for pid, pt in p.points.items() if pt.role == "control")
    p.points[first_gcp].sigma = None  # a fixed control point: no covariance
    r = bundle_adjust(p, BundleOptions(self_calibrate=("f",)))
    d = json.loads(dumps(r.to_dict(), strict=True))  # as the add-on stores it
    back = BundleResult.from_dict(d)
    assert back.datum == r.datum and back.sigma0 == r.sigma0 and back.redundancy == r.redundancy
    assert back.control == d["control"]["residuals"] and back.check_rmse == d["check"]["rmse"]
    assert back.residuals == d["residuals"] and back.final_cost == d["final_cost"]
    # in memory: the radians of the result; from the dict: radians of the *_deg values
    for res, deg in ((r, False), (back, True)):
        ori = res.image_orientations()
        assert list(ori) == list(d["images"])
        for iid, e in d["images"].items():
            R, X0 = ori[iid]
            opk = (np.radians([e["omega_deg"], e["phi_deg"], e["kappa_deg"]]) if deg
                   else [r.images[iid][k] for k in ("omega", "phi", "kappa")])
            assert np.array_equal(R, matrix_from_opk(*opk))
            assert np.array_equal(X0, [e["X0"], e["Y0"], e["Z0"]])
    for iid, e in d["images"].items():  # σ of the angles back in radians
        assert back.images[iid]["somega"] == np.radians(e["somega_deg"])
    pts = back.point_coordinates()
    assert list(pts) == list(d["points"]) and all(
        np.array_equal(pts[pid], [e["X"], e["Y"], e["Z"]]) for pid, e in d["points"].items())
    assert back.point_covariance(first_gcp) is None and point_covariance(d["points"][first_gcp]) is None
    n_cov = 0
    for pid, e in d["points"].items():
        if "cov" in e:
            assert np.array_equal(back.point_covariance(pid), np.array(e["cov"]))
            n_cov += 1
    assert n_cov == len(d["points"]) - 1
    assert np.array_equal(point_covariance({"sX": 0.002, "sY": 0.003, "sZ": 0.004}),
                          np.diag([0.002 ** 2, 0.003 ** 2, 0.004 ** 2]))
    assert point_covariance({"sX": 0.002, "sY": None, "sZ": 0.004}) is None
    assert back.point_covariance("no such point") is None
    cam = back.camera_of(p, "S0_00")
    assert cam.f == d["cameras"]["dmc"]["f"] != 8000.0 and cam.cx == d["cameras"]["dmc"]["cx"]
    # with a project: its own values for what the result does not hold, adjusted values first
    extra = copy.deepcopy(p)
    extra.images["NEW"] = Image("NEW", "dmc", "", np.array([1.0, 2.0, 3.0]), np.array([0.1, 0.2, 0.3]))
    extra.points["Q"] = ObjectPoint("Q", np.array([4.0, 5.0, 6.0]))
    extra.points["U"] = ObjectPoint("U")  # unknown: left out
    ori = back.image_orientations(extra)
    assert np.array_equal(ori["NEW"][0], matrix_from_opk(0.1, 0.2, 0.3)) and np.array_equal(ori["NEW"][1], [1, 2, 3])
    assert np.array_equal(ori["S0_00"][1], back.image_orientations()["S0_00"][1])
    pts = back.point_coordinates(extra)
    assert np.array_equal(pts["Q"], [4, 5, 6]) and "U" not in pts
    assert np.array_equal(pts[first_gcp], back.point_coordinates()[first_gcp])
    # the round trip: to_dict() again gives the stored dict (angles to 1e-12 relative)
    again = json.loads(dumps(back.to_dict(), strict=True))
    assert {k: v for k, v in again.items() if k != "images"} == {k: v for k, v in d.items() if k != "images"}
    for iid, e in d["images"].items():
        assert again["images"][iid] == pytest.approx(e, rel=1e-12)
    with pytest.raises(InputError, match="datum"):
        BundleResult.from_dict({**d, "datum": "nonsense"})


def test_function_tolerance():
    """``function_tolerance=None`` is the ``tol`` rule (identical iterations and cost); Ceres's
    1e-8 stops earlier on a synthetic aerial block (8 → 7 iterations) with σ0² (∝ the final
    cost) within 1e-6 relative."""
    runs = []
    for ft in (None, BundleOptions.tol, 1e-8):
        p, _, _ = aerial_block(seed=2, strips=2, per_strip=4, n_tie=60)
        runs.append(bundle_adjust(p, BundleOptions(function_tolerance=ft, compute_covariance=False)))
    ref, same, ceres = runs
    assert ref.iterations == same.iterations and ref.sigma0 == same.sigma0
    assert ceres.iterations < ref.iterations and ceres.reason == "relative cost change below tolerance"
    assert abs(ceres.sigma0 ** 2 - ref.sigma0 ** 2) <= 1e-6 * ref.sigma0 ** 2


@pytest.mark.slow
def test_function_tolerance_stops_ladybug_earlier(data_dir):
    """ladybug-49 (BAL): Ceres's rule 1e-8 stops earlier (59 iterations) than the default 1e-10
    rule (100, the maximum) and the final cost stays within 1e-6 relative (1e-7 measured)."""
    from engine.adjustment.bal_adjust import solve_bal
    from helpers import required_dir
    f = required_dir(data_dir / "bal_problems" / "ladybug") / "problem-49-7776-pre.txt"
    ref = solve_bal(f)
    ceres = solve_bal(f, function_tolerance=1e-8)
    assert ceres["converged"] and ceres["reason"] == "relative cost change below tolerance"
    assert ceres["iterations"] < ref["iterations"] - 10
    assert abs(ceres["final_cost"] - ref["final_cost"]) <= 1e-6 * ref["final_cost"]
