"""Options of the bundle adjustment (:class:`BundleOptions`), its choices and its constants."""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from ...geometry.camera import IO_PARAMS
from ...options import check_positive, enum_option, is_int, is_real, options_error

__all__ = ["BundleOptions", "RobustLoss", "Datum", "SchurMode", "W_TEST_CRITICAL", "FIXED_SIGMA_M",
           "check_io_names"]

#: owner of the errors of :meth:`BundleOptions.validate` (``<options>: field: problem``)
_OWNER = "options"

#: two-sided critical value of Baarda's w-test, α0 = 0.1 % (normal distribution)
W_TEST_CRITICAL = 3.29
#: σ used for coordinates that are "fixed" inside a partially constrained control point
FIXED_SIGMA_M = 1e-6


class RobustLoss(enum.StrEnum):
    """Loss ρ on the normalised image residual norm t = ‖v/σ‖ (``robust_scale`` = c, in σ)."""

    #: least squares, ρ = t²/2
    NONE = "none"
    #: quadratic up to c, linear beyond
    HUBER = "huber"
    #: ρ = c²/2 · ln(1 + (t/c)²)
    CAUCHY = "cauchy"


class Datum(enum.StrEnum):
    """How the datum (position, attitude and scale of the block) is defined."""

    #: control if any control point is observed, else GNSS (≥ 3 camera positions), else an error
    AUTO = "auto"
    #: control points (fixed or weighted, XY-only, Z-only)
    CONTROL = "control"
    #: weighted GNSS camera positions
    GNSS = "gnss"
    #: free network: inner constraints on the projection centres and attitudes
    FREE = "free"
    #: EO of ``fixed_image`` fixed and its largest base component to ``scale_image`` fixed (the
    #: "dependent relative orientation" datum; scale bars give the scale when there are any)
    FIXED_IMAGE = "fixed_image"
    #: no datum: pure minimisation (e.g. BAL problems), no parameter precision
    NONE = "none"


class SchurMode(enum.StrEnum):
    """How the Schur complement S = N11 − W̃W̃ᵀ of the reduced system is formed."""

    #: by the cost model of the block (the faster of the two where both apply)
    AUTO = "auto"
    #: products over the observation pairs of every image pair (always applicable)
    PAIRS = "pairs"
    #: one symmetric rank-k product of a dense W̃ (dense reduced systems where every image sees a
    #: point at most once and W̃ fits in memory; elsewhere ``pairs`` is used)
    SYRK = "syrk"


#: the fields that hold a choice, with their enum
_CHOICES = {"datum": Datum, "robust": RobustLoss, "schur_mode": SchurMode}


@dataclass
class BundleOptions:
    """Options of :func:`engine.adjustment.bundle.bundle_adjust` (and of ``build_problem`` / ``solve``).

    The choices (``datum``, ``robust``, ``schur_mode``) take their enum or its plain string;
    :meth:`validate` (called by ``bundle_adjust`` and ``build_problem``) converts them and raises
    :class:`engine.errors.InputError` naming the first bad field.
    """

    #: IO parameter names to estimate (of ``f, cx, cy, k1, k2, k3, p1, p2, b1, b2``), for every
    #: camera (a tuple) or per camera id (a dict id → tuple)
    self_calibrate: tuple | dict = ()
    #: σ per IO parameter name (pixels, or unitless for k1…p2): estimated parameters with a σ
    #: here get a prior observation of their initial value
    io_prior_sigma: dict = field(default_factory=dict)
    #: σ of the image coordinates that have no σ of their own [px]
    image_sigma_px: float = 1.0
    #: datum of the block (:class:`Datum`)
    datum: Datum | str = Datum.AUTO
    #: image whose EO is held fixed for ``datum="fixed_image"`` (None = the first oriented image)
    fixed_image: str | None = None
    #: image whose largest base component to ``fixed_image`` is held fixed for the scale of
    #: ``datum="fixed_image"`` (None = the image farthest from it)
    scale_image: str | None = None
    #: use the GNSS camera positions of the images (those with ``sigma_X0``) as observations
    use_gnss: bool = True
    #: use the INS attitudes of the images (those with ``sigma_opk``) as observations
    use_ins: bool = True
    #: lever arm per camera id: (3,) offset of the GNSS antenna in the photo frame [m]
    lever_arm: dict | None = None
    #: estimate the lever arm of every camera (needs GNSS camera positions)
    estimate_lever_arm: bool = False
    #: robust loss on the normalised image residuals (:class:`RobustLoss`)
    robust: RobustLoss | str = RobustLoss.NONE
    #: scale c of the robust loss, in units of σ
    robust_scale: float = 3.0
    #: Baarda data snooping: redundancy numbers and the w-test of every image residual
    snoop: bool = False
    #: with ``snoop``: remove the worst observation with |w| > ``w_critical`` and re-adjust,
    #: up to ``max_removed`` times
    remove_blunders: bool = False
    #: critical value of the w-test
    w_critical: float = W_TEST_CRITICAL
    #: largest number of observations ``remove_blunders`` removes
    max_removed: int = 20
    #: largest number of Levenberg-Marquardt iterations
    max_iterations: int = 100
    #: convergence: relative cost change below ``tol`` (unless ``function_tolerance`` is set) or
    #: every step component below ``1000·tol`` (point steps relative to max |XYZ|)
    tol: float = 1e-10
    #: Ceres's function tolerance: stop when |Δcost| / cost < this after an accepted step (None =
    #: ``tol``); the step rule at ``1000·tol`` stays
    function_tolerance: float | None = None
    #: reduced systems with at most this many unknowns are solved dense (Cholesky), larger ones
    #: sparse (SuperLU); covariances are computed up to ``max(dense_limit, 8000)`` unknowns
    dense_limit: int = 4000
    #: compute the standard deviations and covariances of the parameters
    compute_covariance: bool = True
    #: strategy of the Schur complement (:class:`SchurMode`; the result does not depend on it)
    schur_mode: SchurMode | str = SchurMode.AUTO
    #: ``progress(fraction, message) -> bool | None`` called once per iteration (False = cancel)
    progress: object = None

    def validate(self) -> BundleOptions:
        """Check every field; the choices become their enums.  Returns ``self``.

        Raises
        ------
        engine.errors.InputError
            ``<options>: <field>: <problem>`` for the first bad field.
        """
        for name, kind in _CHOICES.items():
            setattr(self, name, enum_option(kind, getattr(self, name), _OWNER, name))
        sc = self.self_calibrate
        if isinstance(sc, dict):
            for cid, names in sc.items():
                check_io_names(names, _OWNER, "self_calibrate", f"camera {cid!r}: ")
        else:
            check_io_names(sc, _OWNER, "self_calibrate")
        if not isinstance(self.io_prior_sigma, dict):
            _bad("io_prior_sigma", "expected a dict parameter name → σ")
        check_io_names(self.io_prior_sigma, _OWNER, "io_prior_sigma")
        for name, s in self.io_prior_sigma.items():
            check_positive(s, _OWNER, "io_prior_sigma", f"{name}: ")
        for name in ("image_sigma_px", "robust_scale", "w_critical"):
            check_positive(getattr(self, name), _OWNER, name)
        if not is_real(self.tol) or not (math.isfinite(self.tol) and self.tol >= 0):
            _bad("tol", f"expected a finite number ≥ 0, got {self.tol!r}")
        ft = self.function_tolerance
        if ft is not None and (not is_real(ft) or not (math.isfinite(ft) and ft >= 0)):
            _bad("function_tolerance", f"expected a finite number ≥ 0 or None, got {ft!r}")
        for name, low in (("max_iterations", 1), ("max_removed", 0), ("dense_limit", 0)):
            v = getattr(self, name)
            if not is_int(v) or v < low:
                _bad(name, f"expected an integer ≥ {low}, got {v!r}")
        for name in ("use_gnss", "use_ins", "estimate_lever_arm", "snoop", "remove_blunders", "compute_covariance"):
            v = getattr(self, name)
            if not isinstance(v, (bool, np.bool_)):
                _bad(name, f"expected True or False, got {v!r}")
        for name in ("fixed_image", "scale_image"):
            v = getattr(self, name)
            if v is not None and not isinstance(v, str):
                _bad(name, f"expected an image id (a string) or None, got {v!r}")
        if self.lever_arm is not None:
            if not isinstance(self.lever_arm, dict):
                _bad("lever_arm", "expected a dict camera id → (3,) lever arm [m]")
            for cid, a in self.lever_arm.items():
                try:
                    ok = len(a) == 3 and all(is_real(x) and math.isfinite(x) for x in a)
                except TypeError:
                    ok = False
                if not ok:
                    _bad("lever_arm", f"camera {cid!r}: expected 3 finite numbers [m], got {a!r}")
        if self.progress is not None and not callable(self.progress):
            _bad("progress", "expected a callable progress(fraction, message) or None")
        return self


def _bad(name: str, problem: str):
    raise options_error(_OWNER, name, problem)


def check_io_names(names, owner: str, field: str, prefix: str = "") -> None:
    """``names`` is a sequence of :data:`engine.geometry.camera.IO_PARAMS` names, else the
    :func:`engine.options.options_error` of ``field``."""
    if isinstance(names, str):
        raise options_error(owner, field, f"{prefix}expected a tuple of parameter names, got the string {names!r}")
    try:
        bad = [n for n in names if n not in IO_PARAMS]
    except TypeError:
        raise options_error(owner, field, f"{prefix}expected a tuple of parameter names, got {names!r}") from None
    if bad:
        raise options_error(owner, field, f"{prefix}unknown interior-orientation parameter(s) {bad} "
                                          f"(expected {', '.join(IO_PARAMS)})")
