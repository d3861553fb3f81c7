"""Image matching: normalised cross-correlation, least-squares matching, target centres.

Theory (seed = ``../shared/seed/000_c0d308b51b982b98.txt``)
----------------------------------------------------------
* **Normalised cross-correlation** (seed 1338-1360): the correlation coefficient
  ``r = cov(f_A, f_B) / (σ_A σ_B)`` of a ``(2n+1)×(2n+1)`` template and an equally large
  search window, evaluated at every integer position of a search area; independent of
  brightness and contrast, ``r = 1`` for a perfect match.
* **Subpixel peak** (seed 1370-1381): the discrete correlation surface around the maximum is
  replaced by ``r = a0 + a1 x + a2 y + a3 x y + a4 x² + a5 y²`` fitted by least squares to the
  3×3 neighbourhood; the maximum solves ``(a1, a2) + [[2a4, a3], [a3, 2a5]] (x, y) = 0``.
* **Least-squares matching** (seed 1386-1423): the search window is related to the template
  by a geometric transformation (here a shift or a 2D affinity) and a radiometric one
  (``gain · g + offset``); the linearised intensity differences, with the grey-value
  derivatives as coefficients, give observation equations that are solved by adjustment
  (Gauss-Newton, iterated).  The precision follows from ``σ0² · N⁻¹``.
* **Image pyramid** (seed 1203-1205) and **resampling** (seed 1225-1235: nearest neighbour,
  bilinear, bicubic) are used for the coarse-to-fine approximation and for the resampling of
  the search window.
* **Signalised targets** (seed 1385-1386): objects of known shape are located through the
  image function; here the centre of a circular target (ellipse fit to subpixel edge points)
  and the saddle point of a checkerboard corner (2nd-degree surface, the same polynomial as
  the correlation peak fit of seed 1373).

Pixel convention (docs/conventions.md)
--------------------------------------
``(u, v)``: u right, v down, origin at the top-left *corner*; the centre of the top-left
pixel is ``(0.5, 0.5)``, so the array element ``image[row, col]`` is the pixel centred at
``(u, v) = (col + 0.5, row + 0.5)`` and a point ``(u, v)`` is sampled at the fractional
index ``(row, col) = (v − 0.5, u − 0.5)``.  Images are 2D arrays (grey values), converted to
float64.  Method details and measured accuracies: docs/matching.md.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage, signal

from ..errors import DegenerateGeometryError, InputError

__all__ = [
    "MatchResult", "LSMResult", "TargetNotFoundError",
    "ncc", "cut_template", "ncc_match", "subpixel_peak", "lsm", "pyramid", "match_point",
    "sample_image", "circular_target_center", "checkerboard_target_center",
]


class TargetNotFoundError(DegenerateGeometryError):
    """A signalised target could not be located (the message says why)."""


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------

def _as_image(image, name="image") -> np.ndarray:
    a = np.asarray(image, dtype=np.float64)
    if a.ndim != 2:
        raise InputError("<input>", None, name, f"expected a 2D grey-value array, got shape {a.shape}")
    return a


def _as_uv(uv, name="uv") -> np.ndarray:
    a = np.asarray(uv, dtype=np.float64).reshape(-1)
    if a.shape != (2,) or not np.all(np.isfinite(a)):
        raise InputError("<input>", None, name, f"expected a finite (u, v) pair, got {uv!r}")
    return a


def sample_image(image, uv, order=3) -> np.ndarray:
    """Sample an image at pixel coordinates (resampling, seed 1225-1235).

    Parameters
    ----------
    image : (H, W) array_like
    uv : (..., 2) array_like
        Points in pixel coordinates (u right, v down, corner origin).
    order : int
        0 nearest neighbour, 1 bilinear, 3 bicubic (cubic B-spline).

    Returns
    -------
    (...) ndarray
        Interpolated grey values (edge pixels repeated outside the image).
    """
    img = _as_image(image)
    uv = np.asarray(uv, dtype=np.float64)
    coords = np.stack([uv[..., 1].ravel() - 0.5, uv[..., 0].ravel() - 0.5])
    out = ndimage.map_coordinates(img, coords, order=order, mode="nearest")
    return out.reshape(uv.shape[:-1])


class _Spline:
    """Cubic B-spline interpolant of a crop of an image (prefiltered once).

    ``value(uv)`` and ``grad(uv)`` take full-image pixel coordinates.
    """

    def __init__(self, image: np.ndarray, center_uv: np.ndarray, half: int, order: int = 3):
        h, w = image.shape
        c = np.floor(center_uv).astype(int)
        self.c0 = max(0, c[0] - half)
        self.r0 = max(0, c[1] - half)
        c1 = min(w, c[0] + half + 1)
        r1 = min(h, c[1] + half + 1)
        crop = image[self.r0:r1, self.c0:c1]
        self.order = order
        if order > 1:
            self.coef = ndimage.spline_filter(crop, order=order, mode="mirror")
        else:
            self.coef = crop
        self.shape = crop.shape

    def value(self, uv: np.ndarray) -> np.ndarray:
        coords = np.stack([uv[:, 1] - 0.5 - self.r0, uv[:, 0] - 0.5 - self.c0])
        return ndimage.map_coordinates(self.coef, coords, order=self.order, mode="mirror",
                                       prefilter=False)

    def grad(self, uv: np.ndarray, h: float = 1e-3):
        du = np.array([h, 0.0])
        dv = np.array([0.0, h])
        gu = (self.value(uv + du) - self.value(uv - du)) / (2 * h)
        gv = (self.value(uv + dv) - self.value(uv - dv)) / (2 * h)
        return gu, gv


def _box_sum(a: np.ndarray, th: int, tw: int) -> np.ndarray:
    """Sums of all ``th × tw`` sub-windows of ``a`` (valid positions) via an integral image."""
    s = np.zeros((a.shape[0] + 1, a.shape[1] + 1))
    s[1:, 1:] = a.cumsum(0).cumsum(1)
    return s[th:, tw:] - s[:-th, tw:] - s[th:, :-tw] + s[:-th, :-tw]


# ---------------------------------------------------------------------------------------------
# normalised cross-correlation
# ---------------------------------------------------------------------------------------------

def ncc(template, window) -> np.ndarray:
    """Normalised cross-correlation surface of a template over a search window (seed 1338-1360).

    ``rho[i, j]`` is the correlation coefficient (seed 1345-1357) between ``template`` and the
    sub-window ``window[i:i+th, j:j+tw]``.  The numerator is computed by FFT, the window means
    and variances by integral images, so the cost is independent of the template size.

    Parameters
    ----------
    template : (th, tw) array_like
    window : (H, W) array_like
        ``H >= th`` and ``W >= tw``.

    Returns
    -------
    (H − th + 1, W − tw + 1) ndarray
        Correlation coefficients in [−1, 1] (valid positions only); 0 where the template or
        the sub-window has no variance.
    """
    t = _as_image(template, "template")
    w = _as_image(window, "window")
    th, tw = t.shape
    if w.shape[0] < th or w.shape[1] < tw:
        raise InputError("<input>", None, "window",
                         f"window {w.shape} smaller than the template {t.shape}")
    n = t.size
    t0 = t - t.mean()
    tn = np.sqrt(np.sum(t0 * t0))
    w0 = w - w.mean()  # NCC is offset invariant; this keeps the variance sums well conditioned
    num = signal.fftconvolve(w0, t0[::-1, ::-1], mode="valid")
    s1 = _box_sum(w0, th, tw)
    s2 = _box_sum(w0 * w0, th, tw)
    var = np.maximum(s2 - s1 * s1 / n, 0.0)
    scale = max(float(np.max(np.abs(s2))), 1e-300)
    good = (var > 1e-12 * scale) & (tn > 0)
    rho = np.zeros_like(num)
    rho[good] = num[good] / (tn * np.sqrt(var[good]))
    return np.clip(rho, -1.0, 1.0)


def cut_template(image, uv, half_size):
    """Cut a ``(2n+1)×(2n+1)`` template centred on the pixel that contains ``uv``.

    Parameters
    ----------
    image : (H, W) array_like
    uv : (2,) array_like
        Point in pixel coordinates.
    half_size : int
        ``n``.

    Returns
    -------
    template : (2n+1, 2n+1) ndarray
    offset_uv : (2,) ndarray
        ``uv`` minus the centre of the central pixel (in [−0.5, 0.5)); add it to a matched
        template centre to obtain the match of ``uv`` itself.

    Raises
    ------
    InputError
        If the template does not fit inside the image.
    """
    img = _as_image(image)
    uv = _as_uv(uv)
    n = int(half_size)
    c, r = np.floor(uv).astype(int)
    if r - n < 0 or c - n < 0 or r + n >= img.shape[0] or c + n >= img.shape[1]:
        raise InputError("<input>", None, "uv", f"template of half size {n} at {tuple(uv)} "
                         "leaves the image")
    return img[r - n:r + n + 1, c - n:c + n + 1].copy(), uv - (np.array([c, r]) + 0.5)


# design matrix of r = a0 + a1 x + a2 y + a3 xy + a4 x² + a5 y² on the 3×3 grid (seed 1373)
_YY, _XX = np.mgrid[-1:2, -1:2].astype(np.float64)
_PEAK_A = np.column_stack([np.ones(9), _XX.ravel(), _YY.ravel(), (_XX * _YY).ravel(),
                           (_XX ** 2).ravel(), (_YY ** 2).ravel()])
_PEAK_PINV = np.linalg.pinv(_PEAK_A)


def subpixel_peak(surface, i, j):
    """Subpixel maximum of a surface from a 2nd-degree polynomial on the 3×3 neighbourhood.

    Fits ``r = a0 + a1 x + a2 y + a3 x y + a4 x² + a5 y²`` (x along columns, y along rows,
    origin at ``[i, j]``) by least squares and solves
    ``(a1, a2) + [[2a4, a3], [a3, 2a5]] (x, y) = 0`` (seed 1370-1381).

    Parameters
    ----------
    surface : (H, W) ndarray
    i, j : int
        Row and column of the discrete maximum, not on the border.

    Returns
    -------
    dxy : (2,) ndarray or None
        ``(dx, dy)`` = (column, row) offset of the maximum, or None when the fit is not a
        maximum (Hessian not negative definite) or the offset exceeds one pixel.
    """
    z = np.asarray(surface, dtype=np.float64)[i - 1:i + 2, j - 1:j + 2].ravel()
    a = _PEAK_PINV @ z
    hess = np.array([[2 * a[4], a[3]], [a[3], 2 * a[5]]])
    if not (hess[0, 0] < 0 and np.linalg.det(hess) > 0):
        return None
    d = -np.linalg.solve(hess, a[1:3])
    if np.any(np.abs(d) > 1.0):
        return None
    return d


@dataclass
class MatchResult:
    """Result of :func:`ncc_match`.

    Attributes
    ----------
    uv : (2,) ndarray
        Matched point in the search image (subpixel when ``subpixel`` is True).
    rho : float
        Peak correlation coefficient (discrete maximum of the surface).
    surface : ndarray
        Correlation surface over the search area; ``surface[i, j]`` belongs to the point
        ``uv_origin + (j, i)``.
    uv_origin : (2,) ndarray
        The point belonging to ``surface[0, 0]``.
    ok : bool
    reason : str
        Empty when ok, otherwise why the match is rejected ("low texture",
        "window left the image", "peak on search border", "low correlation").
    subpixel : bool
        Whether the 2nd-degree polynomial refinement succeeded.
    """

    uv: np.ndarray
    rho: float
    surface: np.ndarray
    uv_origin: np.ndarray
    ok: bool
    reason: str = ""
    subpixel: bool = False


def ncc_match(image, template, center_uv, search_radius_px, *, template_uv=None, half_size=7,
              min_rho=0.5) -> MatchResult:
    """Find a template in an image by NCC over a square search area, with subpixel peak.

    Parameters
    ----------
    image : (H, W) array_like
        Search image.
    template : array_like
        Either the template itself (its centre ``(tw/2, th/2)`` in its own pixel coordinates is
        the point that is matched), or — when ``template_uv`` is given — a reference image from
        which a ``(2·half_size+1)²`` template is cut at ``template_uv`` (the point
        ``template_uv`` itself is matched, including its subpixel offset).
    center_uv : (2,) array_like
        Approximate position of the match in ``image``.
    search_radius_px : int
        The template centre is tried at all integer offsets ``|du|, |dv| <= radius`` around
        ``center_uv`` (seed 1360-1368: search area, search window moved pixel by pixel).
    template_uv : (2,) array_like, optional
    half_size : int
        Template half size when cutting from a reference image.
    min_rho : float
        Matches with a lower peak correlation are rejected.

    Returns
    -------
    MatchResult
    """
    img = _as_image(image)
    center = _as_uv(center_uv, "center_uv")
    if template_uv is not None:
        try:
            tpl, d = cut_template(template, template_uv, half_size)
        except InputError:
            return MatchResult(center.copy(), 0.0, np.zeros((0, 0)), center.copy(), False,
                               "window left the image")
    else:
        tpl, d = _as_image(template, "template"), np.zeros(2)
    th, tw = tpl.shape
    R = int(np.ceil(search_radius_px))
    # top-left (col, row) of the template when its centre sits at center_uv
    c_nom = int(np.round(center[0] - d[0] - tw / 2.0))
    r_nom = int(np.round(center[1] - d[1] - th / 2.0))
    H, W = img.shape
    c_lo, c_hi = max(0, c_nom - R), min(W - tw, c_nom + R)
    r_lo, r_hi = max(0, r_nom - R), min(H - th, r_nom + R)
    origin = np.array([c_lo + tw / 2.0, r_lo + th / 2.0]) + d
    if c_hi - c_lo < 2 or r_hi - r_lo < 2:
        return MatchResult(center.copy(), 0.0, np.zeros((0, 0)), origin, False,
                           "window left the image")
    if np.std(tpl) <= 1e-12 * max(1.0, float(np.max(np.abs(tpl)))):
        return MatchResult(center.copy(), 0.0, np.zeros((0, 0)), origin, False, "low texture")
    win = img[r_lo:r_hi + th, c_lo:c_hi + tw]
    surf = ncc(tpl, win)
    i, j = np.unravel_index(int(np.argmax(surf)), surf.shape)
    rho = float(surf[i, j])
    uv = origin + np.array([j, i], dtype=np.float64)
    if i == 0 or j == 0 or i == surf.shape[0] - 1 or j == surf.shape[1] - 1:
        return MatchResult(uv, rho, surf, origin, False, "peak on search border")
    dxy = subpixel_peak(surf, i, j)
    sub = dxy is not None
    if sub:
        uv = uv + dxy
    if rho < min_rho:
        return MatchResult(uv, rho, surf, origin, False, "low correlation", sub)
    return MatchResult(uv, rho, surf, origin, True, "", sub)


# ---------------------------------------------------------------------------------------------
# least-squares matching
# ---------------------------------------------------------------------------------------------

@dataclass
class LSMResult:
    """Result of :func:`lsm` / :func:`match_point`.

    Attributes
    ----------
    uv : (2,) ndarray
        Match of ``ref_uv`` in the search image (the translation of the affinity).
    affine : (2, 3) ndarray
        ``[[a11, a12, u0], [a21, a22, v0]]``: a point ``ref_uv + x`` of the reference window
        corresponds to ``A x + uv`` in the search image.
    radiometric : (2,) ndarray
        ``(offset, gain)``: ``g_ref ≈ offset + gain · g_search``.
    sigma0 : float
        Standard deviation of the intensity residuals (grey values), ``sqrt(vᵀv / (n − u))``.
    std_uv : (2,) ndarray
        Standard deviations of ``uv`` from ``σ0² · N⁻¹`` (px).
    cov_uv : (2, 2) ndarray
    rho : float
        Correlation coefficient between the reference window and the resampled search window
        after matching.
    iterations : int
    converged : bool
    ok : bool
    reason : str
        Empty when ok; otherwise "low texture", "window left the image", "did not converge",
        "moved too far", "degenerate affine", "shift std > threshold", "low correlation" or
        (from :func:`match_point`) "ncc: <reason>".
    n_obs : int
    ncc_uv : (2,) ndarray or None
        The NCC approximation used by :func:`match_point`.
    """

    uv: np.ndarray
    affine: np.ndarray
    radiometric: np.ndarray
    sigma0: float
    std_uv: np.ndarray
    cov_uv: np.ndarray
    rho: float
    iterations: int
    converged: bool
    ok: bool
    reason: str = ""
    n_obs: int = 0
    ncc_uv: np.ndarray | None = field(default=None)


def _lsm_fail(approx, reason, n_obs=0, it=0, affine=None, rad=None):
    aff = affine if affine is not None else np.array([[1.0, 0, approx[0]], [0, 1.0, approx[1]]])
    return LSMResult(uv=aff[:, 2].copy(), affine=aff,
                     radiometric=rad if rad is not None else np.array([0.0, 1.0]),
                     sigma0=np.inf, std_uv=np.full(2, np.inf), cov_uv=np.full((2, 2), np.inf),
                     rho=0.0, iterations=it, converged=False, ok=False, reason=reason,
                     n_obs=n_obs)


def lsm(reference_image, ref_uv, search_image, approx_uv, half_size=10, model="affine",
        radiometric=True, max_iter=30, *, tol=1e-3, approx_affine=None, order=3, min_std=1e-3,
        max_shift_std=0.1, min_rho=0.5, max_move=None) -> LSMResult:
    """Least-squares matching of a reference window into a search image (seed 1386-1423).

    Observation equations, one per pixel ``i`` of the ``(2n+1)²`` reference window (pixel
    centres ``p_i``, local coordinates ``x_i = p_i − ref_uv``)::

        v_i = r0 + r1 · g_s(t + A x_i) − g_r(p_i)          (computed − observed)

    with the geometric parameters ``t`` (2, the match of ``ref_uv``) and ``A`` (2×2, identity
    and fixed for ``model="shift"``) and the radiometric offset/gain ``r0, r1`` (seed 1403-1407;
    fixed to 0/1 when ``radiometric=False``).  Linearised with the grey-value derivatives of
    the resampled search window (seed 1409-1421, here derivatives of the bicubic interpolant)
    and iterated by Gauss-Newton until the change of the shift is below ``tol`` (and, for the
    affinity, the change of ``A`` moves the window corners by less than ``tol``).  The
    precision is ``σ0² · N⁻¹`` with ``σ0² = vᵀv / (n − u)``.

    Parameters
    ----------
    reference_image, search_image : (H, W) array_like
    ref_uv : (2,) array_like
        Point to match (any subpixel position: the reference is not resampled).
    approx_uv : (2,) array_like
        Approximate match in the search image (within about 1-2 px for fine texture).
    half_size : int
        ``n``; the window has ``(2n+1)²`` pixels.
    model : {"affine", "shift"}
    radiometric : bool
        Estimate gain and offset.
    max_iter : int
    tol : float
        Convergence threshold in pixels.
    approx_affine : (2, 2) array_like, optional
        Initial ``A`` (default identity).
    order : {1, 3}
        Resampling of the search image: 1 bilinear, 3 bicubic B-spline (seed 1230-1235).
    min_std : float
        Minimum standard deviation of the reference grey values ("low texture" below).
    max_shift_std : float
        Maximum accepted standard deviation of either shift component (px).
    min_rho : float
        Minimum correlation after matching.
    max_move : float, optional
        Maximum distance between ``approx_uv`` and the result (default ``half_size``).

    Returns
    -------
    LSMResult
    """
    if model not in ("affine", "shift"):
        raise InputError("<input>", None, "model", f"expected 'affine' or 'shift', got {model!r}")
    ref = _as_image(reference_image, "reference_image")
    srch = _as_image(search_image, "search_image")
    p0 = _as_uv(ref_uv, "ref_uv")
    approx = _as_uv(approx_uv, "approx_uv")
    n = int(half_size)
    max_move = float(n if max_move is None else max_move)
    c, r = np.floor(p0).astype(int)
    if r - n < 0 or c - n < 0 or r + n >= ref.shape[0] or c + n >= ref.shape[1]:
        return _lsm_fail(approx, "window left the image")
    g_ref = ref[r - n:r + n + 1, c - n:c + n + 1].ravel()
    jj, ii = np.meshgrid(np.arange(c - n, c + n + 1), np.arange(r - n, r + n + 1))
    x = np.column_stack([jj.ravel() + 0.5 - p0[0], ii.ravel() + 0.5 - p0[1]])
    nobs = g_ref.size
    if np.std(g_ref) < min_std:
        return _lsm_fail(approx, "low texture", nobs)

    A = np.eye(2) if approx_affine is None else np.array(approx_affine, dtype=np.float64)
    t = approx.copy()
    H, W = srch.shape
    spl = _Spline(srch, approx, int(np.ceil(2 * n + max_move + 8)), order=order)
    affine = model == "affine"
    # initial radiometry from means / standard deviations
    q = t + x @ A.T
    g_s = spl.value(q)
    if radiometric:
        s_s = np.std(g_s)
        r1 = np.std(g_ref) / s_s if s_s > 0 else 1.0
        r0 = np.mean(g_ref) - r1 * np.mean(g_s)
    else:
        r0, r1 = 0.0, 1.0

    def linearise(A, t, r0, r1):
        """Residuals v, Jacobian J and resampled grey values g_s at the parameters (None outside)."""
        q = t + x @ A.T
        if (q.min(axis=0) < 0.5).any() or q[:, 0].max() > W - 0.5 or q[:, 1].max() > H - 0.5:
            return None
        g_s = spl.value(q)
        gu, gv = spl.grad(q)
        cols = [r1 * gu, r1 * gv]
        if affine:
            cols += [r1 * gu * x[:, 0], r1 * gu * x[:, 1], r1 * gv * x[:, 0], r1 * gv * x[:, 1]]
        if radiometric:
            cols += [np.ones(nobs), g_s]
        return r0 + r1 * g_s - g_ref, np.column_stack(cols), g_s

    converged = False
    it = 0
    N = None
    for it in range(1, max_iter + 1):
        lin = linearise(A, t, r0, r1)
        if lin is None:
            return _lsm_fail(approx, "window left the image", nobs, it, _aff(A, t),
                             np.array([r0, r1]))
        v, J, _ = lin
        N = J.T @ J
        if np.linalg.cond(N) > 1e12:
            return _lsm_fail(approx, "low texture", nobs, it, _aff(A, t), np.array([r0, r1]))
        dx = -np.linalg.solve(N, J.T @ v)
        step = np.hypot(dx[0], dx[1])
        if step > 1.0:  # damp large steps (outside the linear range of the texture)
            dx *= 1.0 / step
        t = t + dx[:2]
        k = 2
        dA_move = 0.0
        if affine:
            dA = dx[2:6].reshape(2, 2)
            A = A + dA
            dA_move = float(np.max(np.abs(dA).sum(axis=1))) * (n + 0.5)
            k = 6
        if radiometric:
            r0 += dx[k]
            r1 += dx[k + 1]
        if np.hypot(*(t - approx)) > max_move:
            return _lsm_fail(approx, "moved too far", nobs, it, _aff(A, t), np.array([r0, r1]))
        if affine and not (0.25 < np.linalg.det(A) < 4.0):
            return _lsm_fail(approx, "degenerate affine", nobs, it, _aff(A, t),
                             np.array([r0, r1]))
        if np.hypot(dx[0], dx[1]) < tol and dA_move < tol:
            converged = True
            break

    # final residuals and precision at the estimate
    lin = linearise(A, t, r0, r1)
    if lin is None:
        return _lsm_fail(approx, "window left the image", nobs, it, _aff(A, t),
                         np.array([r0, r1]))
    v, J, g_s = lin
    u = J.shape[1]
    sigma0 = float(np.sqrt(v @ v / (nobs - u)))
    Q = np.linalg.inv(J.T @ J)
    cov = sigma0 ** 2 * Q[:2, :2]
    std = np.sqrt(np.diag(cov))
    a = g_ref - g_ref.mean()
    b = g_s - g_s.mean()
    den = np.sqrt((a @ a) * (b @ b))
    rho = float(a @ b / den) if den > 0 else 0.0
    res = LSMResult(uv=t.copy(), affine=_aff(A, t), radiometric=np.array([r0, r1]),
                    sigma0=sigma0, std_uv=std, cov_uv=cov, rho=rho, iterations=it,
                    converged=converged, ok=True, reason="", n_obs=nobs)
    if not converged:
        res.ok, res.reason = False, "did not converge"
    elif np.max(std) > max_shift_std:
        res.ok, res.reason = False, "shift std > threshold"
    elif rho < min_rho:
        res.ok, res.reason = False, "low correlation"
    return res


def _aff(A, t):
    return np.column_stack([A, t])


# ---------------------------------------------------------------------------------------------
# pyramid and coarse-to-fine matching
# ---------------------------------------------------------------------------------------------

def pyramid(image, levels, sigma=0.75):
    """Gaussian image pyramid (seed 1203-1205).

    Each level is the previous one smoothed by a Gaussian (``sigma`` px) and reduced 2× by
    averaging 2×2 pixel blocks (an odd last row/column is dropped).  Block averaging keeps the
    pixel convention exact: a point ``uv`` of level 0 is ``uv / 2**k`` on level ``k``.

    Parameters
    ----------
    image : (H, W) array_like
    levels : int
        Number of reductions; the result has ``levels + 1`` images.
    sigma : float

    Returns
    -------
    list of ndarray
        ``[level 0 (the image), level 1 (½), level 2 (¼), ...]``.
    """
    img = _as_image(image)
    out = [img]
    for _ in range(int(levels)):
        a = ndimage.gaussian_filter(out[-1], sigma, mode="nearest") if sigma > 0 else out[-1]
        h, w = (a.shape[0] // 2) * 2, (a.shape[1] // 2) * 2
        if h < 2 or w < 2:
            break
        a = a[:h, :w]
        out.append(0.25 * (a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2]))
    return out


def match_point(ref, ref_uv, search, approx_uv, *, half_size=10, search_radius_px=16,
                levels=None, ncc_half_size=None, min_rho_ncc=0.5, **lsm_kwargs) -> LSMResult:
    """Coarse-to-fine matching: NCC on an image pyramid, then LSM at full resolution.

    The top pyramid level is chosen so that the search radius there is about 4 px (or given
    by ``levels``).  NCC (:func:`ncc_match`) over the whole radius on the top level gives an
    approximation that is refined by NCC with radius 2 on every lower level and finally by
    :func:`lsm` at level 0.

    Parameters
    ----------
    ref, search : (H, W) array_like
    ref_uv, approx_uv : (2,) array_like
    half_size : int
        LSM window half size (level 0).
    search_radius_px : float
        Search radius around ``approx_uv`` at level 0.
    levels : int, optional
        Number of pyramid reductions (default automatic).
    ncc_half_size : int, optional
        NCC template half size on every level (default ``max(3, half_size // 2 + 2)``).
    min_rho_ncc : float
    **lsm_kwargs
        Passed to :func:`lsm` (``model``, ``radiometric``, ``max_iter``, ...).

    Returns
    -------
    LSMResult
        With ``ncc_uv`` set; ``reason`` "ncc: ..." when the NCC stage failed.
    """
    ref = _as_image(ref, "ref")
    search = _as_image(search, "search")
    p0 = _as_uv(ref_uv, "ref_uv")
    approx = _as_uv(approx_uv, "approx_uv")
    m = int(ncc_half_size if ncc_half_size is not None else max(3, half_size // 2 + 2))
    if levels is None:
        levels = max(0, int(np.ceil(np.log2(max(search_radius_px, 1.0) / 4.0))))
        while levels > 0 and min(ref.shape + search.shape) / 2 ** levels < 4 * (2 * m + 1):
            levels -= 1
    pr = pyramid(ref, levels)
    ps = pyramid(search, levels)
    L = min(len(pr), len(ps)) - 1
    uv = approx / 2 ** L
    radius = int(np.ceil(search_radius_px / 2 ** L)) + 1
    for k in range(L, -1, -1):
        s = 2.0 ** k
        mr = ncc_match(ps[k], pr[k], uv, radius, template_uv=p0 / s, half_size=m,
                       min_rho=min_rho_ncc)
        if not mr.ok:
            res = _lsm_fail(approx, "ncc: " + mr.reason)
            res.ncc_uv = mr.uv * s
            return res
        uv = mr.uv
        if k > 0:
            uv = uv * 2.0
        radius = 2
    res = lsm(ref, p0, search, uv, half_size=half_size, **lsm_kwargs)
    res.ncc_uv = uv.copy()
    return res


# ---------------------------------------------------------------------------------------------
# signalised targets
# ---------------------------------------------------------------------------------------------

def _crop(img, uv, half):
    c, r = np.floor(uv).astype(int)
    H, W = img.shape
    if r - half < 0 or c - half < 0 or r + half >= H or c + half >= W:
        raise TargetNotFoundError(f"window left the image (target window of half size {half} "
                                  f"at {tuple(np.round(uv, 2))})")
    return img[r - half:r + half + 1, c - half:c + half + 1], np.array([c - half, r - half],
                                                                        dtype=np.float64)


def _fit_ellipse(pts):
    """Algebraic conic fit (normalised coordinates, unit-norm constraint); returns centre,
    semi-axes, angle and the first-order geometric (Sampson) residuals."""
    m = pts.mean(axis=0)
    s = np.sqrt(np.mean(np.sum((pts - m) ** 2, axis=1)))
    x, y = ((pts - m) / s).T
    D = np.column_stack([x * x, x * y, y * y, x, y, np.ones_like(x)])
    _, _, vt = np.linalg.svd(D, full_matrices=False)
    a, b, c, d, e, f = vt[-1]
    if b * b - 4 * a * c >= 0:
        return None
    M = np.array([[2 * a, b], [b, 2 * c]])
    xc, yc = np.linalg.solve(M, [-d, -e])
    alg = D @ vt[-1]
    gx = 2 * a * x + b * y + d
    gy = b * x + 2 * c * y + e
    dist = alg / np.maximum(np.hypot(gx, gy), 1e-300) * s
    # semi-axes from the centred conic
    f0 = a * xc * xc + b * xc * yc + c * yc * yc + d * xc + e * yc + f
    ev, evec = np.linalg.eigh(np.array([[a, b / 2], [b / 2, c]]))
    with np.errstate(invalid="ignore", divide="ignore"):
        axes = np.sqrt(-f0 / ev) * s
    ang = float(np.arctan2(evec[1, 0], evec[0, 0]))
    return np.array([xc, yc]) * s + m, axes, ang, dist


def circular_target_center(image, approx_uv, radius_px_range, *, polarity="auto", n_rays=120,
                           min_contrast=None):
    """Centre of a circular signalised target (bright disc on dark or dark disc on bright).

    Method (docs/matching.md): (1) background = median of the window border, target level =
    median near ``approx_uv``, polarity from their difference; (2) threshold at the mid level,
    take the connected component nearest to ``approx_uv`` and its intensity-weighted centroid
    (first approximation, seed 1383-1386); (3) along ``n_rays`` rays from that centre the
    bicubic grey-value profile (seed 1230-1235) is searched for the subpixel crossing of the
    mid level — for a blur that is symmetric this crossing lies on a circle (ellipse) concentric
    with the target; (4) a conic is fitted to the edge points by least squares, points beyond
    3σ are rejected and steps (3)-(4) are repeated from the ellipse centre.  The centre of the
    fitted ellipse is returned.  Under a perspective view the ellipse centre is not exactly the
    image of the circle centre (eccentricity error, grows with radius and tilt).

    Parameters
    ----------
    image : (H, W) array_like
    approx_uv : (2,) array_like
        Approximate centre (within about the minimum radius).
    radius_px_range : (2,) array_like
        ``(r_min, r_max)`` expected radius in pixels.
    polarity : {"auto", "bright", "dark"}
    n_rays : int
    min_contrast : float, optional
        Minimum ``|target − background|`` (default 5 × the noise of the window border).

    Returns
    -------
    uv : (2,) ndarray
    std : (2,) ndarray
        ``σ_d · sqrt(2 / n_eff)`` per axis (circle approximation), ``σ_d`` the RMS geometric
        residual of the edge points and ``n_eff = min(n, 2π r · n / n_rays)`` the number of
        edge points counted at most once per pixel of circumference (neighbouring rays share
        pixels).
    info : dict
        ``radius``, ``axes``, ``angle``, ``polarity``, ``contrast``, ``n_edge_points``,
        ``residual_rms``, ``centroid_uv``, ``method``.

    Raises
    ------
    TargetNotFoundError
        "window left the image", "low contrast", "radius out of range", "no edge found".
    """
    img = _as_image(image)
    uv0 = _as_uv(approx_uv, "approx_uv")
    rmin, rmax = (float(v) for v in radius_px_range)
    if not (0 < rmin <= rmax):
        raise InputError("<input>", None, "radius_px_range", f"need 0 < r_min <= r_max, got "
                         f"{radius_px_range!r}")
    half = int(np.ceil(rmax + rmin + 5))
    crop, off = _crop(img, uv0, half)
    h = crop.shape[0]
    yy, xx = np.mgrid[0:h, 0:h]
    pu = xx + 0.5 + off[0]
    pv = yy + 0.5 + off[1]
    d0 = np.hypot(pu - uv0[0], pv - uv0[1])
    border = np.concatenate([crop[:2].ravel(), crop[-2:].ravel(), crop[2:-2, :2].ravel(),
                             crop[2:-2, -2:].ravel()])
    bg = float(np.median(border))
    noise = 1.4826 * float(np.median(np.abs(border - bg)))
    inner = float(np.median(crop[d0 <= max(1.0, 0.5 * rmin)]))
    if polarity == "auto":
        sign = 1.0 if inner >= bg else -1.0
    elif polarity in ("bright", "dark"):
        sign = 1.0 if polarity == "bright" else -1.0
    else:
        raise InputError("<input>", None, "polarity", f"expected auto/bright/dark, got {polarity!r}")
    contrast = sign * (inner - bg)
    thr_c = 5 * noise if min_contrast is None else float(min_contrast)
    if contrast <= max(thr_c, 1e-12 * max(1.0, abs(bg))):
        raise TargetNotFoundError(f"low contrast (target − background = {contrast:.3g}, "
                                  f"noise {noise:.3g})")
    mid = 0.5 * (inner + bg)
    mask = sign * (crop - mid) > 0
    lab, nlab = ndimage.label(mask)
    if nlab == 0:
        raise TargetNotFoundError("no edge found (nothing above the threshold)")
    # component nearest to the approximation
    idx = np.arange(1, nlab + 1)
    dmin = ndimage.minimum(d0, lab, idx)
    comp = lab == idx[int(np.argmin(dmin))]
    area = float(comp.sum())
    req = np.sqrt(area / np.pi)
    if not (0.7 * rmin <= req <= 1.3 * rmax):
        raise TargetNotFoundError(f"radius out of range (equivalent radius {req:.2f} px, "
                                  f"expected {rmin}-{rmax})")
    wgt = np.where(ndimage.binary_dilation(comp, iterations=2), np.maximum(sign * (crop - bg), 0), 0)
    centroid = np.array([np.sum(wgt * pu), np.sum(wgt * pv)]) / np.sum(wgt)
    fg = float(np.median(crop[np.hypot(pu - centroid[0], pv - centroid[1]) <= 0.5 * req]))
    mid = 0.5 * (fg + bg)
    spl = _Spline(img, centroid, half + 2)
    theta = np.linspace(0.0, 2 * np.pi, int(n_rays), endpoint=False)
    radii = np.arange(0.3 * req, 1.7 * req + 3.0, 0.1)
    centre = centroid.copy()
    fit = None
    keep = None
    for _ in range(3):
        dirs = np.column_stack([np.cos(theta), np.sin(theta)])
        pts = centre + radii[None, :, None] * dirs[:, None, :]
        prof = sign * (spl.value(pts.reshape(-1, 2)).reshape(pts.shape[:2]) - mid)
        edge = []
        for k in range(len(theta)):
            pr = prof[k]
            cross = np.nonzero((pr[:-1] > 0) & (pr[1:] <= 0))[0]
            if cross.size == 0:
                continue
            j = cross[np.argmin(np.abs(radii[cross] - req))]
            rr = radii[j] + (radii[j + 1] - radii[j]) * pr[j] / (pr[j] - pr[j + 1])
            edge.append(centre + rr * dirs[k])
        if len(edge) < 8:
            raise TargetNotFoundError(f"no edge found ({len(edge)} edge points)")
        edge = np.array(edge)
        fit = _fit_ellipse(edge)
        if fit is None:
            raise TargetNotFoundError("no edge found (edge points do not form an ellipse)")
        s_d = np.sqrt(np.mean(fit[3] ** 2))
        keep = np.abs(fit[3]) <= max(3 * s_d, 1e-9)
        if keep.sum() >= 8 and not keep.all():
            fit2 = _fit_ellipse(edge[keep])
            if fit2 is not None:
                fit = fit2
        new = fit[0]
        moved = np.hypot(*(new - centre))
        centre = new
        if moved < 1e-4:
            break
    c_uv, axes, ang, dist = fit
    npts = dist.size
    s_d = float(np.sqrt(np.sum(dist ** 2) / max(npts - 5, 1)))
    radius = float(np.mean(axes))
    # neighbouring rays sample the same pixels: at most ~one independent point per pixel of
    # circumference
    n_eff = max(min(float(npts), 2 * np.pi * radius * npts / len(theta)), 5.0)
    std = np.full(2, s_d * np.sqrt(2.0 / n_eff))
    if not (0.7 * rmin <= radius <= 1.3 * rmax):
        raise TargetNotFoundError(f"radius out of range (fitted radius {radius:.2f} px)")
    info = dict(radius=radius, axes=axes, angle=ang, polarity="bright" if sign > 0 else "dark",
                contrast=float(sign * (fg - bg)), n_edge_points=int(npts),
                residual_rms=s_d, centroid_uv=centroid, method="ellipse fit to mid-level edge points")
    return c_uv, std, info


def checkerboard_target_center(image, approx_uv, half_size=5, *, sigma_smooth=1.0, max_iter=30,
                               tol=1e-4, min_contrast=1e-3):
    """Corner (saddle point) of a checkerboard target.

    Method (docs/matching.md): the image is smoothed by a Gaussian (``sigma_smooth``); around
    the current estimate ``c`` the polynomial ``g = a0 + a1 x + a2 y + a3 x y + a4 x² + a5 y²``
    (the 2nd-degree surface of seed 1373) is fitted by weighted least squares to the pixels
    with ``|x|, |y| <= half_size`` (Gaussian weights, σ = half_size / 3, centred on ``c``);
    its stationary point ``-(H⁻¹)(a1, a2)`` (seed 1377-1381) must be a saddle
    (``det H < 0``) and becomes the new ``c``.  Iterated until the step is below ``tol``.
    A blurred ideal corner is point symmetric about the corner, so with weights centred on
    the corner the odd terms vanish and the fixed point is the corner (exact up to the pixel
    sampling), for any orientation and shear of the two edge lines.

    Parameters
    ----------
    image : (H, W) array_like
    approx_uv : (2,) array_like
        Approximate corner (within about half_size / 2).
    half_size : int
    sigma_smooth : float
    max_iter : int
    tol : float
    min_contrast : float
        Minimum ``|a3| · half_size²`` (grey values): "low texture" below.

    Returns
    -------
    uv : (2,) ndarray
    std : (2,) ndarray
        From the weighted fit: ``σ0² (AᵀPA)⁻¹`` of ``(a1, a2)`` propagated through ``H⁻¹``
        (pessimistic: the residuals contain the model error of the quadratic).
    info : dict
        ``coefficients``, ``iterations``, ``residual_rms``.

    Raises
    ------
    TargetNotFoundError
        "window left the image", "low texture", "not a saddle", "did not converge",
        "moved too far".
    """
    img = _as_image(image)
    uv0 = _as_uv(approx_uv, "approx_uv")
    n = int(half_size)
    margin = int(np.ceil(4 * sigma_smooth)) + 2
    big = 2 * n + margin + 2
    crop, off = _crop(img, uv0, big)
    sm = ndimage.gaussian_filter(crop, sigma_smooth) if sigma_smooth > 0 else crop
    sw = n / 3.0
    c = uv0.copy()
    a = None
    it = 0
    for it in range(1, max_iter + 1):
        cl = c - off  # crop-local uv
        j0, i0 = np.floor(cl).astype(int)
        if i0 - n < margin or j0 - n < margin or i0 + n >= sm.shape[0] - margin \
                or j0 + n >= sm.shape[1] - margin:
            raise TargetNotFoundError("moved too far (corner estimate left the window)")
        jj, ii = np.meshgrid(np.arange(j0 - n, j0 + n + 1), np.arange(i0 - n, i0 + n + 1))
        x = (jj + 0.5 - cl[0]).ravel()
        y = (ii + 0.5 - cl[1]).ravel()
        g = sm[ii, jj].ravel()
        w = np.exp(-(x * x + y * y) / (2 * sw * sw))
        D = np.column_stack([np.ones_like(x), x, y, x * y, x * x, y * y])
        sq = np.sqrt(w)
        a, *_ = np.linalg.lstsq(D * sq[:, None], g * sq, rcond=None)
        if abs(a[3]) * n * n < min_contrast:
            raise TargetNotFoundError("low texture (no saddle-shaped grey-value surface)")
        Hm = np.array([[2 * a[4], a[3]], [a[3], 2 * a[5]]])
        if np.linalg.det(Hm) >= 0:
            raise TargetNotFoundError("not a saddle (det H >= 0)")
        step = -np.linalg.solve(Hm, a[1:3])
        if np.hypot(*step) > n:
            raise TargetNotFoundError("moved too far")
        c = c + step
        if np.hypot(*(c - uv0)) > n:
            raise TargetNotFoundError("moved too far")
        if np.hypot(*step) < tol:
            break
    else:
        raise TargetNotFoundError("did not converge")
    resid = (D @ a - g) * sq
    dof = max(len(g) - 6, 1)
    s0sq = float(resid @ resid / dof)
    Q = np.linalg.inv((D * w[:, None]).T @ D)
    Hinv = np.linalg.inv(Hm)
    cov = Hinv @ (s0sq * Q[1:3, 1:3]) @ Hinv.T
    info = dict(coefficients=a, iterations=it, residual_rms=float(np.sqrt(s0sq)))
    return c, np.sqrt(np.diag(cov)), info
