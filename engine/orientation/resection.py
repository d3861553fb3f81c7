"""Space resection: exterior orientation of one image from control points.

Least-squares collinearity resection (seed lines 672-716: the collinearity equations
linearised by Taylor expansion, ``v = A·dx − l``, ``dx = (AᵀPA)⁻¹AᵀPl``, iterated), with the
precision of the six elements from ``σ0²·(AᵀPA)⁻¹``.

Initial values are found automatically when none are given:

* **DLT** (seed 621-671) for ≥ 6 non-coplanar control points;
* **homography decomposition** for ≥ 4 (nearly) coplanar points: the control is expressed in
  its best-fit plane, the plane-to-image homography is estimated and decomposed with the known
  principal distance into R and X0.

Every candidate is refined by the rigorous adjustment and the one with the smallest weighted
residual sum wins.  Photo coordinates are in the unit of ``f`` (px or mm).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..geometry.collinearity import collinearity_jacobian, project_with_depth
from ..errors import (ConvergenceError, CoplanarControlError, CriticalSurfaceError, DegenerateGeometryError,
                      TooFewPointsError)
from ..geometry import guards
from ..geometry.rotation import matrix_from_opk, opk_from_matrix, orthonormalize

__all__ = ["ResectionResult", "resection", "initial_exterior", "homography_exterior", "resect_image"]


@dataclass
class ResectionResult:
    """Result of a single-image resection.

    ``residuals`` are ``v = projected − measured`` in photo units (x right, y up).
    ``std`` is ``(σX0, σY0, σZ0, σω, σφ, σκ)`` (angles in radians), a posteriori
    (scaled by σ0) when there is redundancy, a priori otherwise.
    """

    X0: np.ndarray
    opk: np.ndarray
    std: np.ndarray
    cov: np.ndarray
    residuals: np.ndarray
    sigma0: float | None
    redundancy: int
    iterations: int
    converged: bool
    initial_method: str
    ids: list = field(default_factory=list)
    unit: str = "px"

    @property
    def R(self) -> np.ndarray:
        return matrix_from_opk(*self.opk)

    @property
    def rms(self) -> float:
        return float(np.sqrt(np.mean(np.sum(self.residuals ** 2, axis=1))))

    def to_dict(self) -> dict:
        deg = np.degrees
        return {
            "X0": [float(v) for v in self.X0],
            "omega_deg": float(deg(self.opk[0])), "phi_deg": float(deg(self.opk[1])),
            "kappa_deg": float(deg(self.opk[2])),
            "std": {"X0": float(self.std[0]), "Y0": float(self.std[1]), "Z0": float(self.std[2]),
                    "omega_deg": float(deg(self.std[3])), "phi_deg": float(deg(self.std[4])),
                    "kappa_deg": float(deg(self.std[5]))},
            "sigma0": self.sigma0, "redundancy": self.redundancy, "iterations": self.iterations,
            "converged": self.converged, "initial_method": self.initial_method, "rms": self.rms,
            "unit": self.unit,
            "residuals": [{"id": (self.ids[i] if i < len(self.ids) else str(i)),
                           "vx": float(v[0]), "vy": float(v[1])} for i, v in enumerate(self.residuals)],
        }


#: parameter names of the six exterior elements (messages)
EO_NAMES = ("X0", "Y0", "Z0", "ω", "φ", "κ")
#: largest ray slope |x' − x'0| / f of a photo coordinate (≈ 89.99994° off the axis)
MAX_RAY_SLOPE = 1e6


def _weights(sigma, n, ids=None):
    """Per-observation weights (2N,) from σ given as None, scalar, (N,) or (N, 2); σ checked
    by :func:`engine.geometry.guards.check_sigma` (finite, ≥ ``SIGMA_MIN``)."""
    if sigma is None:
        return np.ones(2 * n)
    s = np.asarray(sigma, dtype=float)
    if s.ndim == 0:
        s = np.full((n, 2), float(s))
    elif s.ndim == 1:
        s = np.column_stack([s, s])
    guards.check_sigma(s, "image point", ids)
    return (1.0 / s ** 2).reshape(-1)


def check_photo_inputs(xy, XYZ, f, x0, y0, ids=None):
    """Finite photo coordinates, principal distance and control, in the solvers' range: f > 0,
    ray slopes ``|x' − x'0| / f ≤ MAX_RAY_SLOPE``, ``|XYZ| ≤ MAX_COORD``
    (:class:`engine.errors.IllConditionedError` naming the value or point)."""
    guards.check_finite([f, x0, y0], "interior orientation (f, x0, y0)", ["(f, x0, y0)"])
    if not f > 0:
        raise guards.IllConditionedError(f"principal distance f = {f:g} must be positive")
    guards.check_finite(xy, "image point", ids)
    guards.check_coordinates(XYZ, "control point", ids)
    if len(xy):
        slope = np.abs(np.asarray(xy, float) - [x0, y0]).max() / f
        if not slope <= MAX_RAY_SLOPE:
            raise guards.IllConditionedError(
                f"principal distance f = {f:g} is too small for the photo coordinates (ray slope {slope:.3g} > "
                f"{MAX_RAY_SLOPE:g}): f is in another unit than the photo coordinates or wrong")


def homography_exterior(xy, XYZ, f, x0=0.0, y0=0.0) -> tuple[np.ndarray, np.ndarray]:
    """Initial exterior orientation from (nearly) coplanar control by homography decomposition.

    Returns ``(X0 (3,), R (3, 3))``.  Needs ≥ 4 points, no three collinear.
    """
    xy = np.asarray(xy, dtype=float)
    XYZ = np.asarray(XYZ, dtype=float)
    if len(xy) < 4:
        raise TooFewPointsError(f"homography initial values need ≥ 4 points, got {len(xy)}")
    c = XYZ.mean(axis=0)
    U, s, Vt = np.linalg.svd(XYZ - c)
    if s[1] < 1e-9 * s[0]:
        raise DegenerateGeometryError("control points are collinear: resection is undetermined")
    e1, e2 = Vt[0], Vt[1]
    n = np.cross(e1, e2)
    ab = np.column_stack([(XYZ - c) @ e1, (XYZ - c) @ e2])
    m = np.column_stack([(xy[:, 0] - x0) / f, (xy[:, 1] - y0) / f, -np.ones(len(xy))])
    # normalise the plane coordinates for conditioning
    sc = 1.0 / np.mean(np.linalg.norm(ab, axis=1))
    abn = ab * sc
    p = np.column_stack([abn, np.ones(len(abn))])
    A = np.zeros((2 * len(p), 9))  # m × (H p) = 0 → two independent rows per point
    A[0::2, 3:6] = -m[:, 2:3] * p
    A[0::2, 6:9] = m[:, 1:2] * p
    A[1::2, 0:3] = m[:, 2:3] * p
    A[1::2, 6:9] = -m[:, 0:1] * p
    if not np.all(np.isfinite(A)):
        raise DegenerateGeometryError("homography initial values: the plane coordinates of the control are "
                                      "out of range (coincident or denormal points)")
    _, sv, Vh = np.linalg.svd(A)
    H = Vh[-1].reshape(3, 3)
    # undo the plane-coordinate scaling: p_n = diag(sc, sc, 1) p
    H = H @ np.diag([sc, sc, 1.0])
    # sign: H p must point along +m (points in front of the camera)
    proj = (np.column_stack([ab, np.ones(len(ab))]) @ H.T)
    if np.sum(np.einsum("ij,ij->i", proj, m)) < 0:
        H = -H
    lam = np.sqrt(np.linalg.norm(H[:, 0]) * np.linalg.norm(H[:, 1]))
    if not lam > 0:
        raise DegenerateGeometryError("degenerate homography in resection initial values")
    r1, r2, t = H[:, 0] / lam, H[:, 1] / lam, H[:, 2] / lam
    Rt = orthonormalize(np.column_stack([r1, r2, np.cross(r1, r2)]))  # = Rᵀ [e1 e2 n]
    R = np.column_stack([e1, e2, n]) @ Rt.T
    R = orthonormalize(R)
    X0 = c - R @ t
    return X0, R


#: control flatter than this (s3/s1 of the centred coordinates) starts from the homography
FLAT_CONTROL_RATIO = 0.05


def initial_exterior(xy, XYZ, f, x0=0.0, y0=0.0):
    """Candidate initial orientations ``(method, X0, opk)``, best-suited first (a generator).

    3D control (≥ 6 points, flatness s3/s1 ≥ 0.05) starts from the linear DLT, flat control
    from the homography decomposition; the other method is the fall-back.  Candidates are
    computed lazily, so the fall-back costs nothing when the first start converges.
    """
    from .dlt import dlt  # local import: dlt is heavier and optional here

    xy = np.asarray(xy, float)
    XYZ = np.asarray(XYZ, float)
    n = len(xy)
    if n < 4:
        raise TooFewPointsError(
            f"resection without initial values needs ≥ 4 control points, got {n} "
            "(give approximate X0, ω, φ, κ for a 3-point resection)")
    s = np.linalg.svd(XYZ - XYZ.mean(axis=0), compute_uv=False)
    flat = s[2] / s[0] if s[0] > 0 else 0.0

    def from_dlt():
        d = dlt(xy - [x0, y0], XYZ, refine=False).decomposition
        return "dlt", d.X0, np.array(opk_from_matrix(d.R))

    def from_homography():
        X0, R = homography_exterior(xy, XYZ, f, x0, y0)
        return "homography", X0, np.array(opk_from_matrix(R))

    order = [from_dlt, from_homography] if (n >= 6 and flat >= FLAT_CONTROL_RATIO) else [from_homography]
    if n >= 6 and flat < FLAT_CONTROL_RATIO:
        order.append(from_dlt)
    found = False
    for make in order:
        try:
            cand = make()
        except (CoplanarControlError, DegenerateGeometryError):
            continue
        found = True
        yield cand
    if not found:
        raise DegenerateGeometryError("no initial exterior orientation could be found from the control")


def _adjust(xy, XYZ, f, x0, y0, w, X0, opk, max_iter, tol):
    """Gauss-Newton with Levenberg-Marquardt safeguarding on the six exterior elements."""
    x = np.concatenate([np.asarray(X0, float), np.asarray(opk, float)])
    lam = 0.0
    it = 0

    def cost(p):
        pr, dz = project_with_depth(XYZ, matrix_from_opk(*p[3:]), p[:3], f, x0, y0)
        r = (pr - xy).reshape(-1)
        return float(np.sum(w * r * r)), r, dz

    c0, r, _ = cost(x)
    converged = False
    for it in range(1, max_iter + 1):
        _, Je, _, _ = collinearity_jacobian(XYZ, x[3:], x[:3], f, x0, y0)
        A = Je.reshape(-1, 6)
        N = A.T @ (w[:, None] * A)
        g = A.T @ (w * r)
        if not (np.all(np.isfinite(N)) and np.all(np.isfinite(g))):
            raise guards.IllConditionedError("resection: the normal equations are not finite (parameters "
                                             + ", ".join(guards.weak_parameters(N, EO_NAMES)) + ")")
        while True:
            Nd = N + lam * np.diag(np.diag(N))
            try:
                dx = -np.linalg.solve(Nd, g)
            except np.linalg.LinAlgError:
                raise CriticalSurfaceError("resection normal matrix is singular (critical configuration); "
                                           "weakest parameters: " + ", ".join(guards.weak_parameters(N, EO_NAMES)))
            if not np.all(np.isfinite(dx)):
                raise guards.IllConditionedError("resection: the correction is not finite (parameters "
                                                 + ", ".join(guards.weak_parameters(N, EO_NAMES)) + ")")
            xn = x + dx
            c1, r1, _ = cost(xn)
            if np.isfinite(c1) and c1 <= c0 * (1 + 1e-12):
                x, r, c0 = xn, r1, c1
                lam = lam / 10 if lam > 1e-9 else 0.0
                break
            lam = 1e-4 if lam == 0 else lam * 10
            if lam > 1e12:
                break
        scale = max(1.0, float(np.linalg.norm(x[:3])))
        if np.linalg.norm(dx[:3]) < tol * scale and np.max(np.abs(dx[3:])) < tol:
            converged = True
            break
        if lam > 1e12:
            break
    return x, r, c0, it, converged


def resection(xy, XYZ, f, x0=0.0, y0=0.0, sigma=None, initial=None, ids=None,
              max_iter: int = 100, tol: float = 1e-10, unit: str = "px") -> ResectionResult:
    """Least-squares space resection (seed 672-716).

    Parameters
    ----------
    xy : (N, 2) photo coordinates (x right, y up), already corrected for distortion.
    XYZ : (N, 3) control coordinates.
    f, x0, y0 : interior orientation in the unit of ``xy``.
    sigma : None, scalar, (N,) or (N, 2) image σ (same unit); default 1.
    initial : optional ``(X0 (3,), opk (3,) radians)``; otherwise automatic (DLT / homography).

    Raises
    ------
    TooFewPointsError
        Fewer than 3 points (or fewer than 4 without initial values).
    DegenerateGeometryError
        Collinear control, a singular normal matrix (critical cylinder), points behind the camera.
    ConvergenceError
        The iteration did not converge.
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    XYZ = np.asarray(XYZ, dtype=float).reshape(-1, 3)
    n = len(xy)
    if n < 3:
        raise TooFewPointsError(f"resection needs at least 3 control points, got {n}")
    check_photo_inputs(xy, XYZ, f, x0, y0, ids)
    if initial is not None:
        guards.check_coordinates(np.asarray(initial[0], float).reshape(1, 3), "initial projection centre", ["X0"])
        guards.check_finite(np.asarray(initial[1], float).reshape(1, 3), "initial attitude", ["(ω, φ, κ)"])
    if n >= 3 and np.linalg.svd(XYZ - XYZ.mean(axis=0), compute_uv=False)[1] < 1e-9 * max(
            np.ptp(XYZ, axis=0).max(), 1e-300):
        raise DegenerateGeometryError("control points are collinear: resection is undetermined")
    w = _weights(sigma, n, ids)
    if initial is not None:
        cands = [("given", np.asarray(initial[0], float), np.asarray(initial[1], float))]
    else:
        cands = initial_exterior(xy, XYZ, f, x0, y0)
    # refine the candidates in order; stop at the first that converges with every point in
    # front of the camera (the later ones are fall-backs)
    best = None
    errors = []
    for method, X0i, opki in cands:
        try:
            sol = _adjust(xy, XYZ, f, x0, y0, w, X0i, opki, max_iter, tol)
        except DegenerateGeometryError as e:
            errors.append(str(e))
            continue
        x, r, c, it, conv = sol
        _, dz = project_with_depth(XYZ, matrix_from_opk(*x[3:]), x[:3], f, x0, y0)
        if np.any(dz >= 0):  # a solution with points behind the camera is not acceptable
            errors.append(f"{method}: control behind the camera")
            continue
        if best is None or (conv and not best[5]) or (conv == best[5] and c < best[3]):
            best = (method, x, r, c, it, conv)
        if conv:
            break
    if best is None:
        raise DegenerateGeometryError("resection failed: " + "; ".join(errors))
    method, x, r, c, it, conv = best
    if not conv:
        raise ConvergenceError(f"resection did not converge in {max_iter} iterations (start: {method})")
    _, Je, _, _ = collinearity_jacobian(XYZ, x[3:], x[:3], f, x0, y0)
    A = Je.reshape(-1, 6)
    N = A.T @ (w[:, None] * A)
    # critical configuration check (danger cylinder): relative conditioning of the scaled N
    guards.check_normal_matrix(N, EO_NAMES, "resection", guards.IllConditionedError, max_condition=np.inf)
    d = np.sqrt(np.diag(N))
    Ns = N / np.outer(d, d)
    ev = np.linalg.eigvalsh(Ns)
    if ev[0] < 1e-12 * ev[-1]:
        raise CriticalSurfaceError(
            "resection normal matrix is numerically singular: control and projection centre "
            "lie on or near a critical (danger) cylinder, or the control is too weak (weakest parameters: "
            + ", ".join(guards.weak_parameters(N, EO_NAMES)) + ")")
    Q = np.linalg.inv(N)
    red = 2 * n - 6
    sigma0 = float(np.sqrt(c / red)) if red > 0 else None
    cov = (sigma0 ** 2 if sigma0 is not None else 1.0) * Q
    guards.check_result("resection", X0=x[:3], opk=x[3:], cov=cov, residuals=r, sigma0=sigma0)
    return ResectionResult(x[:3].copy(), x[3:].copy(), np.sqrt(np.diag(cov)), cov, r.reshape(-1, 2),
                           sigma0, red, it, conv, method, list(ids) if ids is not None else [], unit)


def resect_image(project, image_id: str, roles=("control",), use_initial: bool = True) -> ResectionResult:
    """Resect one image of a :class:`engine.project.Project` from its control observations.

    Pixel measurements are converted to distortion-free photo coordinates in px through the
    image's camera; σ defaults to 1 px; the image's own approximate orientation (if any) is
    used as the start when ``use_initial``.
    """
    img = project.images[image_id]
    cam = guards.check_camera(project.cameras[img.camera])
    ids, uv, XYZ = project.image_points(image_id, roles)
    mask = np.all(np.isfinite(XYZ), axis=1)
    ids = [i for i, m in zip(ids, mask) if m]
    uv, XYZ = uv[mask], XYZ[mask]
    names = [f"image {image_id}, point {i}" for i in ids]
    guards.check_pixels(cam, uv, "observation", names)
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        xy = guards.check_finite(cam.pixel_to_photo_corrected(uv), "corrected photo coordinates of observation", names)
    sig = []
    for o in project.observations_of_image(image_id):
        if o.point in ids:
            sig.append(o.sigma if o.sigma is not None else [1.0, 1.0])
    sig = np.array(sig, dtype=float).reshape(-1, 2) if sig else None
    initial = (img.X0, img.opk) if (use_initial and img.oriented) else None
    try:
        return resection(xy, XYZ, cam.f, sigma=sig, initial=initial, ids=ids, unit="px")
    except DegenerateGeometryError as err:
        raise _named(err, f"image {image_id}") from err


def _named(err, where: str):
    """A copy of the DegenerateGeometryError ``err`` whose message starts with ``where``."""
    new = type(err)(f"{where}: {err}")
    new.__dict__.update(err.__dict__)
    return new
