"""Bundle block adjustment ("svazkové vyrovnání", seed lines 672-731 and 930-1122).

Model
-----
Observation equations (seed 930-945): every measured image point gives two collinearity
equations in *pixels*, through the full camera model of :mod:`engine.geometry.camera` (Brown radial +
decentering, affinity/shear), so self-calibration of any subset of
``f, cx, cy, k1, k2, k3, p1, p2, b1, b2`` per camera is possible.  Further observations,
each with its σ: control points (fixed, weighted, XY-only, Z-only), GNSS camera positions
with a lever arm ``X_GNSS = X0 + R·a`` (seed 964-1038: ``ΔKAM``), INS attitudes, measured
distances (scale bars) and prior interior orientation.

Unknowns: exterior orientation per image (X0 and a rotation increment δ applied as
``R ← R·exp([δ]×)``, which is free of the ω-φ-κ gimbal lock; ω, φ, κ and their σ are reported),
object points, the free IO parameters per camera, optionally the lever arm per camera.

Solver
------
Levenberg-Marquardt with analytic Jacobians, vectorised over observations.  Object points
are eliminated with their 3×3 blocks (the reduced system of the seed, lines 720-731)::

    (N11 − N12 N22⁻¹ N12ᵀ) x1 = n1 − N12 N22⁻¹ n2

``N11`` holds the camera-side unknowns (EO, IO, lever arms, and the few points tied by
distances), ``N22`` is block diagonal.  The reduced system is solved by dense Cholesky when
small and with scipy.sparse (SuperLU) when large; memory grows like the reduced system.

Speed: everything that depends only on the structure (working order of the observations,
per-image row ranges, the observation pairs of every image pair and the flat targets of every
block in the reduced matrix) is built once per problem (:class:`_Layout`); an iteration only
evaluates numbers on planar per-observation arrays: one BLAS product per image for ``N11`` and
the gradient, the Schur blocks ``Σ_p W̃_ip W̃_jpᵀ`` as batched products of gathered rows (or one
symmetric rank-k product of a dense ``W̃`` when most points are seen in most images), and the
residuals of an accepted trial point are reused for the next linearisation.

Statistics: σ0 = √(vᵀPv / r), standard deviations of all parameters (point covariances from the
Schur structure, never inverting the full normal matrix), IO correlations, residuals per
observation, RMS per image, control/check-point tables, Baarda's data snooping (w-test on
normalised residuals, optional iterative removal of the worst blunder).
"""
from __future__ import annotations

from .options import FIXED_SIGMA_M, W_TEST_CRITICAL, BundleOptions, Datum, RobustLoss, SchurMode
from .problem import BundleProblem, build_problem
from .result import BundleResult, SolveInfo
from .solver import solve
from .adjust import bundle_adjust
from .initial import initialize

__all__ = ["BundleOptions", "Datum", "RobustLoss", "SchurMode", "BundleResult", "SolveInfo", "bundle_adjust",
           "BundleProblem", "build_problem", "solve", "W_TEST_CRITICAL", "FIXED_SIGMA_M", "initialize"]
