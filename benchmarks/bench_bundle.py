"""Benchmark of the bundle adjustment against pycolmap (COLMAP 4 / Ceres), one run, one thread.

Problems
--------
1. **BAL ladybug-49** (``problem-49-7776-pre.txt``): observations behind their camera are
   dropped first (``bal_points_in_front``; points then seen once would be dropped too) so
   both solvers see exactly the same problem.  Ours: ``engine.adjustment.bal_adjust.solve_bal`` on the
   filtered ``BALProblem``.  pycolmap: an in-memory ``pycolmap.Reconstruction`` with one
   ``RADIAL`` camera (``f, cx, cy, k1, k2``, ``cx = cy = 0``) per BAL camera.  The Snavely
   model is COLMAP's RADIAL model once the frames are flipped: ``P_col = diag(1, −1, −1)
   (R X + t)`` (COLMAP looks along +z with y down) and the image point ``(u, v) = (x, −y)``.
   COLMAP's reprojection cost uses the stored 2D coordinates as they are (no 0.5 px
   pixel-centre shift), so ``cx = cy = 0``; this is checked: the cost of the converted
   reconstruction through pycolmap's own camera model (``Camera.img_from_cam``) and Ceres'
   initial cost must equal ``bal_cost`` of the filtered problem to 1e-6 relative.
   Gauge: none on either side (``datum="none"`` / ``BundleAdjustmentGauge.UNSPECIFIED``),
   the way BAL problems are solved by Ceres' own BAL example.
2. **pycolmap.synthesize_dataset**: one SIMPLE_RADIAL camera, 50 images, 5000 points (every
   point seen in every image), ``synthesize_noise`` with 1 px image noise and perturbed
   poses and points (``pycolmap.set_random_seed`` makes it repeatable), initial ``f`` +1 %
   and ``k = 0``.  Converted to the engine with ``Reconstruction.write_text`` +
   ``engine.io.colmap_text.read_colmap_text``; ours is ``build_problem`` + ``solve``.
   Both refine ``f`` and ``k`` (COLMAP's default: focal length and extra parameters, not the
   principal point).  Run twice: with COLMAP's default global-BA gauge
   (``TWO_CAMS_FROM_WORLD``: pose of the first image and one translation component of the
   second fixed; ours: ``datum="fixed_image"`` with the same two images — the same 7 gauge
   freedoms removed, parameterised differently) and with no gauge on either side.
3. ``--scale`` (not with ``--quick``): synthetic nadir aerial blocks (default 20 strips × 50
   images, 300 000 points, 16 fixed GCPs as datum, IO fixed; 30 % side overlap and 60 %
   forward overlap — ~1.0 M observations — then 80 % — ~1.9 M), adjusted by our engine only,
   each in a fresh process; wall time per stage and peak RSS.  A time limit
   (``--time-limit``, default 20 min) and an address-space limit (``--mem-limit-gb``,
   default 12) turn a run that is too slow or too large into a report of where it was
   (Python traceback of the engine frames).

Ceres settings (both problems): Levenberg-Marquardt (COLMAP's default trust region
strategy), trivial (squared) loss, ``max_num_iterations`` as ours, ``function_tolerance =
gradient_tolerance = parameter_tolerance = tol`` (``--tol``, default 1e-10; ours:
``function_tolerance = tol``, Ceres's rule on the relative cost change, with our step rule at
its default 1e-7; ``--tol 1e-8`` is the comparison of issue 16),
``num_threads = 1``, COLMAP's automatic linear solver choice (DENSE_SCHUR up to 50 images).
Times: ours = ``build_problem`` + ``solve``; pycolmap = ``create_default_ceres_bundle_adjuster``
(builds the Ceres problem) + ``solve``.  Costs are ``½ Σ r²`` in px (BAL / Ceres convention).
Iterations: LM iterations including rejected steps on both sides (Ceres:
``num_successful_steps + num_unsuccessful_steps − 1``, its iteration 0 is the start).

Shared machines: ``--repeat N`` runs ours and Ceres alternately N times (each on a fresh copy of
the problem) and keeps the fastest run of each; the summary gives the wall-time ratio and the
process-time (cpu) ratio of those runs.  ``--stages`` also times our stages on the BAL problem
(process time per LM iteration: residuals, Jacobian, normal equations, reduced system, Schur
blocks, solve, state update, and the one-time problem/layout set-up).

Run: ``.venv/bin/python benchmarks/bench_bundle.py [--quick] [--scale] [--repeat N] [--stages]``.
"""
from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"  # before numpy is imported: one thread for both solvers

import argparse  # noqa: E402
import datetime  # noqa: E402
import faulthandler  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402
import scipy  # noqa: E402

from engine.adjustment.bal_adjust import solve_bal  # noqa: E402
from engine.adjustment.bundle import BundleOptions, build_problem, solve  # noqa: E402
from engine.errors import Cancelled  # noqa: E402
from engine.progress import peak_rss_mb, rss_mb  # noqa: E402
from engine.io.bal import BALProblem, bal_cost, bal_points_in_front, nominal_image_sizes, read_bal  # noqa: E402

BAL_FILE = "/work/shared/data/bal_problems/ladybug/problem-49-7776-pre.txt"
_FLIP = np.diag([1.0, -1.0, -1.0])  # BAL / engine photo frame ↔ COLMAP camera frame


# ====================================================================== helpers
def best(runs: list) -> dict:
    """The run with the least wall time, with ``cpu_min`` (least process time of all runs) and
    ``runs_s`` (all wall times): on a shared machine the minimum is the least disturbed run."""
    out = dict(min(runs, key=lambda r: r["seconds"]))
    out["cpu_min"] = min(r["cpu"] for r in runs)
    out["runs_s"] = [r["seconds"] for r in runs]
    return out


def rel(a: float, b: float) -> float:
    return (a - b) / abs(b) if b else float("nan")


def machine() -> str:
    cpu = platform.processor() or "?"
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{platform.system()} {platform.machine()}, {os.cpu_count()} cores ({cpu})"


def engine_version() -> str:
    """Git commit of the engine and whether engine/ has uncommitted changes."""
    import subprocess

    try:
        head = subprocess.run(["git", "-C", ROOT, "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", ROOT, "status", "--porcelain", "--", "engine"], capture_output=True,
                               text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return f"{head or 'unknown'}{' + uncommitted engine changes' if dirty else ''}"


# ====================================================================== pycolmap side
def ceres_options(pycolmap, max_iterations: int, tol: float):
    """BundleAdjustmentOptions: refine f and extra params, not the principal point; LM, L2, 1 thread."""
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = True
    opts.refine_extra_params = True
    opts.refine_principal_point = False
    opts.refine_points3D = True
    opts.refine_rig_from_world = True
    opts.print_summary = False
    c = opts.ceres
    assert c.loss_function_type.name == "TRIVIAL"
    so = c.solver_options
    assert so.trust_region_strategy_type.name == "LEVENBERG_MARQUARDT"
    so.num_threads = 1
    so.max_num_iterations = max_iterations
    so.function_tolerance = tol
    so.gradient_tolerance = tol
    so.parameter_tolerance = tol
    assert so.num_threads == 1 and so.function_tolerance == tol  # set in place, not on a copy
    return opts


def run_ceres(pycolmap, rec, max_iterations: int, tol: float, gauge: str) -> dict:
    """Global BA of all registered images of ``rec`` (updated in place) with pycolmap/Ceres."""
    opts = ceres_options(pycolmap, max_iterations, tol)
    cfg = pycolmap.BundleAdjustmentConfig()
    for iid in sorted(rec.reg_image_ids()):
        cfg.add_image(iid)
    cfg.fix_gauge(getattr(pycolmap.BundleAdjustmentGauge, gauge))
    t0, c0 = time.perf_counter(), time.process_time()
    ba = pycolmap.create_default_ceres_bundle_adjuster(opts, cfg, rec)
    t_setup = time.perf_counter() - t0
    summary = ba.solve()
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    cs = summary.ceres_summary
    return {"seconds": seconds, "cpu": cpu, "setup": t_setup, "initial_cost": cs.initial_cost,
            "final_cost": cs.final_cost,
            "iterations": cs.num_successful_steps + cs.num_unsuccessful_steps - 1,
            "rejected": cs.num_unsuccessful_steps, "message": cs.message,
            "termination": cs.termination_type.name, "linear_solver": cs.linear_solver_type_used.name,
            "threads": cs.num_threads_used, "ceres_total": cs.total_time_in_seconds,
            "solves": cs.num_linear_solves,
            "residuals": cs.num_residuals, "parameters": cs.num_effective_parameters_reduced}


def reconstruction_cost(rec) -> tuple[float, int]:
    """``½ Σ r²`` (px²) and the number of observations, via pycolmap's own camera model."""
    pts = rec.points3D
    total, n = 0.0, 0
    for img in rec.images.values():
        obs = [(p.xy, pts[p.point3D_id].xyz) for p in img.points2D if p.has_point3D()]
        if not obs:
            continue
        xy = np.array([o[0] for o in obs])
        X = np.array([o[1] for o in obs])
        uv = rec.cameras[img.camera_id].img_from_cam(img.cam_from_world() * X)
        total += 0.5 * float(np.sum((uv - xy) ** 2))
        n += len(obs)
    return total, n


def bal_to_reconstruction(pycolmap, bal: BALProblem):
    """pycolmap.Reconstruction of a BAL problem (RADIAL cameras, cx = cy = 0, y and z flipped).

    BAL camera ``c`` → camera, rig, frame and image ``c + 1``; its observations become the
    image's 2D points ``(x, −y)`` in BAL order; every point with ≥ 2 observations becomes a
    3D point (COLMAP requires tracks of length ≥ 2).
    """
    rec = pycolmap.Reconstruction()
    sizes = nominal_image_sizes(bal.cam_idx, bal.observations, bal.n_cameras)
    idx_in_cam = np.empty(bal.n_observations, dtype=np.int64)
    for c in range(bal.n_cameras):
        rx, ry, rz, tx, ty, tz, f, k1, k2 = bal.cameras[c].tolist()
        cam = pycolmap.Camera(model="RADIAL", width=int(sizes[c, 0]), height=int(sizes[c, 1]),
                              params=[f, 0.0, 0.0, k1, k2], camera_id=c + 1)
        rec.add_camera_with_trivial_rig(cam)
        sel = np.flatnonzero(bal.cam_idx == c)
        idx_in_cam[sel] = np.arange(len(sel))
        img = pycolmap.Image(name=f"bal{c}", keypoints=bal.observations[sel] * [1.0, -1.0],
                             camera_id=c + 1, image_id=c + 1)
        R = pycolmap.Rotation3d(np.array([rx, ry, rz])).matrix()  # Rodrigues, pycolmap's own
        cam_from_world = pycolmap.Rigid3d(pycolmap.Rotation3d(_FLIP @ R), _FLIP @ np.array([tx, ty, tz]))
        rec.add_image_with_trivial_frame(img, cam_from_world)
    order = np.argsort(bal.pt_idx, kind="stable")
    bounds = np.searchsorted(bal.pt_idx[order], np.arange(bal.n_points + 1))
    for j in range(bal.n_points):
        ks = order[bounds[j]:bounds[j + 1]]
        if len(ks) < 2:
            continue
        track = pycolmap.Track([pycolmap.TrackElement(int(bal.cam_idx[k]) + 1, int(idx_in_cam[k])) for k in ks])
        rec.add_point3D(bal.points[j], track)
    return rec


# ====================================================================== problem 1: BAL
def bench_bal(pycolmap, path: str, max_iterations: int, tol: float, repeat: int = 1) -> dict:
    bal = read_bal(path)
    front = bal_points_in_front(bal)
    n_seen = np.bincount(bal.pt_idx[front], minlength=bal.n_points)
    keep = front & (n_seen[bal.pt_idx] >= 2)
    prob = BALProblem(bal.cameras, bal.points, bal.cam_idx[keep], bal.pt_idx[keep], bal.observations[keep], bal.path)
    c_bal = bal_cost(prob)
    t = time.perf_counter()
    rec = bal_to_reconstruction(pycolmap, prob)
    t_conv = time.perf_counter() - t
    c_rec, n_rec = reconstruction_cost(rec)
    assert n_rec == prob.n_observations, (n_rec, prob.n_observations)
    if abs(rel(c_rec, c_bal)) > 1e-6:
        raise AssertionError(f"pycolmap reconstruction cost {c_rec!r} != bal_cost {c_bal!r}: conversion is wrong")
    print(f"\n[1] BAL {os.path.basename(path)}: {bal.n_cameras} cameras, {bal.n_points} points, "
          f"{bal.n_observations} observations; {int(np.sum(~front))} behind a camera and "
          f"{int(np.sum(front & ~keep))} of points then seen once dropped -> {prob.n_observations}")
    print(f"    conversion check: bal_cost {c_bal:.10g}, pycolmap model {c_rec:.10g} "
          f"(rel {rel(c_rec, c_bal):+.1e}); Reconstruction built in {t_conv:.2f} s")
    runs_o, runs_c = [], []
    for rep in range(repeat):  # alternating, each on a fresh copy of the problem
        if rep:
            rec = bal_to_reconstruction(pycolmap, prob)
        ours = solve_bal(prob, max_iterations=max_iterations, drop_behind=False, function_tolerance=tol)
        ours["cpu"] = ours["cpu_seconds"]
        runs_o.append(ours)
        runs_c.append(run_ceres(pycolmap, rec, max_iterations, tol, "UNSPECIFIED"))
    ours, cer = best(runs_o), best(runs_c)
    for name, c in (("ours", ours["initial_cost_adjusted"]), ("Ceres", cer["initial_cost"])):
        if abs(rel(c, c_bal)) > 1e-6:
            raise AssertionError(f"{name} initial cost {c!r} != bal_cost {c_bal!r}")
    c_after, _ = reconstruction_cost(rec)
    out = {"name": "BAL ladybug-49", "images": bal.n_cameras, "points": ours["points_adjusted"],
           "observations": prob.n_observations, "gauge": "none / UNSPECIFIED", "initial_cost": c_bal,
           "ours_s": ours["seconds"], "ours_cpu": ours["cpu_min"], "ours_cost": ours["final_cost"],
           "ours_it": ours["iterations"], "ours_reason": ours["reason"], "repeat": repeat,
           "ours_runs_s": ours["runs_s"],
           "ceres_s": cer["seconds"], "ceres_cpu": cer["cpu_min"], "ceres_cost": cer["final_cost"],
           "ceres_it": cer["iterations"], "ceres": cer, "ceres_cost_recomputed": c_after}
    report(out)
    return out


# ====================================================================== problem 2: synthetic
def make_synthetic(pycolmap, n_images: int, n_points: int, seed: int = 0):
    pycolmap.set_random_seed(seed)
    o = pycolmap.SyntheticDatasetOptions()
    o.num_rigs, o.num_cameras_per_rig, o.num_frames_per_rig = 1, 1, n_images
    o.num_points3D = n_points
    o.num_points2D_without_point3D = 0
    rec = pycolmap.synthesize_dataset(o)
    noise = pycolmap.SyntheticNoiseOptions()
    noise.point2D_stddev = 1.0  # px
    noise.point3D_stddev = 0.01  # scene ~2 units across, cameras ~5 units away
    noise.rig_from_world_translation_stddev = 0.01
    noise.rig_from_world_rotation_stddev = 0.2  # degrees
    pycolmap.synthesize_noise(noise, rec)
    for cam in rec.cameras.values():  # start the self-calibration away from the truth
        p = np.array(cam.params)
        p[0] *= 1.01
        p[3:] = 0.0
        cam.params = p
    return rec


def bench_synthetic(pycolmap, n_images: int, n_points: int, max_iterations: int, tol: float,
                    gauge: str, repeat: int = 1) -> dict:
    from engine.io.colmap_text import read_colmap_text

    runs_o, runs_c = [], []
    for rep in range(repeat):  # alternating, each on a fresh copy of the scene
        rec = make_synthetic(pycolmap, n_images, n_points)
        folder = tempfile.mkdtemp(prefix="bench_bundle_")
        try:
            rec.write_text(folder)
            prj = read_colmap_text(folder)
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        ids = sorted(rec.reg_image_ids())
        model = next(iter(rec.cameras.values())).model.name
        if gauge == "TWO_CAMS_FROM_WORLD":
            bo_gauge = dict(datum="fixed_image", fixed_image=rec.images[ids[0]].name,
                            scale_image=rec.images[ids[1]].name)
            label = "TWO_CAMS_FROM_WORLD / fixed_image"
        else:
            bo_gauge = dict(datum="none")
            label = "none / UNSPECIFIED"
        bo = BundleOptions(self_calibrate={cid: ("f", "k1") for cid in prj.cameras}, compute_covariance=False,
                           max_iterations=max_iterations, function_tolerance=tol, **bo_gauge)
        t0, c0 = time.perf_counter(), time.process_time()
        prob = build_problem(prj, bo)
        info, _ = solve(prob, bo)
        runs_o.append({"seconds": time.perf_counter() - t0, "cpu": time.process_time() - c0, "info": info,
                       "prob": prob})
        runs_c.append(run_ceres(pycolmap, rec, max_iterations, tol, gauge))
    bo_ = best(runs_o)
    info, prob, ours_s, ours_cpu = bo_["info"], bo_["prob"], bo_["seconds"], bo_["cpu_min"]
    cer = best(runs_c)
    if abs(rel(info.initial_cost, cer["initial_cost"])) > 1e-6:
        raise AssertionError(f"initial costs differ: ours {info.initial_cost!r}, Ceres {cer['initial_cost']!r}")
    c_after, n_obs = reconstruction_cost(rec)
    cam = next(iter(rec.cameras.values()))
    print(f"\n[2] pycolmap.synthesize_dataset: {len(ids)} images, {rec.num_points3D()} points, {n_obs} "
          f"observations, one {model} camera (f, k refined), gauge {label}")
    print(f"    adjusted IO: ours f {prob.io[0, 0]:.6f} k {prob.io[0, 3]:.8f}; "
          f"Ceres f {cam.params[0]:.6f} k {cam.params[3]:.8f}")
    out = {"name": f"synthetic {len(ids)}x{rec.num_points3D()}" + (" free" if gauge == "UNSPECIFIED" else ""),
           "images": len(ids), "points": rec.num_points3D(), "observations": n_obs, "gauge": label,
           "initial_cost": info.initial_cost, "ours_s": ours_s, "ours_cpu": ours_cpu,
           "ours_cost": info.final_cost, "ours_it": info.iterations, "ours_reason": info.reason,
           "ceres_s": cer["seconds"], "ceres_cpu": cer["cpu_min"], "ceres_cost": cer["final_cost"],
           "ceres_it": cer["iterations"], "ceres": cer, "ceres_cost_recomputed": c_after, "repeat": repeat,
           "ours_runs_s": bo_["runs_s"]}
    report(out)
    return out


def report(r: dict) -> None:
    c = r["ceres"]
    print(f"    initial cost {r['initial_cost']:.10g} (both)")
    print(f"    ours : {r['ours_s']:8.3f} s (cpu {r['ours_cpu']:.3f}), final cost {r['ours_cost']:.10g}, "
          f"{r['ours_it']} iterations ({r['ours_reason']})")
    print(f"    Ceres: {r['ceres_s']:8.3f} s (cpu {r['ceres_cpu']:.3f}; problem setup {c['setup']:.3f} s, "
          f"Ceres total {c['ceres_total']:.3f} s), final cost {r['ceres_cost']:.10g}, {r['ceres_it']} "
          f"iterations ({c['rejected']} rejected; {c['termination']}: {c['message']}); "
          f"{c['linear_solver']}, {c['threads']} thread(s)")
    print(f"    Ceres final cost recomputed from the reconstruction: {r['ceres_cost_recomputed']:.10g}")
    if r.get("repeat", 1) > 1:
        print(f"    best of {r['repeat']} alternating runs; wall times ours "
              f"{', '.join(f'{s:.3f}' for s in r['ours_runs_s'])} s, Ceres "
              f"{', '.join(f'{s:.3f}' for s in r['ceres']['runs_s'])} s")
    print(f"    ratio ours/pycolmap {r['ours_s'] / r['ceres_s']:.2f} (wall), {r['ours_cpu'] / r['ceres_cpu']:.2f} "
          f"(cpu); per iteration {r['ours_s'] / r['ours_it'] * 1e3:.1f} ms vs "
          f"{r['ceres_s'] / max(r['ceres']['solves'], 1) * 1e3:.1f} ms per Ceres linear solve; relative cost "
          f"difference (ours − Ceres)/Ceres {rel(r['ours_cost'], r['ceres_cost']):+.2e}")


# ====================================================================== problem 3: scale
def aerial_block(strips=20, per_strip=50, n_points=300_000, n_gcp=16, forward=0.6, side=0.3,
                 noise_px=0.5, seed=0):
    """A nadir strip block over undulating terrain (GSD 0.1 m, 800 m above ground).

    Camera 6000 × 4000 px, f = 8000 px (footprint 600 m × 400 m, long side along the strips);
    ``forward`` / ``side`` overlap; strips flown alternately in opposite directions.  EO
    approximations are the truth + N(0, 1 m) / N(0, 0.001 rad), tie-point approximations
    truth + N(0, 0.5 m); ``n_gcp`` fixed control points on a grid give the datum.
    Returns ``(project, stats)``.
    """
    from engine import Camera, Image, ObjectPoint, Observation, Project
    from engine.geometry.collinearity import project_with_depth
    from engine.geometry.rotation import matrix_from_opk

    rng = np.random.default_rng(seed)
    cam = Camera("uc", 6000, 4000, f=8000.0, cx=3000.5, cy=1999.5)
    H, Z0 = 800.0, 300.0
    gsd = H / cam.f
    foot_x, foot_y = cam.width * gsd, cam.height * gsd
    base, sep = (1 - forward) * foot_x, (1 - side) * foot_y
    x0, y0 = 468000.0, 5552000.0
    prj = Project()
    prj.cameras[cam.id] = cam
    eo = []
    for s in range(strips):
        for k in range(per_strip):
            X0 = np.array([x0 + k * base, y0 + s * sep, Z0 + H]) + rng.normal(0, [3, 3, 2])
            opk = rng.normal(0, np.radians(1.0), 3)
            if s % 2:
                opk[2] += np.pi
            eo.append((f"S{s:02d}_{k:03d}", X0, opk))
    xmin, xmax = x0 - foot_x / 2, x0 + (per_strip - 1) * base + foot_x / 2
    ymin, ymax = y0 - foot_y / 2, y0 + (strips - 1) * sep + foot_y / 2

    def terrain(XY):
        return Z0 + 20 * np.sin((XY[:, 0] - xmin) / 150) + 10 * np.cos((XY[:, 1] - ymin) / 90)

    gx = np.linspace(xmin + 0.1 * (xmax - xmin), xmax - 0.1 * (xmax - xmin), int(np.sqrt(n_gcp)))
    gy = np.linspace(ymin + 0.1 * (ymax - ymin), ymax - 0.1 * (ymax - ymin), int(np.ceil(n_gcp / len(gx))))
    G = np.array([(a, b) for a in gx for b in gy])[:n_gcp]
    XY = np.vstack([G, np.column_stack([rng.uniform(xmin, xmax, n_points), rng.uniform(ymin, ymax, n_points)])])
    pts = np.column_stack([XY, terrain(XY)])
    n = len(pts)
    pids = [f"G{j:02d}" for j in range(n_gcp)] + [f"T{j:06d}" for j in range(n_points)]
    order = np.argsort(pts[:, 0])
    xs = pts[order, 0]
    reach = 0.75 * np.hypot(foot_x, foot_y)
    oi, op, ouv = [], [], []
    for i, (iid, X0, opk) in enumerate(eo):
        lo, hi = np.searchsorted(xs, [X0[0] - reach, X0[0] + reach])
        cand = order[lo:hi]
        cand = cand[np.abs(pts[cand, 1] - X0[1]) < reach]
        R = matrix_from_opk(*opk)
        xy, dz = project_with_depth(pts[cand], R, X0, cam.f)
        uv = cam.photo_to_pixel_distorted(xy)
        ok = (dz < 0) & (uv[:, 0] > 10) & (uv[:, 0] < cam.width - 10) & (uv[:, 1] > 10) & (uv[:, 1] < cam.height - 10)
        oi.append(np.full(int(ok.sum()), i))
        op.append(cand[ok])
        ouv.append(uv[ok])
    oi, op, ouv = np.concatenate(oi), np.concatenate(op), np.vstack(ouv)
    ouv = ouv + rng.normal(0, noise_px, ouv.shape)
    seen = np.bincount(op, minlength=n)
    for iid, X0, opk in eo:
        prj.images[iid] = Image(iid, cam.id, f"{iid}.tif", X0 + rng.normal(0, 1.0, 3), opk + rng.normal(0, 0.001, 3))
    for j in range(n):
        if j < n_gcp:
            prj.points[pids[j]] = ObjectPoint(pids[j], pts[j].copy(), None, "control")  # fixed
        elif seen[j] >= 2:
            prj.points[pids[j]] = ObjectPoint(pids[j], pts[j] + rng.normal(0, 0.5, 3), None, "tie")
    m = seen[op] >= 2
    img_ids = [e[0] for e in eo]
    prj.observations = [Observation(img_ids[i], pids[p], uv) for i, p, uv in zip(oi[m].tolist(), op[m].tolist(), ouv[m])]
    stats = {"images": len(eo), "points": int(np.sum(seen >= 2)), "observations": int(m.sum()),
             "gcp_observations": int(np.sum(op[m] < n_gcp)), "rays_per_point": float(np.mean(seen[seen >= 2])),
             "block_km": ((xmax - xmin) / 1000, (ymax - ymin) / 1000)}
    return prj, stats


def bench_scale(args, forward: float) -> dict:
    out = {"name": f"aerial {forward:.0%}/{args.side:.0%}"}
    t = time.perf_counter()
    prj, st = aerial_block(args.strips, args.per_strip, args.points, forward=forward, side=args.side)
    out.update(st)
    out["generate_s"] = time.perf_counter() - t
    out["rss_after_generate_mb"] = rss_mb()
    print(f"\n[3] aerial block: {st['images']} images ({args.strips} strips × {args.per_strip}), "
          f"{st['points']} points seen ≥ 2×, {st['observations']} observations "
          f"({st['rays_per_point']:.2f} rays/point, {st['gcp_observations']} on 16 fixed GCPs), "
          f"{st['block_km'][0]:.1f} × {st['block_km'][1]:.1f} km, overlap {forward:.0%}/{args.side:.0%}; "
          f"generated in {out['generate_s']:.1f} s, RSS {out['rss_after_generate_mb']:.0f} MB", flush=True)
    t0 = time.perf_counter()
    log = []

    def progress(frac, msg):
        now = time.perf_counter() - t0
        log.append((now, msg))
        print(f"    {now:8.1f} s  {msg}  RSS {rss_mb():.0f} MB (peak {peak_rss_mb():.0f} MB)", flush=True)
        return now < args.time_limit

    bo = BundleOptions(datum="control", compute_covariance=False, max_iterations=args.scale_iterations,
                       tol=1e-10, progress=progress)
    if args.mem_limit_gb > 0:  # address space (≥ RSS): Python raises MemoryError where it is exceeded
        lim = int(args.mem_limit_gb * 2 ** 30)
        resource.setrlimit(resource.RLIMIT_AS, (lim, resource.getrlimit(resource.RLIMIT_AS)[1]))
    faulthandler.dump_traceback_later(args.time_limit + 60, exit=True)  # stuck inside one step
    stage = "build_problem"
    try:
        prob = build_problem(prj, bo)
        out["build_s"] = time.perf_counter() - t0
        out["reduced_unknowns"] = prob.n_red
        out["solver"] = "dense Cholesky" if prob.n_red <= bo.dense_limit else "scipy.sparse spsolve (SuperLU)"
        print(f"    build_problem {out['build_s']:.1f} s: {prob.n_red} reduced unknowns "
              f"({out['solver']}), {len(prob.point_ids)} points, RSS {rss_mb():.0f} MB", flush=True)
        stage = "solve"
        info, N = solve(prob, bo)
        out.update(ok=True, iterations=info.iterations, reason=info.reason, initial_cost=info.initial_cost,
                   final_cost=info.final_cost, sigma0_px=float(np.sqrt(2 * info.final_cost /
                                                                       max(2 * st["observations"] - prob.n_red - 3 * len(prob.point_ids), 1))))
    except (MemoryError, Cancelled) as exc:
        tb = traceback.extract_tb(exc.__traceback__)
        out.update(ok=False, failure=f"{type(exc).__name__} in {stage}",
                   where=[f"{os.path.relpath(fr.filename, ROOT)}:{fr.lineno} {fr.name}: {fr.line}"
                          for fr in tb if os.sep + "engine" + os.sep in fr.filename][-3:]
                   + [f"{os.path.basename(tb[-1].filename)}:{tb[-1].lineno} {tb[-1].name}"])
        print(f"    FAILED: {out['failure']}", flush=True)
        for w in out["where"]:
            print(f"      {w}")
    finally:
        faulthandler.cancel_dump_traceback_later()
    out["total_s"] = time.perf_counter() - t0
    out["peak_rss_mb"] = peak_rss_mb()
    if len(log) >= 2:
        out["s_per_iteration"] = (log[-1][0] - log[0][0]) / (len(log) - 1)
    if out.get("ok"):
        print(f"    solve: {out['iterations']} iterations ({out['reason']}), cost {out['initial_cost']:.6g} -> "
              f"{out['final_cost']:.6g} (σ0 {out['sigma0_px']:.3f} px, noise 0.5 px)")
    print(f"    build + solve {out['total_s']:.1f} s ({out.get('s_per_iteration', float('nan')):.1f} s per "
          f"iteration), peak RSS {out['peak_rss_mb']:.0f} MB (process, generator included)", flush=True)
    return out


def _lift_memory_limit():
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    resource.setrlimit(resource.RLIMIT_AS, (hard, hard))  # so that reporting back cannot fail


def _scale_child(args, forward, queue):
    try:
        out = bench_scale(args, forward)
        _lift_memory_limit()
        queue.put(out)
    except BaseException as exc:  # report anything else, e.g. an engine error
        _lift_memory_limit()
        queue.put({"name": f"aerial {forward:.0%}/{args.side:.0%}", "ok": False,
                   "failure": f"{type(exc).__name__}: {exc}", "total_s": float("nan"),
                   "peak_rss_mb": peak_rss_mb(), "where": traceback.format_exc().splitlines()[-6:]})
        raise


def run_scale(args, forward: float) -> dict:
    """One aerial block in a fresh child process: its own peak RSS, memory and time limits."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")  # not fork: the child must not inherit this process's heap
    q = ctx.Queue()
    proc = ctx.Process(target=_scale_child, args=(args, forward, q))
    proc.start()
    out = None
    while out is None:
        try:
            out = q.get(timeout=5)
        except Exception:  # queue.Empty
            if not proc.is_alive():
                break
    proc.join()
    if out is None:  # killed (OOM killer, faulthandler time-out): the child printed where it was
        out = {"name": f"aerial {forward:.0%}/{args.side:.0%}", "ok": False, "total_s": float("nan"),
               "failure": f"child process ended with exit code {proc.exitcode}", "peak_rss_mb": float("nan"),
               "images": args.strips * args.per_strip, "points": args.points, "observations": 0}
    return out


# ====================================================================== stages
def stage_profile(path: str, max_iterations: int) -> dict:
    """Process time of our stages on the BAL problem, per LM iteration (engine internals wrapped
    with timers; nested stages are subtracted from their callers)."""
    import engine.adjustment.bundle as B
    from engine.adjustment.bundle import layout, model, normals, problem, solver
    from engine.io.bal import bal_to_project

    bal = read_bal(path)
    front = bal_points_in_front(bal)
    prob_bal = BALProblem(bal.cameras, bal.points, bal.cam_idx[front], bal.pt_idx[front], bal.observations[front],
                          bal.path)
    project, _ = bal_to_project(prob_bal)
    acc = {}
    # (defining module, name): the timer replaces the name in every bundle module that binds it
    wrapped = [(problem, "build_problem"), (layout, "_layout"), (model, "_eval_residuals"),
               (model, "_eval_jacobian"), (normals._Normals, "__init__"), (normals._Normals, "_system"),
               (normals._Normals, "_schur"), (normals._Normals, "solve"), (solver, "_apply"), (solver, "_cost")]
    modules = (B, problem, layout, model, normals, solver)
    saved = []

    def wrap(obj, name):
        orig = getattr(obj, name)

        def timed(*a, **k):
            t0 = time.process_time()
            try:
                return orig(*a, **k)
            finally:
                acc[name] = acc.get(name, 0.0) + time.process_time() - t0
        for holder in ([obj] if isinstance(obj, type) else [m for m in modules if getattr(m, name, None) is orig]):
            saved.append((holder, name, orig))
            setattr(holder, name, timed)

    for obj, name in wrapped:
        wrap(obj, name)
    try:
        opt = BundleOptions(datum="none", self_calibrate={c: ("f", "k1", "k2") for c in project.cameras},
                            max_iterations=max_iterations, tol=1e-10, compute_covariance=False)
        t0 = time.process_time()
        prob = B.build_problem(project, opt)
        info, _ = solver.solve(prob, opt)
        total = time.process_time() - t0
    finally:
        for obj, name, orig in saved:
            setattr(obj, name, orig)
    g = acc.get
    it = max(info.iterations, 1)
    res_all = g("_eval_residuals", 0.0)  # once inside the first _Normals.__init__, then inside every _cost
    res_first = res_all / (it + 1)
    layout_s = g("_layout", 0.0)  # the first call builds the layout, later ones are cache look-ups
    stages = {
        "one-time: build_problem": g("build_problem", 0.0),
        "one-time: layout (index arrays, pairs, scatter targets)": layout_s,
        "residuals (model evaluation at the trial points)": res_all,
        "Jacobian": g("_eval_jacobian", 0.0),
        "normal equations N11, N22, gradients": g("__init__", 0.0) - g("_eval_jacobian", 0.0) - layout_s - res_first,
        "reduced system: point Cholesky, W̃, rhs": g("_system", 0.0) - g("_schur", 0.0),
        "Schur blocks S = N11 − W̃W̃ᵀ": g("_schur", 0.0),
        "solve: Cholesky of S + back-substitution": g("solve", 0.0) - g("_system", 0.0),
        "cost sums of the trial points": g("_cost", 0.0) - (res_all - res_first),
        "state update": g("_apply", 0.0),
    }
    print(f"\n    our stages on {os.path.basename(path)} ({info.iterations} iterations, process time, "
          f"total {total:.3f} s):")
    for k, v in stages.items():
        per = "" if k.startswith("one-time") else f"  {v / it * 1e3:7.2f} ms/iteration"
        print(f"      {k:<58} {v:7.3f} s{per}")
    other = total - sum(stages.values())
    print(f"      {'other (LM bookkeeping, timers)':<58} {other:7.3f} s  {other / it * 1e3:7.2f} ms/iteration")
    return stages


# ====================================================================== main
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="BAL with 10 iterations and a 20-image × 1000-point synthetic scene; no --scale")
    ap.add_argument("--scale", action="store_true", help="also run the large aerial block (ours only)")
    ap.add_argument("--scale-only", action="store_true", help="run only the large aerial block")
    ap.add_argument("--bal", default=BAL_FILE)
    ap.add_argument("--repeat", type=int, default=1,
                    help="run ours and Ceres alternately N times and keep the fastest run of each (shared machines)")
    ap.add_argument("--tol", type=float, default=1e-10,
                    help="Ceres's function, gradient and parameter tolerance and our function_tolerance")
    ap.add_argument("--stages", action="store_true", help="also time our stages per iteration on the BAL problem")
    ap.add_argument("--strips", type=int, default=20)
    ap.add_argument("--per-strip", type=int, default=50)
    ap.add_argument("--points", type=int, default=300_000)
    ap.add_argument("--forward", default="0.6,0.8",
                    help="forward overlap(s) of the --scale blocks, comma separated (0.6: ~1.0 M observations, "
                         "0.8: ~1.9 M)")
    ap.add_argument("--side", type=float, default=0.3)
    ap.add_argument("--scale-iterations", type=int, default=100)
    ap.add_argument("--time-limit", type=float, default=1200.0, help="seconds for the --scale solve")
    ap.add_argument("--mem-limit-gb", type=float, default=12.0, help="address-space limit for --scale (0 = none)")
    args = ap.parse_args(argv)

    import pycolmap

    print(f"machine: {machine()}; {datetime.date.today().isoformat()}; engine {engine_version()}")
    print(f"anchor: pycolmap {pycolmap.__version__} ({pycolmap.COLMAP_version}, {pycolmap.COLMAP_build}), "
          f"Ceres {pycolmap.__ceres_version__}; ours with numpy {np.__version__}, scipy {scipy.__version__}, "
          f"Python {platform.python_version()}; one thread (OMP/OPENBLAS/MKL_NUM_THREADS=1, Ceres num_threads=1)")
    rows, scale = [], []
    if not args.scale_only:
        it = 10 if args.quick else 100
        rep = args.repeat
        rows.append(bench_bal(pycolmap, args.bal, it, args.tol, rep))
        if args.stages:
            stage_profile(args.bal, it)
        n_img, n_pt = (20, 1000) if args.quick else (50, 5000)
        rows.append(bench_synthetic(pycolmap, n_img, n_pt, 100, args.tol, "TWO_CAMS_FROM_WORLD", rep))
        if not args.quick:
            rows.append(bench_synthetic(pycolmap, n_img, n_pt, 100, args.tol, "UNSPECIFIED", rep))
    if (args.scale and not args.quick) or args.scale_only:
        scale = [run_scale(args, float(fw)) for fw in args.forward.split(",")]

    print(f"\nsummary ({'best of %d alternating runs' % args.repeat if args.repeat > 1 else 'one run'}, one thread; "
          f"ratio = wall ours/Ceres, cpu = process-time ratio; cost = ½Σr² px²; it = LM iterations incl. "
          f"rejected steps)")
    if rows:
        hdr = (f"{'problem':<24} {'imgs':>5} {'points':>7} {'obs':>7} {'ours s':>8} {'Ceres s':>8} {'ratio':>6} "
               f"{'cpu':>5} {'ours cost':>16} {'Ceres cost':>16} {'rel diff':>9} {'it ours/Ceres':>13}")
        print(hdr)
        print("-" * len(hdr))
        for r in rows:
            print(f"{r['name']:<24} {r['images']:>5} {r['points']:>7} {r['observations']:>7} {r['ours_s']:>8.2f} "
                  f"{r['ceres_s']:>8.2f} {r['ours_s'] / r['ceres_s']:>6.2f} {r['ours_cpu'] / r['ceres_cpu']:>5.2f} "
                  f"{r['ours_cost']:>16.8f} "
                  f"{r['ceres_cost']:>16.8f} {rel(r['ours_cost'], r['ceres_cost']):>+9.1e} "
                  f"{str(r['ours_it']) + '/' + str(r['ceres_it']):>13}")
    for s in scale:
        status = (f"{s['iterations']} it, cost {s['final_cost']:.6g}" if s.get("ok")
                  else f"FAILED ({s['failure']})")
        print(f"{s['name']} (ours only): {s.get('images', '?')} images, {s.get('points', '?')} points, "
              f"{s.get('observations', '?')} obs; "
              f"build {s.get('build_s', float('nan')):.1f} s, build+solve {s['total_s']:.1f} s "
              f"({s.get('s_per_iteration', float('nan')):.1f} s/it), {status}; peak RSS {s['peak_rss_mb']:.0f} MB")
    return rows, scale


if __name__ == "__main__":
    main()
