"""Where the time of ``pglab adjust`` goes on a large close-range network (issue 16, item 2).

A synthetic façade network, seeded: a wall of 220 m × 30 m with up to 3 m of relief, ~26 000
points on it, 350 convergent photos from 10 m (4 rows × 88 columns, yaw and pitch alternating
±15° / ±8°), one camera with strong distortion (k1, k2, k3, p1, p2), about 180 000 image
observations (σ 0.5 px).  The photos carry approximate EO (as from a previous run or GNSS/INS);
the tie points have no coordinates, so ``pglab adjust`` computes their initial values by
intersection.  Datum: 24 control points (σ 5 mm); self-calibration of f, cx, cy, k1, k2, k3, p1,
p2.

The project folder is written to a temporary directory, then ``pglab adjust FOLDER --out OUT
--self-calibrate …`` runs in this process (``engine.cli.app.main``) with timers around its
stages: read (``read_project``), initial values (``initialize``), solve (``build_problem`` +
``solve``), statistics (``_statistics``), write (``write_project``); the rest (report text,
options, result) is "other".  The figure of merit is total / solve (target ≤ 2).

One thread (``OMP/OPENBLAS/MKL_NUM_THREADS=1`` before numpy is imported).

Run: ``.venv/bin/python benchmarks/bench_adjust_split.py [--rows 4] [--cols 88] [--points 26000]``.
"""
from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"  # before numpy is imported: one thread, as the other benchmarks

import argparse  # noqa: E402
import contextlib  # noqa: E402
import io  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from engine.geometry.camera import Camera  # noqa: E402
from engine.geometry.collinearity import project_with_depth  # noqa: E402
from engine.geometry.rotation import matrix_from_opk, opk_from_matrix  # noqa: E402
from engine.project import Image, ObjectPoint, Observation, Project  # noqa: E402

SELF_CAL = "f,cx,cy,k1,k2,k3,p1,p2"


def facade_network(seed: int = 7, rows: int = 4, cols: int = 88, n_pts: int = 26000, n_gcp: int = 24,
                   noise_px: float = 0.5) -> Project:
    """The seeded façade network described in the module docstring (a :class:`Project`)."""
    rng = np.random.default_rng(seed)
    cam = Camera("cam", 6000, 4000, f=5000.0, cx=3010.0, cy=1990.0, k1=-0.12, k2=0.05, k3=-0.01,
                 p1=4e-4, p2=-3e-4)
    p = Project()
    p.cameras[cam.id] = cam
    L, H = 220.0, 30.0
    X = rng.uniform(0, L, n_pts)
    Z = rng.uniform(0, H, n_pts)
    Y = 1.5 + 1.0 * np.sin(X / 7.0) + 0.5 * np.cos(Z / 3.0) + rng.uniform(-0.5, 0.5, n_pts)
    pts = np.column_stack([X, Y, Z])
    names = [f"G{j:02d}" if j < n_gcp else f"T{j:05d}" for j in range(n_pts)]
    for j in range(n_gcp):
        p.points[names[j]] = ObjectPoint(names[j], pts[j] + rng.normal(0, 0.005, 3), np.full(3, 0.005),
                                         "control")
    up = np.array([0.0, 0.0, 1.0])
    for r in range(rows):
        for c in range(cols):
            iid = f"R{r}C{c:02d}"
            C = np.array([(c + 0.5) * L / cols, -10.0, 3.75 + r * 7.5]) + rng.normal(0, 0.1, 3)
            yaw = np.radians(15.0 if c % 2 else -15.0)
            pitch = np.radians(8.0 if r % 2 else -8.0)
            fwd = np.array([np.sin(yaw) * np.cos(pitch), np.cos(yaw) * np.cos(pitch), np.sin(pitch)])
            z = -fwd
            x = np.cross(up, z)
            x /= np.linalg.norm(x)
            R = np.column_stack([x, np.cross(z, x), z])
            opk = np.array(opk_from_matrix(R))
            p.images[iid] = Image(iid, cam.id, f"{iid}.jpg", C + rng.normal(0, 0.05, 3),
                                  opk + rng.normal(0, 0.005, 3))
            xy, dz = project_with_depth(pts, matrix_from_opk(*opk), C, cam.f)
            uv = cam.photo_to_pixel_distorted(xy)
            # inside the frame, and so before distortion too (the polynomial folds far rays back in)
            inside = ((dz < 0) & (np.abs(xy[:, 0]) < 0.55 * cam.width) & (np.abs(xy[:, 1]) < 0.55 * cam.height) & (uv[:, 0] > 20) & (uv[:, 0] < cam.width - 20) & (uv[:, 1] > 20)
                      & (uv[:, 1] < cam.height - 20))
            for j in np.where(inside)[0]:
                p.observations.append(Observation(iid, names[j], uv[j] + rng.normal(0, noise_px, 2),
                                                  np.array([noise_px, noise_px])))
    n_rays = {}
    for o in p.observations:
        n_rays[o.point] = n_rays.get(o.point, 0) + 1
    p.observations = [o for o in p.observations if n_rays[o.point] >= 2]  # tie points need 2 rays
    return p


class Timers:
    """Wall time accumulated per stage by wrapping module attributes (restored on exit)."""

    def __init__(self):
        self.t = {}
        self._saved = []

    def wrap(self, module, name: str, stage: str) -> None:
        fn = getattr(module, name)

        def timed(*a, **kw):
            t0 = time.perf_counter()
            try:
                return fn(*a, **kw)
            finally:
                self.t[stage] = self.t.get(stage, 0.0) + time.perf_counter() - t0
        self._saved.append((module, name, fn))
        setattr(module, name, timed)

    def restore(self) -> None:
        for module, name, fn in reversed(self._saved):
            setattr(module, name, fn)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=4)
    ap.add_argument("--cols", type=int, default=88)
    ap.add_argument("--points", type=int, default=26000)
    ap.add_argument("--seed", type=int, default=7)
    a = ap.parse_args()

    import engine.adjustment.bundle.adjust as adjust_mod
    import engine.adjustment.bundle.initial as initial_mod
    import engine.cli.app as app
    import engine.io.project_csv as pcsv

    t0 = time.perf_counter()
    p = facade_network(a.seed, a.rows, a.cols, a.points)
    n_obs = len(p.observations)
    n_pts = len({o.point for o in p.observations})
    print(f"network: {len(p.images)} images, {n_pts} points observed, {n_obs} observations "
          f"({n_obs / max(n_pts, 1):.1f} rays per point), generated in {time.perf_counter() - t0:.1f} s")
    with tempfile.TemporaryDirectory(prefix="bench_adjust_split_") as tmp:
        src, out = f"{tmp}/in", f"{tmp}/out"
        pcsv.write_project(p, src)
        del p
        tm = Timers()
        tm.wrap(pcsv, "read_project", "read")
        tm.wrap(pcsv, "write_project", "write")
        tm.wrap(initial_mod, "initialize", "initial values")
        tm.wrap(adjust_mod, "build_problem", "solve")
        tm.wrap(adjust_mod, "solve", "solve")
        tm.wrap(adjust_mod, "_statistics", "statistics")
        buf = io.StringIO()
        t0 = time.perf_counter()
        try:
            with contextlib.redirect_stdout(buf):
                rc = app.main(["adjust", src, "--out", out, "--self-calibrate", SELF_CAL])
        finally:
            total = time.perf_counter() - t0
            tm.restore()
    sigma0 = next((ln for ln in buf.getvalue().splitlines() if "sigma0" in ln.lower() or "σ0" in ln), "")
    print(f"pglab adjust exit code {rc}; {sigma0.strip()}")
    stages = ["read", "initial values", "solve", "statistics", "write"]
    other = total - sum(tm.t.get(s, 0.0) for s in stages)
    print(f"{'stage':<16}{'wall [s]':>10}{'share':>8}")
    for s in stages:
        v = tm.t.get(s, 0.0)
        print(f"{s:<16}{v:>10.2f}{v / total:>8.1%}")
    print(f"{'other':<16}{other:>10.2f}{other / total:>8.1%}")
    print(f"{'total':<16}{total:>10.2f}")
    solve_t = tm.t.get("solve", float("nan"))
    print(f"total / solve = {total / solve_t:.2f} (target ≤ 2)")


if __name__ == "__main__":
    main()
