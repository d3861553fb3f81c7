"""In-memory photogrammetric project: cameras, images, object points, observations.

This is the engine's native data model; :mod:`engine.io.project_csv` reads and writes it as the
project folder (``cameras.csv``, ``images.csv``, ``points.csv``, ``observations.csv``,
optional ``distances.csv``; format in docs/project_format.md).

Angles are radians here; the CSV files hold degrees.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .geometry.camera import Camera
from .geometry.rotation import matrix_from_opk

__all__ = ["Image", "ObjectPoint", "Observation", "Distance", "Project", "ROLES"]

ROLES = ("control", "check", "tie")


@dataclass
class Image:
    """One photo: its camera and (approximate or known) exterior orientation.

    ``X0`` is the projection centre ``(3,)`` or None; ``opk`` = (ω, φ, κ) in radians or None.
    ``sigma_X0`` / ``sigma_opk`` (metres / radians) are GNSS/INS observation std devs or None.
    ``file`` is the photo's path: absolute, or relative to the project folder
    (``Project.path``); the one lookup rule is :func:`engine.workflows.photos.photo_path`
    (docs/project_format.md, "Photo paths").
    """

    id: str
    camera: str
    file: str = ""
    X0: np.ndarray | None = None
    opk: np.ndarray | None = None
    sigma_X0: np.ndarray | None = None
    sigma_opk: np.ndarray | None = None
    #: GNSS-observed position when it differs from the approximate ``X0`` (e.g. SfM centres
    #: transformed to the GPS frame as start values); None = ``X0`` is the observation
    X0_gnss: np.ndarray | None = None
    #: source line in images.csv (for messages), None for an image made in memory
    line: int | None = None

    @property
    def oriented(self) -> bool:
        return self.X0 is not None and self.opk is not None

    def R(self) -> np.ndarray:
        """``world_from_photo`` rotation of this image (requires ``opk``)."""
        if self.opk is None:
            raise ValueError(f"image {self.id!r} has no attitude")
        return matrix_from_opk(*self.opk)

    def to_dict(self) -> dict:
        d = {"id": self.id, "camera": self.camera, "file": self.file}
        for k in ("X0", "opk", "sigma_X0", "sigma_opk"):
            v = getattr(self, k)
            d[k] = None if v is None else [float(a) for a in v]
        return d


@dataclass
class ObjectPoint:
    """An object point: ``XYZ (3,)`` (None for an unknown tie point), σ per axis, role.

    A control point whose σ is None (or 0) for an axis is *fixed* in that axis.  A σ of
    ``inf`` / NaN marks an axis as not observed (XY-only or Z-only control).
    """

    id: str
    XYZ: np.ndarray | None = None
    sigma: np.ndarray | None = None
    role: str = "tie"
    #: approximate values for the axes a control point does not survey (XY-only / Z-only),
    #: filled in by the initialisation; never written to points.csv
    XYZ_approx: np.ndarray | None = None

    def to_dict(self) -> dict:
        return {"id": self.id, "role": self.role,
                "XYZ": None if self.XYZ is None else [float(a) for a in self.XYZ],
                "sigma": None if self.sigma is None else [float(a) for a in self.sigma]}


@dataclass
class Observation:
    """A measured image point: pixel coordinates (u right, v down) and optional σ in px."""

    image: str
    point: str
    uv: np.ndarray
    sigma: np.ndarray | None = None
    line: int | None = None  # source line in observations.csv (for messages)


@dataclass
class Distance:
    """A measured distance between two object points (scale bar)."""

    point1: str
    point2: str
    distance: float
    sigma: float | None = None


@dataclass
class Project:
    """Cameras, images, points and observations keyed by string id (insertion ordered)."""

    cameras: dict[str, Camera] = field(default_factory=dict)
    images: dict[str, Image] = field(default_factory=dict)
    points: dict[str, ObjectPoint] = field(default_factory=dict)
    observations: list[Observation] = field(default_factory=list)
    distances: list[Distance] = field(default_factory=list)
    path: str | None = None

    def camera_of(self, image_id: str) -> Camera:
        return self.cameras[self.images[image_id].camera]

    def observations_of_image(self, image_id: str) -> list[Observation]:
        return [o for o in self.observations if o.image == image_id]

    def observations_of_point(self, point_id: str) -> list[Observation]:
        return [o for o in self.observations if o.point == point_id]

    def image_points(self, image_id: str, roles=("control",)) -> tuple[list[str], np.ndarray, np.ndarray]:
        """Ids, pixel coords ``(N, 2)`` and object coords ``(N, 3)`` of known points seen in an image.

        Only points with the given roles and known XYZ are returned.
        """
        ids, uv, XYZ = [], [], []
        for o in self.observations_of_image(image_id):
            p = self.points.get(o.point)
            if p is None or p.XYZ is None or p.role not in roles:
                continue
            ids.append(o.point)
            uv.append(o.uv)
            XYZ.append(p.XYZ)
        return ids, np.array(uv, dtype=float).reshape(-1, 2), np.array(XYZ, dtype=float).reshape(-1, 3)

    def point_coordinates(self) -> dict[str, np.ndarray]:
        """``{point id: (3,) XYZ [m]}`` of the points with finite coordinates (unknown tie points
        and XY- or Z-only control left out), in project order."""
        out = {}
        for pid, p in self.points.items():
            if p.XYZ is not None and np.all(np.isfinite(p.XYZ)):
                out[pid] = np.asarray(p.XYZ, dtype=float)
        return out

    def image_orientations(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """``{image id: (R (3, 3) world_from_photo, X0 (3,) [m])}`` of the oriented images."""
        return {iid: (im.R(), np.asarray(im.X0, dtype=float)) for iid, im in self.images.items() if im.oriented}

    def fingerprint(self) -> str:
        """SHA-1 (hex) of what an adjustment of the project depends on: the cameras, the images'
        cameras, orientations, GNSS/INS observations and their σ, the points' roles,
        coordinates and σ, the observations with their σ, and the distances.

        Equal projects give equal fingerprints (photo files, the folder and source lines do not
        count); a result tagged with the fingerprint of the project it was computed for is
        recognised as stale once the project changed.
        """
        import hashlib

        def floats(v):
            return None if v is None else [float(a) for a in np.ravel(v)]

        h = hashlib.sha1()
        for iid, im in self.images.items():
            h.update(repr((iid, im.camera, floats(im.X0), floats(im.opk), floats(im.sigma_X0),
                           floats(im.sigma_opk), floats(im.X0_gnss))).encode())
        for pid, p in self.points.items():
            h.update(repr((pid, p.role, floats(p.XYZ), floats(p.sigma))).encode())
        for o in self.observations:
            h.update(repr((o.image, o.point, floats(o.uv), floats(o.sigma))).encode())
        for d in self.distances:
            h.update(repr((d.point1, d.point2, float(d.distance), None if d.sigma is None else float(d.sigma))).encode())
        for c in self.cameras.values():
            h.update(repr(c.to_dict()).encode())
        return h.hexdigest()

    def summary(self) -> dict:
        roles = {r: sum(1 for p in self.points.values() if p.role == r) for r in ROLES}
        return {"cameras": len(self.cameras), "images": len(self.images), "points": len(self.points),
                "observations": len(self.observations), "distances": len(self.distances), **roles}
