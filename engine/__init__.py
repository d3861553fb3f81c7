"""Photogrammetry Lab engine: pure numpy/scipy photogrammetry (never imports bpy).

Conventions: docs/conventions.md.  Theory: the course text in ../shared/seed (line numbers cited
in the docstrings as "seed NNN").  One module per photogrammetric task; the public API is
re-exported here.
"""
from .errors import *  # noqa: F401,F403
from .geometry.rotation import *  # noqa: F401,F403
from .geometry.camera import Camera, DISTORTION_PARAMS, IO_PARAMS  # noqa: F401
from .project import Image, ObjectPoint, Observation, Distance, Project, ROLES  # noqa: F401
from .geometry.collinearity import *  # noqa: F401,F403
from .geometry.corrections import *  # noqa: F401,F403
from .geometry.transform2d import *  # noqa: F401,F403
from .geometry.transform3d import *  # noqa: F401,F403
from .orientation.interior import *  # noqa: F401,F403
from .orientation.dlt import *  # noqa: F401,F403
from .orientation.resection import *  # noqa: F401,F403
from .geometry.intersection import *  # noqa: F401,F403
from .geometry.blender_frame import *  # noqa: F401,F403
from .adjustment.bundle import BundleOptions, BundleResult, bundle_adjust, W_TEST_CRITICAL  # noqa: F401
from .adjustment.bundle_init import initialize  # noqa: F401
from .orientation.relative_orientation import *  # noqa: F401,F403
from .orientation.model import *  # noqa: F401,F403
from .orientation.absolute_orientation import *  # noqa: F401,F403
from .orientation.epipolar import *  # noqa: F401,F403
from .planning.flight_plan import *  # noqa: F401,F403
from .adjustment.bal_adjust import solve_bal  # noqa: F401
from .measurement.measure import measure_point, predict_point, MeasureResult  # noqa: F401
from .io.project_csv import read_project, write_project, read_point_list  # noqa: F401
from .report.html import write_html_report, write_pdf_report  # noqa: F401
from .pointcloud import PointCloud  # noqa: F401
from .surface.dense import (DenseOptions, DenseResult, DepthMap, PairCandidate, PairMatch, NoStereoPairsError,  # noqa: F401
                    dense_reconstruct, select_pairs, match_pair, fuse_depth_maps, voxel_downsample)
from .surface.dsm import dsm_from_cloud, dtm_from_dsm, fill_holes, GroundFilterOptions, GroundFilterResult  # noqa: F401
from .ortho.orthophoto import (OrthoPlane, OrthoView, OrthoGrid, OrthoResult, orthorectify, orthomosaic,  # noqa: F401
                    write_orthophoto, visible_from, gsd_from_scale)
from .ortho.rectify import rectify, RectifyResult  # noqa: F401
from .io.raster import GeoRef, read_geotiff, write_geotiff, write_png_preview  # noqa: F401
from .surface.mesh import MeshOptions, MeshResult, mesh_from_cloud, mesh_from_dem, EmptyMeshError  # noqa: F401
from .surface.texture import TextureOptions, TextureResult, uv_atlas, bake_texture, NoTextureViewsError  # noqa: F401
from .io.ply import read_ply, write_ply, read_mesh_ply, write_mesh_ply  # noqa: F401
from .io.mesh_export import export_model, export_obj, export_glb, export_ply  # noqa: F401

__version__ = "0.1.0"
