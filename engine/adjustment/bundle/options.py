"""Options of the bundle adjustment (:class:`BundleOptions`) and its constants."""
from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["BundleOptions", "W_TEST_CRITICAL", "FIXED_SIGMA_M"]

#: two-sided critical value of Baarda's w-test, α0 = 0.1 % (normal distribution)
W_TEST_CRITICAL = 3.29
#: σ used for coordinates that are "fixed" inside a partially constrained control point
FIXED_SIGMA_M = 1e-6


@dataclass
class BundleOptions:
    """Options of :func:`bundle_adjust`.

    self_calibrate : IO parameter names to estimate, for every camera (tuple) or per camera
        id (dict id → tuple).
    io_prior_sigma : optional σ per IO parameter name; estimated parameters with a σ here get a
        prior observation of their initial value.
    datum : ``"auto"`` (control if there is any, else GNSS, else error), ``"control"``,
        ``"free"`` (inner constraints on the projection centres and attitudes), ``"fixed_image"``
        (EO of ``fixed_image`` fixed and the largest base component to ``scale_image`` fixed —
        the "dependent relative orientation" datum), ``"none"`` (no datum: pure minimisation,
        e.g. BAL problems; no parameter precision).
    robust : ``"none"``, ``"huber"`` or ``"cauchy"`` on the normalised image residual
        (``robust_scale`` in units of σ).
    snoop : Baarda data snooping (w-test).  With ``remove_blunders`` the worst observation with
        |w| > ``w_critical`` is removed and the block re-adjusted, up to ``max_removed``.
    """

    self_calibrate: tuple | dict = ()
    io_prior_sigma: dict = field(default_factory=dict)
    image_sigma_px: float = 1.0
    datum: str = "auto"
    fixed_image: str | None = None
    scale_image: str | None = None
    use_gnss: bool = True
    use_ins: bool = True
    lever_arm: dict | None = None  # camera id → (3,) lever arm in the photo frame [m]
    estimate_lever_arm: bool = False
    robust: str = "none"
    robust_scale: float = 3.0
    snoop: bool = False
    remove_blunders: bool = False
    w_critical: float = W_TEST_CRITICAL
    max_removed: int = 20
    max_iterations: int = 100
    tol: float = 1e-10
    dense_limit: int = 4000
    compute_covariance: bool = True
    progress: object = None  # callable(fraction, message) -> bool (False = cancel)
