"""The synthetic block of the solver-guard tests (tests/test_solver_guards.py, tests/test_fuzz_solvers.py):
a convergent ring (engine.synthetic.blocks.close_range, 6000 × 4000 px, f = 5000 px, camera ``nikon``)
whose first 10 points are control (σ 1 mm), the next 3 check points, the rest tie points."""
from __future__ import annotations

import numpy as np

from engine.synthetic.blocks import close_range


def control_block(seed: int, n_img: int, n_pts: int, tie_xyz: bool = False):
    """The block (with a scale bar P000–P001); tie points keep their approximate coordinates
    when ``tie_xyz``, else have none."""
    p, _, pts = close_range(seed=seed, n_img=n_img, n_pts=n_pts, noise_px=0.3, scale_bar=True)
    for k, (pid, X) in enumerate(pts.items()):
        pt = p.points[pid]
        if k < 10:
            pt.XYZ, pt.role, pt.sigma = X.copy(), "control", np.full(3, 0.001)
        elif k < 13:
            pt.XYZ, pt.role = X.copy(), "check"
        elif not tie_xyz:
            pt.XYZ = None
    return p
