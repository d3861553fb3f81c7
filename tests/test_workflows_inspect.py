"""engine.workflows.inspect: the geometry of the Inspect views (rays, residual vectors, error
ellipsoids, the coloured sparse cloud) against synthetic truth.

The block: a camera with radial distortion, three convergent photos of 8 points around a
survey-sized base (UTM-like coordinates), observations by the engine's projection (exact), and
a bundle result built by hand (``BundleResult.from_dict``) so that every number is known.
"""
from __future__ import annotations

import numpy as np
import pytest

from engine.adjustment.bundle.result import BundleResult
from engine.geometry.camera import Camera
from engine.geometry.collinearity import project_pixels
from engine.geometry.rotation import opk_from_matrix
from engine.project import Image, ObjectPoint, Observation, Project
from engine.synthetic import look_at
from engine.workflows.inspect import (ROLE_RGB, error_ellipsoids, image_residual_vectors, point_residual_vectors,
                                      ray_geometry, sparse_cloud, srgb_to_linear, unit_sphere)

BASE = np.array([468200.0, 5552300.0, 240.0])
CAM = Camera("cam", 1200, 900, 1100.0, 603.5, 447.25, k1=-0.08, k2=0.02)
IDEAL = Camera("ideal", 1000, 800, 1000.0, 497.5, 402.0)


def _block(seed=3, camera=CAM):
    rng = np.random.default_rng(seed)
    XYZ = BASE + rng.uniform([-4, -4, -1], [4, 4, 1], (8, 3))
    target = BASE
    p = Project(cameras={camera.id: camera})
    for n in range(3):
        ang = 2 * np.pi * n / 3
        X0 = BASE + np.array([9 * np.cos(ang), 9 * np.sin(ang), 12.0])
        R = look_at(X0, target)
        iid = f"I{n + 1}"
        p.images[iid] = Image(iid, camera.id, f"{iid}.jpg", X0=X0, opk=np.array(opk_from_matrix(R)))
        uv = project_pixels(camera, R, X0, XYZ)
        for k in range(len(XYZ)):
            p.observations.append(Observation(iid, f"P{k}", uv[k], np.array([0.5, 0.5])))
    for k, X in enumerate(XYZ):
        role = "control" if k < 3 else "check" if k < 5 else "tie"
        p.points[f"P{k}"] = ObjectPoint(f"P{k}", X.copy(), np.full(3, 0.01) if role == "control" else None, role)
    return p, XYZ


def _result(project, points=None, **rows):
    images = {}
    for iid, im in project.images.items():
        images[iid] = {"X0": im.X0[0], "Y0": im.X0[1], "Z0": im.X0[2],
                       "omega": im.opk[0], "phi": im.opk[1], "kappa": im.opk[2]}
    if points is None:
        points = {pid: {"X": p.XYZ[0], "Y": p.XYZ[1], "Z": p.XYZ[2], "role": p.role}
                  for pid, p in project.points.items() if p.XYZ is not None}
    return BundleResult.from_dict({"images": images, "points": points, **rows})


# ------------------------------------------------------------------------ rays
def test_rays_end_at_the_object_points_through_the_distorted_pixels():
    p, XYZ = _block()
    rays = ray_geometry(p)
    assert len(rays) == len(p.observations) == 24 and rays.n_cameras == 3
    V, E = rays.vertices, rays.edges
    centres = V[:3]
    for iid, im in p.images.items():  # every centre once
        assert np.min(np.linalg.norm(centres - im.X0, axis=1)) < 1e-9
    for k, o in enumerate(p.observations):  # the observation order; ends at the points (distortion removed)
        np.testing.assert_allclose(V[E[k, 0]], p.images[o.image].X0, atol=1e-9)
        np.testing.assert_allclose(V[E[k, 1]], XYZ[int(o.point[1:])], atol=1e-6)


def test_rays_extend_and_default_length():
    p, XYZ = _block()
    p.points["P7"].XYZ = None  # a tie point without coordinates
    p.images["I4"] = Image("I4", "cam", "I4.jpg")  # not oriented: its observation is left out
    p.observations.append(Observation("I4", "P0", np.array([10.0, 10.0])))
    rays = ray_geometry(p, extend=1.5)
    assert len(rays) == 24
    V, E = rays.vertices, rays.edges
    dist = []
    for k, o in enumerate(p.observations[:24]):
        X0 = p.images[o.image].X0
        L = np.linalg.norm(V[E[k, 1]] - X0)
        if o.point == "P7":
            unknown = L
        else:
            X = XYZ[int(o.point[1:])]
            np.testing.assert_allclose(V[E[k, 1]], X0 + 1.5 * (X - X0), atol=1e-6)
            dist.append(np.linalg.norm(X - X0))  # the distance along the ray = to the point (exact pixels)
    # unknown points: the median distance of the known ones (not extended)
    assert rays.default_length == pytest.approx(np.median(dist), abs=1e-6)
    assert unknown == pytest.approx(np.median(dist), abs=1e-6)
    assert ray_geometry(p, length=4.25).default_length == 4.25


def test_rays_of_the_adjusted_result_and_nothing_to_draw():
    p, XYZ = _block()
    moved = {pid: {"X": x + 1.0, "Y": y, "Z": z} for pid, (x, y, z) in zip(p.points, XYZ)}
    res = _result(p, points=moved)
    rays = ray_geometry(p, res)  # the ends at the adjusted points' depth along the measured rays
    o = p.observations[0]
    X0 = p.images[o.image].X0
    d = (rays.vertices[rays.edges[0, 1]] - X0)
    d /= np.linalg.norm(d)
    t = (XYZ[0] + [1.0, 0, 0] - X0) @ d
    np.testing.assert_allclose(rays.vertices[rays.edges[0, 1]], X0 + t * d, atol=1e-9)
    empty = Project(cameras={CAM.id: CAM}, images={"I": Image("I", "cam", "I.jpg")},
                    observations=[Observation("I", "P0", np.array([1.0, 2.0]))])
    none = ray_geometry(empty)
    assert len(none) == 0 and none.vertices.shape == (0, 3) and none.edges.shape == (0, 2)


# ------------------------------------------------------------------------ residual vectors
def test_image_residuals_lie_in_the_image_plane_and_scale():
    p, _ = _block(camera=IDEAL)
    rng = np.random.default_rng(7)
    rows = [{"image": o.image, "point": o.point, "vx": float(a), "vy": float(b)}
            for o, (a, b) in zip(p.observations, rng.normal(0, 0.4, (len(p.observations), 2)))]
    rows.append({"image": "I1", "point": "nope", "vx": 1.0, "vy": 1.0})  # no such observation: left out
    res = _result(p, residuals=rows)
    scale, dist = 40.0, 0.75
    vec = image_residual_vectors(p, res, scale=scale, plane_distance=dist)
    assert len(vec) == len(p.observations) and vec.unit == "px"
    obs = {(o.image, o.point): o for o in p.observations}
    for k, (key, row) in enumerate(zip(vec.keys, rows)):
        assert key == (row["image"], row["point"])
        im = p.images[key[0]]
        R, X0 = im.R(), im.X0
        foot, tip = vec.vertices[2 * k], vec.vertices[2 * k + 1]
        assert tuple(vec.edges[k]) == (2 * k, 2 * k + 1)
        assert (foot - X0) @ R[:, 2] == pytest.approx(-dist, abs=1e-9)  # on the plane dist in front
        assert (tip - X0) @ R[:, 2] == pytest.approx(-dist, abs=1e-9)
        # the foot is the measured pixel; the tip the pixel moved by scale · v (ideal camera)
        np.testing.assert_allclose(project_pixels(IDEAL, R, X0, foot[None])[0], obs[key].uv, atol=1e-6)
        np.testing.assert_allclose(project_pixels(IDEAL, R, X0, tip[None])[0],
                                   obs[key].uv + scale * np.array([row["vx"], row["vy"]]), atol=1e-6)
        assert vec.magnitude[k] == pytest.approx(np.hypot(row["vx"], row["vy"]), rel=1e-12)


def test_image_residual_plane_from_the_drawn_frame_width():
    p, _ = _block(camera=IDEAL)
    rows = [{"image": "I1", "point": "P0", "vx": 0.5, "vy": -0.25}, {"image": "I2", "point": "P0", "vx": 0, "vy": 0}]
    res = _result(p, residuals=rows)
    vec = image_residual_vectors(p, res, frame_width={"I1": 0.4})
    R1, X1 = p.images["I1"].R(), p.images["I1"].X0
    R2, X2 = p.images["I2"].R(), p.images["I2"].X0
    assert (vec.vertices[0] - X1) @ R1[:, 2] == pytest.approx(-0.4 * IDEAL.f / IDEAL.width, abs=1e-9)
    assert (vec.vertices[2] - X2) @ R2[:, 2] == pytest.approx(-1.0, abs=1e-9)  # no frame: 1 m
    none = image_residual_vectors(p, _result(p))
    assert len(none) == 0 and none.vertices.shape == (0, 3)


def test_point_residual_vectors():
    p, XYZ = _block()
    control = [{"point": "P0", "vX": 0.01, "vY": -0.02, "vZ": 0.005}, {"point": "P1", "vX": None, "vY": 0.0, "vZ": 0.03},
               {"point": "gone", "vX": 1.0, "vY": 1.0, "vZ": 1.0}]
    check = [{"point": "P3", "dX": 0.004, "dY": 0.003, "dZ": 0.0}]
    res = _result(p, control=control, check=check)
    vec = point_residual_vectors(p, res, scale=100.0)
    assert vec.keys == [("P0", "control"), ("P1", "control"), ("P3", "check")] and vec.unit == "m"
    want = np.array([[0.01, -0.02, 0.005], [0.0, 0.0, 0.03], [0.004, 0.003, 0.0]])
    feet = XYZ[[0, 1, 3]]
    np.testing.assert_allclose(vec.vertices[0::2], feet, atol=0)
    np.testing.assert_allclose(vec.vertices[1::2] - feet, 100.0 * want, atol=1e-9)
    np.testing.assert_allclose(vec.magnitude, np.linalg.norm(want, axis=1), rtol=1e-12)
    np.testing.assert_array_equal(vec.edges, [[0, 1], [2, 3], [4, 5]])


# ------------------------------------------------------------------------ ellipsoids
def test_unit_sphere_is_closed_with_outward_faces():
    for s, r in ((12, 6), (4, 3), (7, 5)):
        V, F = unit_sphere(s, r)
        assert V.shape == (2 + (r - 1) * s, 3) and F.shape == (2 * s * (r - 1), 3)
        np.testing.assert_allclose(np.linalg.norm(V, axis=1), 1.0, atol=1e-12)
        n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        assert np.all(np.einsum("ij,ij->i", n, V[F].mean(axis=1)) > 0)
        edges = np.sort(np.vstack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        uniq, count = np.unique(edges, axis=0, return_counts=True)
        assert np.all(count == 2)  # closed, every edge between two faces
        assert len(V) - len(uniq) + len(F) == 2  # Euler characteristic of a sphere


def test_error_ellipsoids_semi_axes_and_surface():
    rng = np.random.default_rng(5)
    points = {}
    covs = {}
    for k in range(4):
        A = rng.normal(0, 0.004, (3, 3))
        C = A @ A.T + np.diag([1e-6, 2e-6, 4e-6])
        covs[f"P{k}"] = C
        X = BASE + rng.uniform(-5, 5, 3)
        points[f"P{k}"] = {"X": X[0], "Y": X[1], "Z": X[2], "cov": C.tolist()}
    points["F"] = {"X": BASE[0], "Y": BASE[1], "Z": BASE[2], "fixed": True}
    res = BundleResult.from_dict({"points": points})
    ex, level = 200.0, 2.0
    ell = error_ellipsoids(res, sigma_level=level, exaggeration=ex, segments=10)
    assert ell.point_ids == ["P0", "P1", "P2", "P3"]
    nv = ell.vertices_per_ellipsoid
    assert nv == len(unit_sphere(10, 5)[0]) and ell.vertices.shape == (4 * nv, 3)
    for n, pid in enumerate(ell.point_ids):
        C = covs[pid]
        c = np.array([points[pid][k] for k in "XYZ"])
        w = np.linalg.eigvalsh(C)[::-1]
        np.testing.assert_allclose(ell.semi_axes[n], level * np.sqrt(w), rtol=1e-10)
        U = ell.axes[n]
        np.testing.assert_allclose(U.T @ U, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(U.T @ C @ U, np.diag(w), atol=1e-15)
        blk = ell.vertices[n * nv:(n + 1) * nv] - c
        q = np.einsum("ij,jk,ik->i", blk, np.linalg.inv((ex * level) ** 2 * C), blk)
        np.testing.assert_allclose(q, 1.0, atol=1e-9)  # every vertex on the ellipsoid
    F = ell.faces
    assert F.min() == 0 and F.max() == len(ell.vertices) - 1
    assert error_ellipsoids(BundleResult.from_dict({"points": {"F": points["F"]}})).point_ids == []


# ------------------------------------------------------------------------ sparse cloud
def test_sparse_cloud_colours_from_photos_else_by_role():
    p, XYZ = _block()
    p.points["P7"].XYZ = None
    res = _result(p, points={"P0": {"X": 1.0, "Y": 2.0, "Z": 3.0}, "N1": {"X": 4.0, "Y": 5.0, "Z": 6.0, "role": "tie"}})
    cloud = sparse_cloud(p, res, {"P1": np.array([10.0, 20.0, 30.0]), "N1": (1, 2, 3)})
    assert cloud.point_ids == ["P0", "P1", "P2", "P3", "P4", "P5", "P6", "N1"]
    np.testing.assert_allclose(cloud.xyz[0], [1.0, 2.0, 3.0])  # adjusted replaces given
    np.testing.assert_allclose(cloud.xyz[1], XYZ[1])
    np.testing.assert_allclose(cloud.rgb[0], ROLE_RGB["control"])
    np.testing.assert_allclose(cloud.rgb[1], [10, 20, 30])
    np.testing.assert_allclose(cloud.rgb[3], ROLE_RGB["check"])
    np.testing.assert_allclose(cloud.rgb[5], ROLE_RGB["tie"])
    np.testing.assert_allclose(cloud.rgb[7], [1, 2, 3])
    assert cloud.n_from_photos == 2 and cloud.roles[7] == "tie"
    own = sparse_cloud(p)
    assert own.point_ids == [f"P{k}" for k in range(7)] and own.n_from_photos == 0


def test_srgb_to_linear():
    c = np.array([0.0, 0.04045, 0.5, 1.0])
    np.testing.assert_allclose(srgb_to_linear(c), [0.0, 0.04045 / 12.92, ((0.555 / 1.055) ** 2.4), 1.0], rtol=1e-12)
    eps = 1e-9  # the two branches meet at the threshold
    assert abs(srgb_to_linear(0.04045 + eps) - srgb_to_linear(0.04045)) < 1e-8
    assert srgb_to_linear(np.zeros((2, 3))).shape == (2, 3)
