"""A coloured point cloud with normals: what dense matching produces and meshing consumes."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["PointCloud"]


@dataclass
class PointCloud:
    """Points ``xyz`` (N, 3) float64 in object coordinates (metres).

    ``rgb`` (N, 3) uint8 colours, ``normals`` (N, 3) unit normals pointing towards the cameras
    that saw the point, ``n_views`` (N,) number of depth maps that agreed on the point,
    ``sigma`` (N,) an a-priori precision estimate in metres, ``confidence`` (N,) a score in
    [0, 1] of the dense fusion (engine.surface.dense.fuse_depth_maps: views, depth agreement,
    photometric agreement); all optional (None).
    """

    xyz: np.ndarray
    rgb: np.ndarray | None = None
    normals: np.ndarray | None = None
    n_views: np.ndarray | None = None
    sigma: np.ndarray | None = field(default=None)
    confidence: np.ndarray | None = field(default=None)

    def __post_init__(self):
        self.xyz = np.asarray(self.xyz, dtype=np.float64).reshape(-1, 3)
        n = len(self.xyz)
        if self.rgb is not None:
            self.rgb = np.asarray(self.rgb).reshape(n, 3).astype(np.uint8)
        if self.normals is not None:
            self.normals = np.asarray(self.normals, dtype=np.float64).reshape(n, 3)
        if self.n_views is not None:
            self.n_views = np.asarray(self.n_views).reshape(n).astype(np.int32)
        if self.sigma is not None:
            self.sigma = np.asarray(self.sigma, dtype=np.float64).reshape(n)
        if self.confidence is not None:
            self.confidence = np.asarray(self.confidence, dtype=np.float64).reshape(n)

    def __len__(self) -> int:
        return len(self.xyz)

    def subset(self, mask) -> "PointCloud":
        """The points selected by a boolean mask or index array."""
        pick = lambda a: None if a is None else a[mask]  # noqa: E731
        return PointCloud(self.xyz[mask], pick(self.rgb), pick(self.normals), pick(self.n_views), pick(self.sigma),
                          pick(self.confidence))

    def to_dict(self) -> dict:
        """Summary for JSON (not the points): count, bounds, which attributes are present."""
        lo = self.xyz.min(axis=0).tolist() if len(self) else None
        hi = self.xyz.max(axis=0).tolist() if len(self) else None
        return {"points": len(self), "bounds_min": lo, "bounds_max": hi,
                "rgb": self.rgb is not None, "normals": self.normals is not None}
