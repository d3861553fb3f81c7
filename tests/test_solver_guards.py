"""Issue 13 (R2): values the readers accept but float64 cannot solve end in a named
DegenerateGeometryError (exit 3) naming the camera parameter, image or point, never in
LinAlgError, ZeroDivisionError or NaN; engine.geometry.guards; the dubrovnik-1-1 BAL problem.

Every example is built from Python on a synthetic block (engine.synthetic.blocks.close_range:
a ring of 6 photos, 6000 × 4000 px, f = 5000 px, 10 control points with σ 1 mm, 3 check points,
tie points and a scale bar; fixed seed) with one value set as the issue found it.
"""
from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from engine.adjustment.bundle import BundleOptions, bundle_adjust
from engine.errors import (CriticalSurfaceError, DatumError, DegenerateGeometryError, IllConditionedError,
                           ParallelRaysError)
from engine.geometry import guards
from engine.geometry.intersection import intersect, intersect_batch, intersect_project
from engine.io.jsonio import dumps
from engine.orientation.dlt import dlt
from engine.orientation.resection import resect_image, resection
from engine.workflows.orient import OrientOptions, orient_project

from _guard_block import control_block

CAM = "nikon"  # the camera of close_range


BLOCK = control_block(seed=3, n_img=6, n_pts=40)


def _with_camera(**kw):
    p = copy.deepcopy(BLOCK)
    p.cameras[CAM] = dataclasses.replace(p.cameras[CAM], **kw)
    return p


# the camera values: (parameter, value)
CAMERA_VALUES = [("f", 1e-300), ("b2", 1e308), ("cy", 1e26)]


# ============================================================================ camera values
@pytest.mark.parametrize("name,value", CAMERA_VALUES)
@pytest.mark.parametrize("method", ["resection", "dlt", "bundle"])
def test_orient_project_names_the_camera_parameter(method, name, value):
    p = _with_camera(**{name: value})
    # resection and DLT of a chosen photo: its own error, not a skipped-photo warning
    opts = OrientOptions(images=("I00",)) if method != "bundle" else None
    with pytest.raises(IllConditionedError, match=f"camera {CAM}: {name} = "):
        orient_project(p, method, opts)


@pytest.mark.parametrize("name,value", CAMERA_VALUES)
def test_resect_image_and_intersection_name_the_camera_parameter(name, value):
    p = _with_camera(**{name: value})
    with pytest.raises(IllConditionedError, match=f"camera {CAM}: {name}"):
        resect_image(p, "I00")
    q = copy.deepcopy(BLOCK)
    for pid in list(q.points)[13:]:
        q.points.pop(pid)
    q.cameras[CAM] = p.cameras[CAM]
    with pytest.raises(IllConditionedError, match=f"camera {CAM}: {name}"):
        intersect_project(q)


def test_tiny_f_in_resection_from_python_is_named():
    p = copy.deepcopy(BLOCK)
    ids, uv, XYZ = p.image_points("I00", ("control",))
    xy = p.cameras[CAM].pixel_to_photo_corrected(uv)
    with pytest.raises(IllConditionedError, match="principal distance f = 1e-300"):
        resection(xy, XYZ, 1e-300, ids=ids)


# ============================================================================ image coordinates
def test_pixel_far_outside_the_photo_is_named():
    """A pixel 2.6 million rows below a 3000-row photo (the issue's example)."""
    p = _with_camera(height=3000, cy=1500.0)
    o = next(o for o in p.observations if o.image == "I02" and o.point == "P000")
    o.uv = np.array([o.uv[0], o.uv[1] + 2.6e6])
    msg = "image I02, point P000: pixel .* outside the 6000×3000 frame"
    with pytest.raises(IllConditionedError, match=msg):
        bundle_adjust(copy.deepcopy(p))
    with pytest.raises(IllConditionedError, match=msg):
        resect_image(p, "I02")
    with pytest.raises(IllConditionedError, match=msg):
        orient_project(copy.deepcopy(p), "resection", OrientOptions(images=("I02",)))


def test_non_finite_photo_coordinates_in_dlt_and_intersection_are_named():
    p = copy.deepcopy(BLOCK)
    ids, uv, XYZ = p.image_points("I00", ("control",))
    xy = p.cameras[CAM].pixel_to_photo_corrected(uv)
    xy[3, 1] = np.nan
    with pytest.raises(IllConditionedError, match=f"image point {ids[3]}"):
        dlt(xy, XYZ, ids=ids)
    R = np.stack([np.eye(3)] * 2)
    with pytest.raises(IllConditionedError, match="image B"):
        intersect([[1.0, 2.0], [np.inf, 0.0]], R, [[0, 0, 10.0], [1, 0, 10.0]], 100.0, images=["A", "B"])


# ============================================================================ σ
def test_control_sigma_5e_324_names_the_point():
    p = copy.deepcopy(BLOCK)
    p.points["P004"].sigma = np.array([0.001, 5e-324, 0.001])
    with pytest.raises(IllConditionedError, match="control point P004: σ = 4.94066e-324"):
        bundle_adjust(p)


def test_distance_sigma_1e_300_names_the_distance():
    p = copy.deepcopy(BLOCK)
    p.distances[0].sigma = 1e-300
    with pytest.raises(IllConditionedError, match="distance P000–P001: σ = 1e-300"):
        bundle_adjust(p)


def test_observation_sigma_1e_300_is_named_not_nan():
    """``pglab adjust --json`` wrote NaN coordinates for this one (exit 0)."""
    p = copy.deepcopy(BLOCK)
    o = p.observations[7]
    o.sigma = np.array([1e-300, 1e-300])
    with pytest.raises(IllConditionedError, match=f"observation image {o.image}, point {o.point}: σ = 1e-300"):
        bundle_adjust(p)
    ids, uv, XYZ = p.image_points("I00", ("control",))
    with pytest.raises(IllConditionedError, match=f"image point {ids[1]}: σ = 1e-300"):
        resection(p.cameras[CAM].pixel_to_photo_corrected(uv), XYZ, 5000.0, sigma=[1.0, 1e-300] + [1.0] * 8,
                  ids=ids)
    with pytest.raises(IllConditionedError, match="image B: σ"):
        intersect([[1.0, 2.0], [3.0, 0.0]], np.stack([np.eye(3)] * 2), [[0, 0, 10.0], [1, 0, 10.0]], 100.0,
                  sigma=[1.0, 1e-300], images=["A", "B"])


def test_sigma_guard_bounds():
    assert guards.check_sigma([[1e-12, 3.0]], "x").shape == (1, 2)  # the floor itself is accepted
    for bad in (1e-13, 0.0, -1.0, np.nan, np.inf):
        with pytest.raises(IllConditionedError, match="x row7"):
            guards.check_sigma([[1.0], [bad]], "x", ["row0", "row7"])
    assert guards.check_sigma([[0.0, np.inf]], "x", allow_zero=True, allow_inf=True).shape == (1, 2)


def test_intersect_batch_leaves_bad_rays_out_instead_of_nan():
    """σ 1e-300 and a zero principal distance: those points are not ok (a reason, NaN rows),
    the others are intersected; nothing raises."""
    rng = np.random.default_rng(4)
    X = rng.uniform(-1, 1, (3, 3))
    C = np.array([[0.0, -2.0, 10.0], [0.0, 2.0, 10.0]])
    idx, xy, X0, sig, f = [], [], [], [], []
    for p in range(3):
        for c in C:
            d = X[p] - c
            idx.append(p)
            xy.append([-1000.0 * d[0] / d[2], -1000.0 * d[1] / d[2]])
            X0.append(c)
            sig.append([1.0, 1.0])
            f.append(1000.0)
    sig[2] = [1e-300, 1e-300]  # point 1
    f[5] = 0.0  # point 2
    b = intersect_batch(idx, xy, np.stack([np.eye(3)] * 6), X0, np.array(f), n_points=3, sigma=sig)
    assert b.ok.tolist() == [True, False, False]
    assert b.reason[1] == b.reason[2] == "non-finite or out-of-range ray"
    np.testing.assert_allclose(b.XYZ[0], X[0], atol=1e-9)
    assert np.all(np.isnan(b.XYZ[1:]))


# ============================================================================ singular systems
def test_singular_bundle_names_parameters():
    """One control point and no scale bar: the datum lacks rotation and scale; the DatumError
    names the weakest parameters of the reduced normal matrix."""
    p = copy.deepcopy(BLOCK)
    p.distances = []
    for pid, pt in p.points.items():
        if pid != "P000" and pt.role == "control":
            pt.role, pt.sigma = "tie", None
    with pytest.raises(DatumError, match="numerically singular .*; weakest parameters: image I0"):
        bundle_adjust(p, BundleOptions(max_iterations=5))
    # the guard itself
    N = np.diag([1.0, 2.0, 0.0])
    with pytest.raises(IllConditionedError, match="parameters c are not determined"):
        guards.check_normal_matrix(N, ["a", "b", "c"], "test")
    N = np.array([[1.0, 1.0, 0.0], [1.0, 1.0 + 1e-15, 0.0], [0.0, 0.0, 1.0]])
    assert guards.weak_parameters(N, ["a", "b", "c"]) == ["a", "b"] or \
        guards.weak_parameters(N, ["a", "b", "c"]) == ["b", "a"]
    with pytest.raises(ParallelRaysError, match="weakest parameters: [ab], [ab]"):
        guards.check_normal_matrix(N, ["a", "b", "c"], "test", ParallelRaysError)


def test_resection_on_a_critical_configuration_names_the_image():
    """All control points on one line seen from I00: named, the photo in the message."""
    p = copy.deepcopy(BLOCK)
    for k in range(10):
        p.points[f"P{k:03d}"].XYZ = np.array([0.1 * k, 0.05 * k, 0.02 * k])
    with pytest.raises(DegenerateGeometryError, match="image I00: "):
        resect_image(p, "I00", use_initial=False)
    assert issubclass(CriticalSurfaceError, DegenerateGeometryError)


# ============================================================================ valid data unchanged
def test_valid_block_results_are_finite_and_strict_json():
    p = copy.deepcopy(BLOCK)
    res = bundle_adjust(p)
    assert guards.nonfinite_path(res) is None
    dumps(res.to_dict(), strict=True)
    assert res.converged and res.sigma0 == pytest.approx(0.8709, rel=1e-3)  # the value of this seed


def test_nonfinite_path_names_the_entry():
    assert guards.nonfinite_path({"a": [1.0, {"b": np.array([1.0, np.nan])}]}) == "a[1].b"
    assert guards.nonfinite_path({"a": [1.0, None, "x", 3]}) is None


# ============================================================================ BAL
@pytest.mark.data
def test_dubrovnik_1_1_solves_without_crash(data_dir):
    """One camera, one point seen once: the point is left out, nothing is adjusted, the final
    cost is 0 (it crashed in the Schur step: numpy's bincount of nothing is int64)."""
    from engine.adjustment.bal_adjust import solve_bal

    f = data_dir / "bal_problems" / "gtsam_subsets" / "dubrovnik-1-1-pre.txt"
    if not f.is_file():
        pytest.skip("dubrovnik-1-1-pre.txt not present")
    r = solve_bal(f)
    assert r["cameras"] == 1 and r["observations_adjusted"] == 0 and r["points_adjusted"] == 0
    assert r["final_cost"] == 0.0 and r["iterations"] == 0 and r["converged"]
    assert r["initial_cost"] == pytest.approx(63.316421, rel=1e-6)  # the unmodified file's ½Σr²


@pytest.mark.data
def test_ladybug_49_final_cost_unchanged(data_dir):
    """BAL ladybug-49 as in benchmarks/bench_bundle.py (points behind and then seen once
    dropped, 100 iterations, tol 1e-10): final cost 13308.407029929833 on this machine
    (docs/benchmarks.md: 13308.40702993), within 1e-9 relative; about 4 s."""
    from engine.adjustment.bal_adjust import solve_bal
    from engine.io.bal import BALProblem, bal_points_in_front, read_bal

    f = data_dir / "bal_problems" / "ladybug" / "problem-49-7776-pre.txt"
    if not f.is_file():
        pytest.skip("ladybug problem-49-7776-pre.txt not present")
    bal = read_bal(f)
    front = bal_points_in_front(bal)
    seen = np.bincount(bal.pt_idx[front], minlength=bal.n_points)
    keep = front & (seen[bal.pt_idx] >= 2)
    prob = BALProblem(bal.cameras, bal.points, bal.cam_idx[keep], bal.pt_idx[keep], bal.observations[keep], bal.path)
    r = solve_bal(prob, max_iterations=100, drop_behind=False, tol=1e-10)
    assert r["final_cost"] == pytest.approx(13308.407029929833, rel=1e-9)
