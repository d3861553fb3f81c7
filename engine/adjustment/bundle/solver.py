"""Levenberg-Marquardt loop of the bundle adjustment and the state updates (:func:`solve`)."""
from __future__ import annotations

import time

import numpy as np

from ...errors import Cancelled, DatumError, DegenerateGeometryError, IllConditionedError
from ...geometry.guards import weak_parameters
from .layout import _layout
from .model import _eval_residuals, _extra_rows, _point_priors, _robust_weights
from .normals import _Normals
from .options import BundleOptions
from .problem import BundleProblem, param_names
from .result import SolveInfo

__all__ = ["solve"]


# ============================================================================ state updates
def _rotvec_matrices(v):
    """Rodrigues' formula for many rotation vectors (n, 3) → (n, 3, 3) (as matrix_from_rotvec)."""
    th = np.sqrt(np.sum(v * v, axis=1))
    K = np.zeros((len(v), 3, 3))
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 0] = -z, y, z
    K[:, 1, 2], K[:, 2, 0], K[:, 2, 1] = -x, -y, x
    small = th < 1e-8  # second-order series, exact to float precision
    ts = np.where(small, 1.0, th)
    a = np.where(small, 1.0, np.sin(ts) / ts)
    b = np.where(small, 0.5, (1 - np.cos(ts)) / ts ** 2)
    return np.eye(3) + a[:, None, None] * K + np.matmul(b[:, None, None] * K, K)


def _apply(prob: BundleProblem, dx, dy):
    """Apply a step to a copy of the state; returns the old state for rollback."""
    old = (prob.X0.copy(), prob.R.copy(), prob.io.copy(), prob.XYZ.copy(), prob.lever.copy())
    cols = prob.eo_col
    if len(dx) and len(cols):
        d = np.where(cols >= 0, dx[np.where(cols >= 0, cols, 0)], 0.0)
        prob.X0 += d[:, :3]
        rot = np.any(d[:, 3:] != 0, axis=1)
        if np.any(rot):
            prob.R[rot] = np.matmul(prob.R[rot], _rotvec_matrices(d[rot, 3:]))
    m = prob.io_col >= 0
    prob.io[m] += dx[prob.io_col[m]]
    m = prob.lever_col >= 0
    prob.lever[m] += dx[prob.lever_col[m]]
    m = prob.pt_col >= 0
    prob.XYZ[m] += dx[prob.pt_col[m]]
    prob.XYZ[prob.pt_elim] += dy[prob.pt_elim]
    return old


def _restore(prob, old):
    prob.X0, prob.R, prob.io, prob.XYZ, prob.lever = old


# ============================================================================ solver
def _cost(prob: BundleProblem, options: BundleOptions, _return_eval: bool = False):
    """Objective (½ Σ ρ) at the current state, without Jacobians; inf if a point is behind.
    With ``_return_eval`` also the residual evaluation (reused by the next linearisation)."""
    ev = _eval_residuals(prob, _layout(prob, options))
    r = ev.r
    if np.any(ev.cz >= 0) or not np.all(np.isfinite(r)):
        cost = np.inf
    else:
        _, rho = _robust_weights(r, options.robust, options.robust_scale)
        er = _extra_rows(prob)[0]
        pr, _ = _point_priors(prob)
        cost = float(np.sum(rho)) + 0.5 * float(np.sum(er ** 2)) + 0.5 * float(np.sum(pr ** 2))  # as _Normals.cost
    return (cost, ev) if _return_eval else cost


class _LazyNormals:
    """The linearisation at the final state, built on first attribute access (the LM loop does
    not need it after its last step; :func:`bundle_adjust`'s statistics do)."""

    def __init__(self, prob, options, ev, cost):
        self.__dict__.update(_args=(prob, options, ev), _N=None, cost=cost)

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        if self._N is None:
            prob, options, ev = self._args
            self.__dict__["_N"] = _Normals(prob, options, _ev=ev)
            self.__dict__["_args"] = None
        return getattr(self._N, name)


def _raise_singular(N, prob, lam):
    """The DatumError of a step that is not finite, naming the weakest parameters of the reduced
    system (or the points whose blocks are singular)."""
    names = ""
    try:
        S = N._system(lam)[0]
        S = S if isinstance(S, np.ndarray) else S.toarray()
        if S.size and S.shape[0] <= 4000:
            names = "; weakest parameters: " + ", ".join(weak_parameters(S, param_names(prob)))
    except (np.linalg.LinAlgError, DegenerateGeometryError):
        pass
    raise DatumError("the normal matrix is singular: the datum is insufficient or the geometry is degenerate"
                     + names)


def solve(prob: BundleProblem, options: BundleOptions) -> tuple[SolveInfo, _Normals]:
    """Levenberg-Marquardt on the bundle problem (state updated in place)."""
    options.validate()
    t0 = time.perf_counter()
    N = _Normals(prob, options)
    if N.behind:
        raise DegenerateGeometryError(f"{N.behind} image observation(s) have their point behind the camera "
                                      "(wrong initial values?)")
    initial = N.cost
    if not np.isfinite(initial):
        raise IllConditionedError(f"the initial cost is not finite ({initial}): observations, σ or approximate "
                                  "values out of range")
    if initial == 0.0:  # nothing to adjust (e.g. every point left out)
        return SolveInfo(0, True, "the initial cost is zero", initial, initial, time.perf_counter() - t0), N
    lam = 1e-4
    nu = 2.0
    converged, reason = False, "maximum iterations reached"
    it = 0
    G = prob.constraints
    ftol = options.tol if options.function_tolerance is None else options.function_tolerance
    for it in range(1, options.max_iterations + 1):
        if options.progress is not None:
            if options.progress(min(it / options.max_iterations, 1.0), f"iteration {it}, cost {N.cost:.6g}") is False:
                raise Cancelled("bundle adjustment cancelled")
        try:
            dx, dy = N.solve(lam, G)
        except np.linalg.LinAlgError:
            dx = dy = np.full(1, np.nan)
        if not (np.all(np.isfinite(dx)) and np.all(np.isfinite(dy))):
            _raise_singular(N, prob, lam)
        pred = N.predicted_decrease_lm(dx, dy, lam)
        old = _apply(prob, dx, dy)
        c_new, ev = _cost(prob, options, _return_eval=True)
        if c_new <= N.cost and pred > 0:
            rel = (N.cost - c_new) / max(N.cost, 1e-300)
            rho = (N.cost - c_new) / pred  # gain ratio (Nielsen's update of the damping)
            lam = max(lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), 1e-12)
            nu = 2.0
            step_small = np.max(np.abs(dx), initial=0.0) < options.tol * 1e3 and \
                np.max(np.abs(dy), initial=0.0) < options.tol * 1e3 * max(1.0, float(np.max(np.abs(prob.XYZ), initial=1.0)))
            if rel < ftol or step_small or it == options.max_iterations:
                N = _LazyNormals(prob, options, ev, c_new)  # the loop ends here
            else:
                N = _Normals(prob, options, _ev=ev)
            if rel < ftol or step_small:
                converged, reason = True, ("relative cost change below tolerance" if rel < ftol
                                           else "step below tolerance")
                break
        else:
            _restore(prob, old)
            lam *= nu
            nu *= 2.0
            if lam > 1e16:
                converged, reason = True, "no further decrease possible (damping limit)"
                break
    return SolveInfo(it, converged, reason, initial, N.cost, time.perf_counter() - t0), N
