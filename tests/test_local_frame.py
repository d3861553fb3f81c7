"""Local frames picked on the model (engine.geometry.local_frame) and a project in that frame
(engine.measurement.project_frame): synthetic truth, fixed seeds, tolerances stated per test."""
from __future__ import annotations

import numpy as np
import pytest

from engine.errors import CollinearPointsError, DegenerateGeometryError, InputError
from engine.geometry.local_frame import (
    from_matrix4, levelled_frame, local_frame, matrix4, similarity, similarity_scale, up_from_points,
)
from engine.geometry.collinearity import project_with_depth
from engine.geometry.rotation import matrix_from_opk
from engine.measurement.project_frame import (
    apply_scale_bar, has_scale, inverse_transform, mean_camera_up, rotate_covariance, scale_from_distance,
    scale_project, transform_project,
)
from engine.project import Distance, ObjectPoint
from engine.synthetic.blocks import close_range


def _random_world(seed):
    """A random world_from_local (R, t) and three picked points defined in the local frame."""
    rng = np.random.default_rng(seed)
    R = matrix_from_opk(*rng.uniform(-np.pi, np.pi, 3) * [1, 0.45, 1])
    t = rng.uniform(-1e3, 1e3, 3)
    return R, t, rng


def test_local_frame_maps_picked_points_to_axes():
    R, t, rng = _random_world(3)
    world = lambda x: t + R @ np.asarray(x, float)  # noqa: E731
    o, px, pp = world([0, 0, 0]), world([2.5, 0, 0]), world([0.7, 1.3, 0])
    T = local_frame(o, px, pp)
    assert T.m == 1.0
    np.testing.assert_allclose(T.apply(o), 0, atol=1e-9)
    np.testing.assert_allclose(T.apply(px), [2.5, 0, 0], atol=1e-9)
    np.testing.assert_allclose(T.apply(pp), [0.7, 1.3, 0], atol=1e-9)
    # right-handed rotation, and any point comes back in the local frame (1e-9 m)
    assert np.linalg.det(T.matrix) == pytest.approx(1.0, abs=1e-12)
    q = rng.normal(size=(10, 3))
    np.testing.assert_allclose(T.apply(t + q @ R.T), q, atol=1e-9)
    # 4×4 round trip and undo
    M = matrix4(T)
    np.testing.assert_allclose(np.linalg.inv(M) @ np.r_[T.apply(px), 1.0], np.r_[px, 1.0], atol=1e-9)
    T2 = from_matrix4(M)
    np.testing.assert_allclose(T2.apply(px), T.apply(px), atol=1e-9)
    np.testing.assert_allclose(T.inverse().apply(T.apply(q)), q, atol=1e-9)


def test_local_frame_plane_point_on_minus_y_side_flips_nothing():
    """The plane point defines +Y: a point with y < 0 in the wanted frame would flip it."""
    T = local_frame([0, 0, 0], [1, 0, 0], [5, -2, 0])
    np.testing.assert_allclose(T.apply([5, -2, 0]), [5, 2, 0], atol=1e-12)  # now on +Y, Z flipped
    assert np.linalg.det(T.matrix) == pytest.approx(1.0)


@pytest.mark.parametrize("pts", [
    ([0, 0, 0], [0, 0, 0], [0, 1, 0]),          # x_point = origin
    ([0, 0, 0], [1, 0, 0], [3, 0, 0]),          # collinear
    ([1, 1, 1], [2, 2, 2], [1, 1, 1]),          # plane point = origin
])
def test_local_frame_degenerate(pts):
    with pytest.raises(CollinearPointsError):
        local_frame(*pts)


def test_local_frame_bad_input():
    with pytest.raises(InputError):
        local_frame([0, 0], [1, 0, 0], [0, 1, 0])
    with pytest.raises(InputError):
        local_frame([0, 0, np.nan], [1, 0, 0], [0, 1, 0])


def test_levelled_frame_from_vertical_edge():
    R, t, rng = _random_world(5)
    world = lambda x: t + R @ np.asarray(x, float)  # noqa: E731
    up = up_from_points(world([3, 4, -1]), world([3, 4, 2.5]))
    np.testing.assert_allclose(up, R[:, 2], atol=1e-12)
    T = levelled_frame(up, world([0, 0, 0]), world([4, 0, 7]))  # x point above the axis: height ignored
    q = rng.normal(size=(5, 3))
    np.testing.assert_allclose(T.apply(t + q @ R.T), q, atol=1e-9)
    with pytest.raises(CollinearPointsError):
        levelled_frame(up, world([0, 0, 0]), world([0, 0, 3]))
    with pytest.raises(DegenerateGeometryError):
        levelled_frame([0, 0, 0], world([0, 0, 0]), world([1, 0, 0]))
    with pytest.raises(CollinearPointsError):
        up_from_points([1, 2, 3], [1, 2, 3])


def test_mean_camera_up_of_a_level_ring():
    """close_range: photos looking inwards with their x horizontal (R[:, 1] has +Z), some turned
    ±90° about their axis; take only the upright ones (κ offset 0) → up ≈ +Z within 30°."""
    p, truth_eo, _ = close_range(seed=1, n_img=10)
    for iid, (C, opk) in truth_eo.items():
        p.images[iid].X0, p.images[iid].opk = C.copy(), opk.copy()
    upright = [i for i, im in p.images.items() if im.R()[2, 1] > 0.5]
    assert len(upright) >= 2
    u = mean_camera_up(p, upright)
    assert np.linalg.norm(u) == pytest.approx(1.0)
    assert u[2] > np.cos(np.radians(30))
    with pytest.raises(DegenerateGeometryError):
        mean_camera_up(p, [])


def _oriented_block():
    p, truth_eo, truth_pts = close_range(seed=2, n_img=8, n_pts=30)
    for iid, (C, opk) in truth_eo.items():
        p.images[iid].X0, p.images[iid].opk = C.copy(), opk.copy()
    for pid, X in truth_pts.items():
        p.points[pid].XYZ = X.copy()
    return p


def test_transform_project_and_undo():
    p = _oriented_block()
    p.points["P005"].role, p.points["P005"].sigma = "control", np.array([0.01, 0.02, 0.03])
    p.images["I00"].sigma_X0 = np.array([0.1, 0.1, 0.2])
    T = similarity(matrix_from_opk(0.3, -0.2, 1.1), [10.0, -5.0, 2.0], 2.0)
    q = transform_project(p, T)
    assert q is not p and p.points["P000"].XYZ is not q.points["P000"].XYZ
    A = T.matrix / T.m
    for iid, im in p.images.items():
        np.testing.assert_allclose(q.images[iid].X0, T.apply(im.X0), atol=1e-12)
        np.testing.assert_allclose(q.images[iid].R(), A @ im.R(), atol=1e-12)
    for pid, pt in p.points.items():
        np.testing.assert_allclose(q.points[pid].XYZ, T.apply(pt.XYZ), atol=1e-12)
    # per-axis σ: exact variances of the new axes (× m)
    s = p.points["P005"].sigma
    np.testing.assert_allclose(q.points["P005"].sigma, 2.0 * np.sqrt((A ** 2) @ s ** 2), rtol=1e-12)
    np.testing.assert_allclose(np.diag(rotate_covariance(T, np.diag(s ** 2))), q.points["P005"].sigma ** 2, rtol=1e-12)
    assert q.distances[0].distance == pytest.approx(2.0 * p.distances[0].distance, rel=1e-14)
    assert q.distances[0].sigma == pytest.approx(2.0 * p.distances[0].sigma, rel=1e-14)
    # the image observations are kept and the reprojection is unchanged (1e-6 px)
    assert all(np.array_equal(a.uv, b.uv) for a, b in zip(q.observations, p.observations))
    cam = p.cameras["nikon"]
    X = np.array([pt.XYZ for pt in p.points.values()])
    for iid in ("I00", "I03"):
        a = project_with_depth(X, p.images[iid].R(), p.images[iid].X0, cam.f)[0]
        b = project_with_depth(T.apply(X), q.images[iid].R(), q.images[iid].X0, cam.f)[0]
        np.testing.assert_allclose(b, a, atol=1e-6)
    back = inverse_transform(q, T)
    for iid, im in p.images.items():
        np.testing.assert_allclose(back.images[iid].X0, im.X0, atol=1e-9)
        np.testing.assert_allclose(back.images[iid].R(), im.R(), atol=1e-12)
    # per-axis σ do not round-trip (the correlations are dropped) unless the axes only permute
    assert not np.allclose(back.points["P005"].sigma, s, rtol=1e-3)
    T90 = similarity(matrix_from_opk(0, 0, np.pi / 2), [1, 2, 3])
    np.testing.assert_allclose(transform_project(p, T90).points["P005"].sigma, s[[1, 0, 2]], rtol=1e-12)
    np.testing.assert_allclose(inverse_transform(transform_project(p, T90), T90).points["P005"].sigma, s, rtol=1e-12)
    assert back.fingerprint() != q.fingerprint()


def test_transform_keeps_xy_only_control_under_rotation_about_z():
    p = _oriented_block()
    p.points["P003"] = ObjectPoint("P003", np.array([1.0, 2.0, np.nan]), np.array([0.01, 0.01, np.inf]), "control")
    q = transform_project(p, similarity(matrix_from_opk(0, 0, 0.7), [1, 1, 1]))
    assert np.all(np.isfinite(q.points["P003"].XYZ[:2])) and np.isnan(q.points["P003"].XYZ[2])
    np.testing.assert_allclose(q.points["P003"].sigma[:2], 0.01, rtol=1e-12)
    assert np.isinf(q.points["P003"].sigma[2])
    q = transform_project(p, similarity(matrix_from_opk(0.2, 0, 0.7), [1, 1, 1]))  # tilt: Y and Z mix
    assert np.isnan(q.points["P003"].XYZ[1:]).all() and np.isinf(q.points["P003"].sigma[1:]).all()


def test_scale_from_distance_and_has_scale():
    p = _oriented_block()
    assert has_scale(p)  # the block's scale bar
    p.distances = []
    assert not has_scale(p)
    d0 = np.linalg.norm(p.points["P010"].XYZ - p.points["P011"].XYZ)
    T = scale_from_distance(p, "P010", "P011", 1.234)
    assert T.m == pytest.approx(1.234 / d0, rel=1e-14)
    q, T2 = apply_scale_bar(p, "P010", "P011", 1.234, 0.001)
    assert np.linalg.norm(q.points["P010"].XYZ - q.points["P011"].XYZ) == pytest.approx(1.234, rel=1e-12)
    assert has_scale(q) and not has_scale(p)
    assert q.distances[-1] == Distance("P010", "P011", 1.234, 0.001)
    # coordinates instead of ids; the fixed point of the scaling stays put
    c = np.array([1.0, 2.0, 3.0])
    T3 = scale_from_distance(None, [0, 0, 0], [0, 0, 2.0], 3.0, centre=c)
    np.testing.assert_allclose(T3.apply(c), c, atol=1e-12)
    assert T3.m == pytest.approx(1.5)
    r = scale_project(p, 3.0)
    np.testing.assert_allclose(r.images["I01"].X0, 3.0 * p.images["I01"].X0, rtol=1e-14)
    with pytest.raises(CollinearPointsError):
        scale_from_distance(p, "P010", "P010", 1.0)
    with pytest.raises(InputError):
        scale_from_distance(p, "P010", "nope", 1.0)
    with pytest.raises(InputError):
        scale_from_distance(p, "P010", "P011", -1.0)
    with pytest.raises(InputError):
        transform_project(p, similarity_scale(2.0).inverse().__class__(kind="affine12", X0=np.zeros(3),
                                                                       matrix=np.eye(3)))
    gcp = _oriented_block()
    gcp.distances = []
    gcp.points["P000"].role = "control"
    assert has_scale(gcp)


def test_scale_source_needs_what_fixes_a_scale():
    from engine.measurement.project_frame import scale_source
    from engine.project import ObjectPoint
    p = _oriented_block()
    p.distances = []
    assert scale_source(p) is None
    p.points["CTRL"] = ObjectPoint("CTRL", np.array([1.0, 2.0, 3.0]), np.full(3, 0.01), "control")
    assert scale_source(p) is None  # a control point measured in no photo fixes nothing
    p.points["P003"].role = "control"
    assert scale_source(p) == "control" and has_scale(p)
    p.points["P003"].role = "tie"
    for k, iid in enumerate(sorted(p.images)[:3]):
        p.images[iid].sigma_X0 = np.array([0.05, 0.05, 0.1])
        assert scale_source(p) == ("gnss" if k == 2 else None)  # three GNSS positions fix a scale
