"""The result of :func:`engine.adjustment.bundle.bundle_adjust` (:class:`BundleResult`)."""
from __future__ import annotations

from dataclasses import dataclass

from .options import Datum

__all__ = ["BundleResult"]


@dataclass
class BundleResult:
    """Result of :func:`bundle_adjust` (angles in radians; ``to_dict`` gives degrees)."""

    sigma0: float | None
    redundancy: int
    n_observations: int
    n_unknowns: int
    iterations: int
    converged: bool
    reason: str
    initial_cost: float
    final_cost: float
    seconds: float
    datum: Datum
    images: dict
    cameras: dict
    points: dict
    control: list
    check: list
    control_rmse: list | None
    check_rmse: list | None
    image_rms: dict
    residuals: list
    blunders: list
    removed: list
    io_correlation: dict
    warnings: list
    lever_arm: dict

    def to_dict(self) -> dict:
        """JSON-ready dict; ``control`` and ``check`` hold ``residuals`` and ``rmse`` [X, Y, Z]."""
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["datum"] = str(self.datum)
        d["control"] = {"residuals": d.pop("control"), "rmse": d.pop("control_rmse")}
        d["check"] = {"residuals": d.pop("check"), "rmse": d.pop("check_rmse")}
        return d
