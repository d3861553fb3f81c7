"""Benchmark of the geometric core against OpenCV (the named anchor), one run, one thread.

* resection: ``engine.orientation.resection.resection`` (automatic initial values + rigorous LSQ with
  precision) vs ``cv2.solvePnP(..., SOLVEPNP_ITERATIVE)`` (LM, no precision) on the same
  200 images × 30 points (noise 0.3 px);
* intersection: ``engine.geometry.intersection.intersect`` (n-ray LSQ with covariance) vs
  ``cv2.triangulatePoints`` (linear two-view) on 2000 points seen in two images.

Prints times, the ratio ours / anchor and the accuracy of both against the truth.
Run: ``.venv/bin/python benchmarks/bench_core.py`` (or ``make bench``).
"""
from __future__ import annotations

import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from engine.geometry.collinearity import project  # noqa: E402
from engine.geometry.intersection import intersect, intersect_batch  # noqa: E402
from engine.orientation.resection import resection  # noqa: E402
from engine.geometry.rotation import matrix_from_opk  # noqa: E402


def cv_pose(R, X0):
    """OpenCV camera (y down, z forward) from world_from_photo R and centre X0."""
    F = np.diag([1.0, -1.0, -1.0])  # photo (y up, −z forward) → OpenCV camera frame
    Rcv = F @ R.T
    return Rcv, -Rcv @ X0


def bench_resection(cv2, n_img=200, n_pt=30, f=3000.0, seed=1):
    rng = np.random.default_rng(seed)
    K = np.array([[f, 0, 0], [0, f, 0], [0, 0, 1.0]])
    cases = []
    for _ in range(n_img):
        XYZ = rng.uniform(-10, 10, (n_pt, 3)) * [1, 1, 0.3]
        opk = rng.normal(0, 0.1, 3)
        X0 = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), 25.0])
        xy = project(XYZ, matrix_from_opk(*opk), X0, f) + rng.normal(0, 0.3, (n_pt, 2))
        cases.append((XYZ, xy, opk, X0))
    t = time.perf_counter()
    ours = [resection(xy, XYZ, f) for XYZ, xy, _, _ in cases]
    t_ours = time.perf_counter() - t
    t = time.perf_counter()
    cvres = []
    for XYZ, xy, _, _ in cases:
        uv = np.column_stack([xy[:, 0], -xy[:, 1]])  # photo → OpenCV image (y down), pp at 0
        ok, rvec, tvec = cv2.solvePnP(XYZ, uv, K, None, flags=cv2.SOLVEPNP_ITERATIVE)
        cvres.append((rvec, tvec))
    t_cv = time.perf_counter() - t
    e_ours = np.array([np.linalg.norm(r.X0 - c[3]) for r, c in zip(ours, cases)])
    e_cv = []
    for (rvec, tvec), c in zip(cvres, cases):
        Rcv, _ = cv2.Rodrigues(rvec)
        e_cv.append(np.linalg.norm(-Rcv.T @ tvec.ravel() - c[3]))
    print(f"resection     {n_img} images x {n_pt} pts: ours {t_ours:.3f} s, cv2.solvePnP {t_cv:.3f} s, "
          f"ratio ours/anchor {t_ours / t_cv:.2f}; median centre error ours {np.median(e_ours) * 1000:.1f} mm, "
          f"cv2 {np.median(e_cv) * 1000:.1f} mm; ours also returns std, σ0 and residuals")
    return t_ours / t_cv


def bench_intersection(cv2, n=2000, f=3000.0, seed=2):
    rng = np.random.default_rng(seed)
    R1, R2 = matrix_from_opk(0.02, -0.03, 0.01), matrix_from_opk(-0.01, 0.02, 0.03)
    C1, C2 = np.array([0.0, 0, 30]), np.array([12.0, 0.5, 30.2])
    P = rng.uniform(-8, 20, (n, 3)) * [1, 1, 0.2]
    x1 = project(P, R1, C1, f) + rng.normal(0, 0.3, (n, 2))
    x2 = project(P, R2, C2, f) + rng.normal(0, 0.3, (n, 2))
    t = time.perf_counter()
    single = np.array([intersect([a, b], [R1, R2], [C1, C2], f).XYZ for a, b in zip(x1, x2)])
    t_single = time.perf_counter() - t
    t = time.perf_counter()
    idx = np.repeat(np.arange(n), 2)
    xy = np.stack([x1, x2], axis=1).reshape(-1, 2)
    Rk = np.tile(np.stack([R1, R2]), (n, 1, 1))
    Ck = np.tile(np.stack([C1, C2]), (n, 1))
    ours = intersect_batch(idx, xy, Rk, Ck, f).XYZ
    t_ours = time.perf_counter() - t
    assert np.allclose(ours, single, atol=1e-6)
    K = np.array([[f, 0, 0], [0, f, 0], [0, 0, 1.0]])
    Ps = []
    for R, C in ((R1, C1), (R2, C2)):
        Rcv, tcv = cv_pose(R, C)
        Ps.append(K @ np.column_stack([Rcv, tcv]))
    t = time.perf_counter()
    Xh = cv2.triangulatePoints(Ps[0], Ps[1], np.column_stack([x1[:, 0], -x1[:, 1]]).T,
                               np.column_stack([x2[:, 0], -x2[:, 1]]).T)
    t_cv = time.perf_counter() - t
    Xcv = (Xh[:3] / Xh[3]).T
    e_o = np.sqrt(np.mean(np.sum((ours - P) ** 2, axis=1)))
    e_c = np.sqrt(np.mean(np.sum((Xcv - P) ** 2, axis=1)))
    print(f"intersection  {n} points x 2 rays: ours (batch) {t_ours:.3f} s [point by point {t_single:.2f} s], "
          f"cv2.triangulatePoints {t_cv:.4f} s, "
          f"ratio ours/anchor {t_ours / t_cv:.1f}; RMSE ours {e_o * 1000:.1f} mm, cv2 {e_c * 1000:.1f} mm; "
          "ours is rigorous LSQ with covariance per point, cv2 is linear and vectorised")
    return t_ours / t_cv


def main():
    import cv2

    cv2.setNumThreads(1)
    print(f"anchor: OpenCV {cv2.__version__}, numpy {np.__version__}")
    bench_resection(cv2)
    bench_intersection(cv2)


if __name__ == "__main__":
    main()
