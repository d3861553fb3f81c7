"""Triangle meshes from dense point clouds (Poisson) and from DSM grids (2.5D).

The SfM/IBMR workflow of the course (seed 1501-1513) goes sparse cloud → orientation → dense
cloud → *mesh (TIN)* → texture → DSM/orthophoto.  This module is the mesh step:

:func:`mesh_from_cloud`
    1. **Region of interest** (``roi``, a world box; :func:`engine.surface.mesh_clean.roi_from_points`
       makes one from the control points or the sparse cloud): the cloud is cropped to it.
       **Poisson surface reconstruction** (Kazhdan's screened Poisson, through
       ``pycolmap.poisson_meshing``) of the oriented points.  The cloud is shifted to a local
       origin and written as a float32 PLY, so survey coordinates keep their precision; the
       mesh is shifted back (float64).  The octree depth is chosen from the point spacing
       unless given.
    2. **ROI crop** of the mesh: faces with a vertex outside the box are removed (not clipped).
    3. **Distance trim**: Poisson returns a *closed* surface that balloons far away from the
       data where there are no points (behind a facade, around the borders of a terrain
       patch).  Every face with a vertex or its centroid farther than
       ``trim_factor · max(spacing, cell / 2)`` from its ``trim_neighbours``-th nearest input
       point is removed (the k-th rather than the nearest neighbour, so that single outliers
       do not keep balloon faces alive).
       ``spacing`` is the mean point spacing, estimated from the distance ``r_k`` to the
       ``k = 8``-th neighbour: ``spacing = r_k · sqrt(π / k)`` (for points on a surface
       ``k ≈ π r_k² / spacing²``).
    4. **Density trim**: the support of a face is the number of points within
       ``r = density_radius_factor · max(spacing, cell / 2)`` of its centroid (≈ π r² / spacing²
       ≈ 12 on a sampled surface, half that on its border); faces with a support below
       ``min_density_fraction`` × the median support are removed — the membranes Poisson
       stretches over gaps in the data, close to *some* points but with few around them.
    5. **Flaps**: faces with an edge longer than ``max_edge_factor`` × the median edge length
       (coarse octree cells where there were no points, bridges across silhouettes), then up
       to ``strip_iterations`` rounds of removing one-face-wide strips (faces whose three
       vertices are on the open boundary) that such a cut leaves.
    6. **Small components**: connected pieces (faces sharing a vertex) with fewer than
       ``max(min_component_faces, min_component_fraction · F, min_component_of_largest ·
       largest)`` faces are removed (floating blobs around outliers, islands left by the
       trims); the largest is always kept.
    7. **Normals**: consistent winding, then each component is flipped if the majority of its
       face normals disagree with the normals of the nearest input points (which point
       towards the cameras).
    8. **Holes**: boundary loops of at most ``max_hole_edges`` edges are filled (a fan around
       the loop centroid, wound like the faces around it); a loop whose fill would cover more
       than 10 % of its component is an outer border and stays open
       (:func:`engine.surface.mesh_clean.fill_holes`).
    9. **Decimation** to ``target_faces`` by quadric edge collapse (``fast_simplification``
       through :meth:`trimesh.Trimesh.simplify_quadric_decimation`).
    10. **Colours**: per-vertex mean colour of the 4 nearest input points.
    11. **Quality numbers** (``MeshResult.stats``): components, floating components, open
        boundary edges and length, area (:func:`engine.surface.quality.mesh_report`), the
        distances mesh → cloud and cloud → mesh (p50 / p90 / p95) and the share of the cloud
        within 2 spacings of the mesh (:func:`engine.surface.quality.mesh_cloud_distances`).

:func:`mesh_from_dem`
    A 2.5D TIN from a north-up height grid (:class:`engine.geometry.collinearity.DEM`): one vertex per
    (strided) cell centre at exactly the grid height, two triangles per complete quad, one
    triangle where exactly one corner is no-data; cells with no data are skipped.
"""
from __future__ import annotations

import math
import os
import tempfile
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..progress import report as report_progress
from ..errors import DegenerateGeometryError, InputError, TooFewPointsError
from ..options import check as _check, check_int, check_real, is_int, is_real
from ..pointcloud import PointCloud
from .mesh_clean import points_in_box, roi_box
from .quality import face_components, mesh_cloud_distances, mesh_report

__all__ = ["MeshOptions", "MeshResult", "mesh_from_cloud", "mesh_summary", "mesh_report_line", "mesh_from_dem", "EmptyMeshError", "MAX_FACES",
           "poisson_faces_estimate",
           "point_spacing", "clean_mesh", "decimate"]

#: default largest mesh [faces] (``MeshOptions.max_faces``; ``pglab mesh --max-faces``)
MAX_FACES = 50_000_000


class EmptyMeshError(DegenerateGeometryError):
    """Meshing (or cleaning) left no faces: the points do not describe a surface."""


@dataclass
class MeshOptions:
    """Options of :func:`mesh_from_cloud`.

    Attributes
    ----------
    voxel_size : float or None
        Down-sample the cloud to one point per voxel of this edge before meshing
        (:func:`engine.surface.dense.voxel_downsample`; object units).
    depth : int or None
        Poisson octree depth; None = automatic: the cell size ``1.1 · extent / 2^depth``
        closest to ``cell_factor · spacing``, clipped to ``[min_depth, max_depth]``.
    cell_factor : float
        Target octree cell size in units of the point spacing (automatic depth).
    min_depth, max_depth : int
    point_weight : float
        Screening weight of the points in the Poisson equation (pycolmap default 1).
    poisson_trim : float
        pycolmap's own density trim (SurfaceTrimmer); 0 = off (we trim by distance).
    trim_factor : float
        Faces farther than ``trim_factor · max(spacing, cell / 2)`` from their
        ``trim_neighbours``-th nearest input point are removed.
    trim_neighbours : int
    min_component_faces : int
    min_component_fraction : float
        Components smaller than ``max(min_component_faces, min_component_fraction · F,
        min_component_of_largest · largest)`` faces are removed.
    target_faces : int or None
        Decimate to this face count (None = keep Poisson's resolution).
    colors : bool
        Transfer vertex colours from the cloud (when it has ``rgb``).
    num_threads : int
        Threads for Poisson (-1 = all).
    roi : ((xmin, ymin, zmin), (xmax, ymax, zmax)) or None
        Region of interest, a world box (float64): the cloud is cropped to it before Poisson
        and faces with a vertex outside are removed after.
    density_radius_factor, min_density_fraction : float
        Density trim (step 4): faces with fewer points within ``density_radius_factor ·
        max(spacing, cell / 2)`` than ``min_density_fraction`` × the median are removed (0 = off).
    max_edge_factor : float or None
        Flaps (step 5): faces with an edge longer than this × the median edge length are
        removed (None = off; then no strip removal either).
    strip_iterations : int
        Flaps: rounds of removing one-face-wide strips after the long-edge cut.
    min_component_of_largest : float
        Components below this fraction of the largest one are removed (step 6); also the
        limit of ``floating_components`` in the report.
    max_hole_edges : int
        Holes of at most this many boundary edges are filled (step 8; 0 = none).
    quality_samples : int
        Points sampled on the mesh / cloud points measured for the quality numbers (0 = skip).
    """

    depth: int | None = None          #: Poisson octree depth (None = from the point spacing)
    cell_factor: float = 1.5          #: automatic depth: octree cell ≈ cell_factor × point spacing
    min_depth: int = 5                #: automatic depth: smallest depth
    max_depth: int = 11               #: automatic depth: largest depth
    point_weight: float = 1.0         #: screening weight of the points
    poisson_trim: float = 0.0         #: pycolmap's own density trim (0 = off)
    trim_factor: float = 2.5          #: faces farther than this × spacing from the points are removed
    trim_neighbours: int = 4          #: the k-th nearest point measures that distance
    min_component_faces: int = 50     #: smaller connected pieces are removed ...
    min_component_fraction: float = 0.01  #: ... as are pieces below this fraction of all faces
    target_faces: int | None = None   #: decimate to this face count (None = keep)
    colors: bool = True               #: vertex colours from the cloud's rgb
    num_threads: int = -1             #: Poisson threads (-1 = all)
    voxel_size: float | None = None   #: voxel down-sampling of the cloud before meshing [object units] (None = off)
    max_faces: int = MAX_FACES        #: largest mesh allowed [faces] (target, Poisson estimate, 2.5D mesh)
    #: region of interest, world box ((xmin, ymin, zmin), (xmax, ymax, zmax)) float64 [object units]:
    #: the cloud is cropped to it before Poisson, faces with a vertex outside are removed after
    #: (None = no crop; :func:`engine.surface.mesh_clean.roi_from_points` makes one)
    roi: tuple | None = None
    #: density trim: support radius = this × max(spacing, cell / 2) (points counted around each face)
    density_radius_factor: float = 2.0
    #: density trim: faces with fewer points than this × the median support are removed (0 = off)
    min_density_fraction: float = 0.1
    #: flaps: faces with an edge longer than this × the median edge length are removed (None = off)
    max_edge_factor: float | None = 5.0
    #: flaps: rounds of removing one-face-wide strips (faces with three boundary vertices) after the cut
    strip_iterations: int = 3
    #: components smaller than this fraction of the largest component are removed (floating pieces)
    min_component_of_largest: float = 0.05
    #: holes whose boundary loop has at most this many edges are filled (0 = none); outer borders never
    max_hole_edges: int = 50
    #: quality numbers: points sampled on the mesh and cloud points measured (0 = no quality numbers)
    quality_samples: int = 20000

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        if self.roi is not None:
            d["roi"] = np.asarray(self.roi, float).tolist()
        return d

    def validate(self) -> None:
        """Raise ``InputError("<mesh options>", None, field, problem)`` for a bad value (wrong
        type, NaN, ±inf, out of range) and for a mesh estimated larger than :attr:`max_faces`."""
        def check(cond, name, problem):
            _check(cond, "mesh options", name, problem)

        def real(name, lo, lo_open=True):
            check_real(self, "mesh options", name, lo, lo_open=lo_open)

        check(is_int(self.max_faces) and self.max_faces >= 1, "max_faces",
              f"{self.max_faces!r}: must be an integer ≥ 1")
        check(self.depth is None or (is_int(self.depth) and 1 <= self.depth <= 16), "depth",
              f"{self.depth}: must be 1 to 16 (or None for automatic)")
        check(is_int(self.min_depth) and is_int(self.max_depth) and 1 <= self.min_depth <= self.max_depth <= 16,
              "min_depth", f"need 1 ≤ min_depth ≤ max_depth ≤ 16 (got {self.min_depth}, {self.max_depth})")
        real("cell_factor", 0)
        real("point_weight", 0, lo_open=False)
        real("poisson_trim", 0, lo_open=False)
        real("trim_factor", 0)
        check(is_int(self.trim_neighbours) and self.trim_neighbours >= 1, "trim_neighbours",
              f"{self.trim_neighbours}: must be ≥ 1")
        check(is_int(self.min_component_faces) and self.min_component_faces >= 0, "min_component_faces",
              f"{self.min_component_faces!r}: must be an integer ≥ 0")
        check(is_real(self.min_component_fraction) and 0 <= self.min_component_fraction <= 1,
              "min_component_fraction", f"{self.min_component_fraction!r}: must be in [0, 1]")
        check(self.target_faces is None or (is_int(self.target_faces) and self.target_faces >= 1), "target_faces",
              f"{self.target_faces}: must be ≥ 1 (or None to keep every face)")
        check(self.target_faces is None or self.target_faces <= self.max_faces, "target_faces",
              f"{self.target_faces} faces > max_faces {self.max_faces}: raise max_faces to allow such a mesh")
        if self.depth is not None:
            est = poisson_faces_estimate(self.depth)
            check(est <= self.max_faces, "depth",
                  f"a Poisson mesh of depth {self.depth} may have about {est:.3g} faces > max_faces "
                  f"{self.max_faces}: lower the depth or raise max_faces")
        check(is_int(self.num_threads) and (self.num_threads == -1 or 1 <= self.num_threads <= 1024), "num_threads",
              f"{self.num_threads!r}: must be -1 (all) or 1 to 1024")
        check(self.voxel_size is None or (is_real(self.voxel_size) and math.isfinite(self.voxel_size)
                                          and self.voxel_size > 0), "voxel_size",
              f"{self.voxel_size}: must be > 0 (or None for no down-sampling)")
        roi_box(self.roi)
        real("density_radius_factor", 0)
        check_real(self, "mesh options", "min_density_fraction", 0, 1)
        check_real(self, "mesh options", "max_edge_factor", 1, lo_open=True, none=True)
        check_int(self, "mesh options", "strip_iterations", 0, 100)
        check_real(self, "mesh options", "min_component_of_largest", 0, 1)
        check_int(self, "mesh options", "max_hole_edges", 0)
        check_int(self, "mesh options", "quality_samples", 0)


def poisson_faces_estimate(depth: int) -> float:
    """Upper estimate of the faces of a Poisson mesh of octree ``depth``: a surface crossing the
    whole octree cube, ``2 · 4^depth`` triangles (two per finest cell of a plane through it)."""
    return 2.0 * 4.0 ** int(depth)


@dataclass
class MeshResult:
    """A mesh and its statistics.

    ``mesh`` is a :class:`trimesh.Trimesh` in object coordinates (float64); vertex colours (if
    any) are in ``mesh.visual.vertex_colors``.  ``stats`` holds counts per stage and timings.
    """

    mesh: object = field(repr=False)
    stats: dict = field(default_factory=dict)

    @property
    def vertices(self) -> np.ndarray:
        return np.asarray(self.mesh.vertices)

    @property
    def faces(self) -> np.ndarray:
        return np.asarray(self.mesh.faces)

    @property
    def vertex_colors(self) -> np.ndarray | None:
        vis = getattr(self.mesh, "visual", None)
        if vis is None or getattr(vis, "kind", None) != "vertex":
            return None
        return np.asarray(vis.vertex_colors)[:, :3]

    def to_dict(self) -> dict:
        d = {"vertices": int(len(self.mesh.vertices)), "faces": int(len(self.mesh.faces))}
        if len(self.mesh.vertices):
            d["bounds_min"] = np.asarray(self.mesh.vertices).min(0).tolist()
            d["bounds_max"] = np.asarray(self.mesh.vertices).max(0).tolist()
        d.update(self.stats)
        return d




def point_spacing(xyz, k: int = 8, sample: int = 20000, seed: int = 0) -> float:
    """Mean spacing of points on a surface: ``r_k · sqrt(π / k)`` (median over a sample)."""
    xyz = np.asarray(xyz, float)
    if len(xyz) <= k:
        raise TooFewPointsError(f"{len(xyz)} points: at least {k + 1} are needed to estimate the spacing")
    from scipy.spatial import cKDTree
    tree = cKDTree(xyz)
    rng = np.random.default_rng(seed)
    q = xyz if len(xyz) <= sample else xyz[rng.choice(len(xyz), sample, replace=False)]
    d, _ = tree.query(q, k=k + 1)
    rk = float(np.median(d[:, k]))
    if not rk > 0:
        raise DegenerateGeometryError("all points coincide: the point spacing is zero")
    return rk * math.sqrt(math.pi / k)


def _local_origin(xyz) -> np.ndarray:
    """A round origin near the centre of the points (float32 keeps ~1e-7 relative)."""
    c = 0.5 * (xyz.min(0) + xyz.max(0))
    ext = float(np.max(xyz.max(0) - xyz.min(0)))
    step = 10.0 ** math.floor(math.log10(max(ext, 1e-6)))
    return np.round(c / step) * step


def _auto_depth(extent: float, spacing: float, opt: MeshOptions) -> int:
    target = opt.cell_factor * spacing
    d = int(round(math.log2(max(1.1 * extent / target, 1.0))))
    return int(min(max(d, opt.min_depth), opt.max_depth))


def _run_poisson(xyz_local, normals, depth, opt: MeshOptions):
    import pycolmap
    from ..io.ply import read_mesh_ply, write_ply

    with tempfile.TemporaryDirectory(prefix="pglab_poisson_") as tmp:
        src = os.path.join(tmp, "points.ply")
        dst = os.path.join(tmp, "mesh.ply")
        write_ply(src, PointCloud(xyz_local, None, normals), coord_dtype="float32")
        po = pycolmap.PoissonMeshingOptions()
        po.depth = int(depth)
        po.point_weight = float(opt.point_weight)
        po.trim = float(opt.poisson_trim)
        po.color = False
        po.num_threads = int(opt.num_threads)
        pycolmap.poisson_meshing(src, dst, po)
        if not os.path.exists(dst):
            raise EmptyMeshError("Poisson reconstruction wrote no mesh")
        m = read_mesh_ply(dst)
    return m.vertices, m.faces


def clean_mesh(vertices, faces, points, point_normals, max_dist: float, options: MeshOptions | None = None,
               tree=None, roi=None):
    """The cleaning steps 2-8 of the module docstring on a Poisson mesh.

    Parameters
    ----------
    vertices : (M, 3) float
    faces : (K, 3) int
    points : (N, 3) float
        The cloud the mesh was made from (same frame).
    point_normals : (N, 3) float or None
        Its unit normals (towards the cameras), for the orientation of the components.
    max_dist : float
        Distance trim: faces farther than this from their ``trim_neighbours``-th nearest point go
        (the support radius of the density trim is ``density_radius_factor / trim_factor`` of it).
    options : MeshOptions
    tree : scipy.spatial.cKDTree of ``points``, optional
    roi : (2, 3) float or None
        World box; faces with a vertex outside are removed.

    Returns
    -------
    mesh : trimesh.Trimesh
    stats : dict
        ``faces_poisson`` and ``faces_removed_<step>`` of every step (``roi``, ``far``,
        ``density``, ``long_edges``, ``strips``, ``components``), ``components_removed``,
        ``components_flipped``, ``holes_filled``, ``holes_left``, ``faces_added_holes``.
    """
    import trimesh
    from scipy.spatial import cKDTree

    from . import mesh_clean as mc

    opt = options or MeshOptions()
    V = np.asarray(vertices, float)
    F = np.asarray(faces, np.int64)
    tree = tree if tree is not None else cKDTree(points)
    stats = {"faces_poisson": int(len(F))}

    def apply(keep, name):
        nonlocal F
        stats[f"faces_removed_{name}"] = int((~keep).sum())
        F = F[keep]

    # 2. region of interest
    box = mc.roi_box(roi)
    apply(mc.faces_in_box(V, F, box) if box is not None else np.ones(len(F), bool), "roi")
    # 3. distance trim
    k = int(min(max(opt.trim_neighbours, 1), len(points)))

    def kth(Q):
        d, _ = tree.query(Q, k=[k], distance_upper_bound=max_dist * 1.0001)
        return d[:, 0]

    if len(F):
        dv = kth(V)
        far_v = ~np.isfinite(dv) | (dv > max_dist)
        dc = kth(V[F].mean(axis=1))
        apply(~far_v[F].any(axis=1) & np.isfinite(dc) & (dc <= max_dist), "far")
    else:
        stats["faces_removed_far"] = 0
    if len(F) == 0:
        raise EmptyMeshError(f"no face of the Poisson surface lies within {max_dist:.4g} of the points"
                             + (" and inside the region of interest" if box is not None else ""))
    # 4. density trim
    radius = max_dist * opt.density_radius_factor / opt.trim_factor
    keep, support = mc.support_keep(V, F, tree, radius, opt.min_density_fraction)
    stats["density_radius_m"] = float(radius)
    stats["density_median_support"] = float(np.median(support))
    apply(keep, "density")
    # 5. flaps: long edges, then one-face-wide strips
    keep, counts = mc.flap_keep(V, F, opt.max_edge_factor or 0.0, opt.strip_iterations if opt.max_edge_factor else 0)
    stats["faces_removed_long_edges"] = counts["long_edges"]
    stats["faces_removed_strips"] = counts["strips"]
    F = F[keep]
    # 6. small components (after every removal: the cuts leave islands)
    keep, n_removed = mc.component_keep(F, opt.min_component_faces, opt.min_component_fraction,
                                        opt.min_component_of_largest, len(V))
    apply(keep, "components")
    stats["components_removed"] = n_removed
    if len(F) == 0:
        raise EmptyMeshError("cleaning removed every face of the Poisson surface")
    mesh = trimesh.Trimesh(V, F, process=True, validate=False)
    mesh.remove_unreferenced_vertices()
    # 7. normals: consistent winding per component, then towards the cloud's normals
    trimesh.repair.fix_winding(mesh)
    labels = face_components(mesh.faces, len(mesh.vertices))
    flipped = 0
    F = np.asarray(mesh.faces).copy()
    if point_normals is not None:
        _, nn = tree.query(mesh.triangles_center, k=1)
        agree = np.einsum("ij,ij->i", mesh.face_normals, point_normals[nn]) >= 0
        for lab in np.unique(labels):
            sel = labels == lab
            if agree[sel].mean() < 0.5:
                F[sel] = F[sel][:, ::-1]
                flipped += 1
    stats["components_flipped"] = flipped
    # 8. small holes
    V2, F2, counts = mc.fill_holes(np.asarray(mesh.vertices), F, opt.max_hole_edges)
    stats.update(holes_filled=counts["holes_filled"], holes_left=counts["holes_left"],
                 faces_added_holes=counts["faces_added"])
    mesh = trimesh.Trimesh(V2, F2, process=False)
    stats["components"] = int(labels.max() + 1) if len(labels) else 0
    return mesh, stats


def decimate(mesh, target_faces: int):
    """Quadric decimation to ``target_faces`` (no-op if the mesh is already smaller)."""
    import trimesh

    if target_faces is None or len(mesh.faces) <= target_faces:
        return mesh
    if target_faces < 4:
        raise InputError("<options>", None, "target_faces", f"{target_faces}: must be at least 4")
    out = mesh.simplify_quadric_decimation(face_count=int(target_faces))
    out = trimesh.Trimesh(np.asarray(out.vertices, float), np.asarray(out.faces), process=True)
    out.remove_unreferenced_vertices()
    return out


def _transfer_colors(mesh, tree, rgb, k=4):
    _, nn = tree.query(mesh.vertices, k=min(k, len(rgb)))
    nn = nn.reshape(len(mesh.vertices), -1)
    c = rgb[nn].astype(float).mean(axis=1)
    rgba = np.concatenate([np.round(c).astype(np.uint8), np.full((len(c), 1), 255, np.uint8)], axis=1)
    mesh.visual.vertex_colors = rgba


def mesh_from_cloud(cloud: PointCloud, options: MeshOptions | None = None,
                    progress: Callable[[float, str], bool | None] | None = None, roi=None) -> MeshResult:
    """Poisson mesh of an oriented point cloud, cleaned and decimated (see the module docstring).

    Parameters
    ----------
    cloud : PointCloud
        Points ``(N, 3)`` with unit ``normals`` (required; they point towards the cameras).
    options : MeshOptions
    progress : callable(fraction, message) → bool or None
        Returning False cancels (:class:`engine.errors.Cancelled`).
    roi : ((xmin, ymin, zmin), (xmax, ymax, zmax)) or None
        Region of interest (world box); given, it replaces ``options.roi``.

    Returns
    -------
    MeshResult
        ``stats``: the counts of every cleaning step (:func:`clean_mesh`), the mesh report of
        the result (:func:`engine.surface.quality.mesh_report`: ``components``,
        ``floating_components``, ``open_boundary_edges``, ``open_boundary_length_m``,
        ``area_m2`` …) and the quality against the cloud
        (:func:`engine.surface.quality.mesh_cloud_distances`: ``mesh_to_cloud_m``,
        ``cloud_to_mesh_m`` {p50, p90, p95}, ``cloud_within_2_spacing``).

    Raises
    ------
    InputError
        The cloud has no normals; a bad option or ``roi``.
    TooFewPointsError, EmptyMeshError
    """
    opt = options or MeshOptions()
    opt.validate()
    box = roi_box(roi if roi is not None else opt.roi, "mesh options" if roi is None else "roi", "roi")
    t0 = time.perf_counter()
    n_cloud = len(cloud.xyz)
    if box is not None:
        cloud = cloud.subset(points_in_box(cloud.xyz, box))
    n_roi = len(cloud.xyz)
    if opt.voxel_size:
        from .dense import voxel_downsample
        cloud = voxel_downsample(cloud, opt.voxel_size)
    xyz = np.asarray(cloud.xyz, float)
    if cloud.normals is None:
        raise InputError("<cloud>", None, "normals", "Poisson meshing needs oriented point normals")
    if len(xyz) < 20:
        raise TooFewPointsError(f"{len(xyz)} points{' inside the region of interest' if box is not None else ''}: "
                                f"Poisson meshing needs at least 20")
    nrm = np.asarray(cloud.normals, float)
    ok = np.all(np.isfinite(xyz), axis=1) & np.all(np.isfinite(nrm), axis=1) & (np.linalg.norm(nrm, axis=1) > 0)
    xyz, nrm = xyz[ok], nrm[ok]
    rgb = None if cloud.rgb is None else np.asarray(cloud.rgb)[ok]
    nrm = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    report_progress(progress, 0.0, f"meshing {len(xyz)} points")
    spacing = point_spacing(xyz)
    extent = float(np.max(xyz.max(0) - xyz.min(0)))
    depth = int(opt.depth) if opt.depth is not None else _auto_depth(extent, spacing, opt)
    cell = 1.1 * extent / 2 ** depth
    origin = _local_origin(xyz)
    report_progress(progress, 0.02, f"Poisson reconstruction, depth {depth} (cell {cell:.4g} m)")
    t1 = time.perf_counter()
    V, F = _run_poisson(xyz - origin, nrm, depth, opt)
    t_poisson = time.perf_counter() - t1
    V = V.astype(np.float64) + origin
    if len(F) == 0:
        raise EmptyMeshError("Poisson reconstruction returned an empty mesh")
    report_progress(progress, 0.6, f"cleaning {len(F)} faces")
    t1 = time.perf_counter()
    from scipy.spatial import cKDTree
    tree = cKDTree(xyz)
    max_dist = opt.trim_factor * max(spacing, 0.5 * cell)
    mesh, stats = clean_mesh(V, F, xyz, nrm, max_dist, opt, tree, box)
    t_clean = time.perf_counter() - t1
    stats["faces_cleaned"] = int(len(mesh.faces))
    t1 = time.perf_counter()
    if opt.target_faces is not None and len(mesh.faces) > opt.target_faces:
        report_progress(progress, 0.8, f"decimating {len(mesh.faces)} → {opt.target_faces} faces")
        mesh = decimate(mesh, opt.target_faces)
    t_dec = time.perf_counter() - t1
    if opt.colors and rgb is not None:
        _transfer_colors(mesh, tree, rgb)
    t1 = time.perf_counter()
    Vm, Fm = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    stats.update({k: v for k, v in mesh_report(Vm, Fm, opt.min_component_of_largest).items()
                  if k not in ("vertices", "faces")})
    if opt.quality_samples:
        report_progress(progress, 0.9, "quality: mesh against the cloud")
        q = mesh_cloud_distances(Vm, Fm, xyz, n=opt.quality_samples, tol=2.0 * spacing)
        stats.update(mesh_to_cloud_m=q["mesh_to_cloud_m"], cloud_to_mesh_m=q["cloud_to_mesh_m"],
                     cloud_within_2_spacing=q["cloud_within_tol"], quality_samples=q["samples"])
    stats.update({"cloud_points": int(n_cloud), "points_in_roi": int(n_roi), "points": int(len(xyz)),
                  "points_dropped_invalid": int((~ok).sum()), "spacing_m": spacing,
                  "depth": depth, "cell_m": cell, "trim_distance_m": max_dist, "origin": origin.tolist(),
                  "roi": None if box is None else box.tolist(),
                  "time_poisson_s": t_poisson, "time_clean_s": t_clean, "time_decimate_s": t_dec,
                  "time_quality_s": time.perf_counter() - t1, "time_total_s": time.perf_counter() - t0})
    report_progress(progress, 1.0, f"mesh: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces, "
                                   f"{stats['components']} component(s), {stats['holes_filled']} hole(s) filled")
    return MeshResult(mesh=mesh, stats=stats)


def mesh_report_line(r: dict) -> str:
    """One line of a mesh report ``r`` (:func:`engine.surface.quality.mesh_report`, or the mesh
    stats that contain it): components, floating pieces, open boundary, area."""
    return (f"{r['components']} component(s) ({r['floating_components']} floating), "
            f"{r['open_boundary_edges']} open boundary edges ({r['open_boundary_length_m']:.4g} m), "
            f"area {r['area_m2']:.5g} m²")


def mesh_summary(d: dict) -> list[str]:
    """The cleaning and quality lines of a mesh from its stats ``d`` (:attr:`MeshResult.stats`):
    what ``pglab mesh`` prints and the add-on reports."""
    steps = ", ".join(f"{k[len('faces_removed_'):].replace('_', ' ')} {d[k]}" for k in d
                      if k.startswith("faces_removed_"))
    L = [f"  cleaning: faces removed: {steps}; {d.get('holes_filled', 0)} hole(s) filled "
         f"({d.get('holes_left', 0)} loop(s) left open)",
         "  " + mesh_report_line(d)]
    if d.get("mesh_to_cloud_m"):
        mc, cm = d["mesh_to_cloud_m"], d["cloud_to_mesh_m"]
        L.append(f"  mesh → cloud [m]: p50 {mc['p50']:.3g}, p90 {mc['p90']:.3g}, p95 {mc['p95']:.3g}; "
                 f"cloud → mesh: p50 {cm['p50']:.3g}, p90 {cm['p90']:.3g}, p95 {cm['p95']:.3g}; "
                 f"{100 * d['cloud_within_2_spacing']:.1f} % of the cloud within 2 spacings")
    return L


def mesh_from_dem(dem, step: int = 1, colors=None, max_faces: int = MAX_FACES) -> MeshResult:
    """2.5D triangle mesh of a height grid (:class:`engine.geometry.collinearity.DEM`).

    Vertices at the centres of every ``step``-th cell (``X = x_min + (c + 0.5)·dx``,
    ``Y = y_max − (r + 0.5)·dy``, ``Z = z[r, c]`` exactly); each quad of valid corners gives two
    triangles (split along the diagonal with the smaller height difference), a quad with
    exactly one no-data corner gives one triangle; normals point up (+Z).

    Parameters
    ----------
    dem : DEM
    step : int
        Stride in cells (1 = every cell).
    colors : (H, W, 3) uint8 array or None
        Optional colour raster on the same grid (e.g. an orthophoto), sampled at the vertices.
    max_faces : int
        Largest mesh allowed: ``2 · (rows − 1) · (cols − 1)`` of the sampled grid is estimated
        first and a larger mesh refused (``InputError`` naming ``max_faces``).
    """
    import trimesh

    if not is_int(step) or step < 1:
        raise InputError("<options>", None, "step", f"{step!r}: must be a positive integer")
    step = int(step)
    if np.ndim(dem.z) != 2:
        raise InputError("<dem>", None, "z", f"expected a 2-D grid, got shape {np.shape(dem.z)}")
    est = 2.0 * max(0, -(-dem.z.shape[0] // step) - 1) * max(0, -(-dem.z.shape[1] // step) - 1)
    if not (is_int(max_faces) and est <= max_faces):
        raise InputError("<options>", None, "max_faces",
                         f"the 2.5D mesh of a {dem.z.shape[0]} × {dem.z.shape[1]} grid at step {step} has up to "
                         f"{est:.3g} faces > {max_faces}: raise the step or max_faces")
    z = np.asarray(dem.z, float)
    rows = np.arange(0, z.shape[0], step)
    cols = np.arange(0, z.shape[1], step)
    zs = z[np.ix_(rows, cols)]
    nr, nc = zs.shape
    valid = np.isfinite(zs)
    if nr < 2 or nc < 2 or valid.sum() < 3:
        raise EmptyMeshError(f"the grid ({nr} × {nc} samples, {int(valid.sum())} valid) is too small for a mesh")
    C, Rr = np.meshgrid(cols, rows)
    X = dem.x_min + (C + 0.5) * dem.dx
    Y = dem.y_max - (Rr + 0.5) * dem.dy
    idx = np.arange(nr * nc).reshape(nr, nc)
    # quad corners: a = (r, c), b = (r, c+1), c = (r+1, c), d = (r+1, c+1); rows go south (−Y)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    va, vb, vc, vd = valid[:-1, :-1], valid[:-1, 1:], valid[1:, :-1], valid[1:, 1:]
    za, zb, zc, zd = zs[:-1, :-1], zs[:-1, 1:], zs[1:, :-1], zs[1:, 1:]
    full = va & vb & vc & vd
    with np.errstate(invalid="ignore"):
        diag_ad = np.abs(za - zd) <= np.abs(zb - zc)
    # counter-clockwise seen from above (+Z): a(NW) → c(SW) → d(SE), a → d → b, …
    tris = []
    m = full & diag_ad
    tris += [np.stack([a[m], c[m], d[m]], -1), np.stack([a[m], d[m], b[m]], -1)]
    m = full & ~diag_ad
    tris += [np.stack([a[m], c[m], b[m]], -1), np.stack([b[m], c[m], d[m]], -1)]
    n_valid = va.astype(int) + vb + vc + vd
    three = n_valid == 3
    m = three & ~va
    tris.append(np.stack([b[m], c[m], d[m]], -1))
    m = three & ~vb
    tris.append(np.stack([a[m], c[m], d[m]], -1))
    m = three & ~vc
    tris.append(np.stack([a[m], d[m], b[m]], -1))
    m = three & ~vd
    tris.append(np.stack([a[m], c[m], b[m]], -1))
    F = np.concatenate([t.reshape(-1, 3) for t in tris])
    if len(F) == 0:
        raise EmptyMeshError("no cell quad has three valid corners")
    V = np.stack([X.ravel(), Y.ravel(), zs.ravel()], axis=-1)
    used = np.zeros(len(V), bool)
    used[F.ravel()] = True
    remap = np.cumsum(used) - 1
    V_used = V[used]
    F = remap[F]
    mesh = trimesh.Trimesh(V_used, F, process=False)
    if colors is not None:
        col = np.asarray(colors)[np.ix_(rows, cols)].reshape(-1, np.asarray(colors).shape[-1])[used][:, :3]
        mesh.visual.vertex_colors = np.concatenate([col.astype(np.uint8), np.full((len(col), 1), 255, np.uint8)], 1)
    stats = {"grid_rows": int(nr), "grid_cols": int(nc), "step": step, "valid_samples": int(valid.sum()),
             "faces_full_quads": int(2 * full.sum()), "faces_three_corner": int(three.sum())}
    return MeshResult(mesh=mesh, stats=stats)
