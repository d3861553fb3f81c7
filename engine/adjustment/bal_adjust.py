"""Solve BAL problems ("Bundle Adjustment in the Large", Snavely camera model) with the engine.

The Snavely camera (rotation vector, translation, f, k1, k2; image origin at the centre, y up,
camera looking along −z) is the engine's camera model with per-camera ``f, k1, k2`` estimated
and the principal point fixed at the centre (engine.io.bal.bal_to_project documents the
mapping), so the engine's bundle adjustment (datum ``"none"``: BAL problems have no datum and
are solved as plain minimisation, as Ceres does) solves them directly.  Costs follow the BAL /
Ceres convention ``½ Σ ‖r‖²`` in pixels.
"""
from __future__ import annotations

import time

import numpy as np

from .bundle import BundleOptions, build_problem, solve

__all__ = ["solve_bal"]


def solve_bal(path_or_problem, max_iterations: int = BundleOptions.max_iterations, drop_behind: bool = True,
              tol: float = BundleOptions.tol, progress=None, return_problem: bool = False,
              function_tolerance: float | None = BundleOptions.function_tolerance) -> dict:
    """Solve a BAL file; returns a dict with initial/final cost (½Σr²), iterations, seconds
    (wall) and cpu_seconds (process time) of ``build_problem`` + ``solve``.

    ``drop_behind`` removes the observations whose point lies behind its camera in the
    initial BAL solution (the usual preprocessing, so that all solvers see the same problem).
    Points then seen in a single image are left out (they can always be fitted exactly, so
    they add nothing to the final cost).  ``tol`` and ``function_tolerance`` are the stopping
    rules of :class:`engine.adjustment.bundle.BundleOptions` (``function_tolerance=1e-8`` is
    Ceres's rule on the cost: |Δcost| / cost < 1e-8 after an accepted step).
    """
    from ..io.bal import read_bal, bal_points_in_front, bal_to_project, bal_cost, BALProblem

    t_read = time.perf_counter()
    bal = read_bal(path_or_problem) if not isinstance(path_or_problem, BALProblem) else path_or_problem
    K0 = bal.n_observations
    if drop_behind:
        m = bal_points_in_front(bal)
        bal = BALProblem(bal.cameras, bal.points, bal.cam_idx[m], bal.pt_idx[m], bal.observations[m], bal.path)
    initial_cost_all = bal_cost(bal)
    project, extras = bal_to_project(bal)
    read_s = time.perf_counter() - t_read
    opt = BundleOptions(datum="none", self_calibrate={c: ("f", "k1", "k2") for c in project.cameras},
                        max_iterations=max_iterations, tol=tol, function_tolerance=function_tolerance,
                        compute_covariance=False, progress=progress)
    t0, c0 = time.perf_counter(), time.process_time()
    prob = build_problem(project, opt)
    info, N = solve(prob, opt)
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    out = {"file": str(bal.path), "cameras": bal.n_cameras, "points": bal.n_points,
           "observations_in_file": int(K0), "observations": int(len(bal.observations)),
           "observations_adjusted": int(np.sum(prob.obs_active)), "points_adjusted": len(prob.point_ids),
           "initial_cost": float(initial_cost_all), "initial_cost_adjusted": float(info.initial_cost),
           "final_cost": float(info.final_cost), "iterations": info.iterations, "converged": info.converged,
           "reason": info.reason, "seconds": seconds, "cpu_seconds": cpu, "read_seconds": read_s}
    if return_problem:
        out["_problem"] = prob
    return out
