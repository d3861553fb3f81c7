"""Photogrammetry Lab engine: pure numpy/scipy photogrammetry (never imports bpy).

Conventions: docs/conventions.md.  Theory: the course text in ../shared/seed (line numbers cited
in the docstrings as "seed NNN").  Layers and where each seed chapter lives: docs/architecture.md.

The stage subpackages (``geometry``, ``orientation``, ``adjustment``, ``measurement``, ``sfm``,
``surface``, ``ortho``, ``planning``, ``report``, ``io``, ``workflows``, ``cli``) are imported
on demand: ``import engine`` loads nothing else, and a public name such as
``engine.bundle_adjust`` imports its module the first time it is used (PEP 562).
"""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: public name → the module (relative to ``engine``) that defines it
_EXPORTS_BY_MODULE = {
    "errors": ("Cancelled", "CollinearPointsError", "ConvergenceError", "CoplanarControlError",
        "CriticalSurfaceError", "DatumError", "DegenerateGeometryError", "InputError", "ParallelRaysError",
        "PglabError", "TooFewPointsError",),
    "geometry.rotation": ("matrix_from_opk", "matrix_from_quaternion", "matrix_from_rotvec",
        "opk_derivatives", "opk_from_matrix", "orthonormalize", "quaternion_from_matrix", "rot_x", "rot_y",
        "rot_z", "rotvec_from_matrix", "skew", "small_angle_dR",),
    "geometry.camera": ("Camera", "DISTORTION_PARAMS", "IO_PARAMS",),
    "project": ("Distance", "Image", "ObjectPoint", "Observation", "Project", "ROLES",),
    "geometry.collinearity": ("DEM", "backproject_to_dem", "backproject_to_plane", "collinearity_jacobian",
        "project_pixels", "project_with_depth", "rays_from_photo", "rays_from_pixels",),
    "geometry.corrections": ("BalancedRadial", "BrownRadial", "EARTH_RADIUS_KM", "balanced_radial_dr",
        "balanced_to_brown", "brown_to_balanced", "correct_earth_curvature", "correct_refraction",
        "displace_earth_curvature", "displace_refraction", "earth_curvature_dr",
        "ground_error_from_image_error", "refraction_dr", "refraction_k",),
    "geometry.transform2d": ("KINDS", "MIN_POINTS", "Transform2D", "fit_affine2d", "fit_polynomial2d",
        "fit_projective2d", "fit_similarity2d", "fit_transform2d", "polynomial_terms",),
    "geometry.transform3d": ("Transform3D", "fit_affine12", "fit_affine3d", "fit_similarity3d",
        "fit_similarity3d_linearized", "similarity_closed_form",),
    "orientation.interior": ("FIDUCIAL_COLUMNS", "FIDUCIAL_MODELS", "InteriorOrientation", "fit_fiducials",
        "fit_fiducials_csv", "read_fiducials_csv",),
    "orientation.dlt": ("DLTCalibration", "DLTDecomposition", "DLTResult", "check_not_coplanar",
        "decompose_dlt", "dlt", "dlt_calibrate", "dlt_project",),
    "orientation.resection": ("ResectionResult", "homography_exterior", "initial_exterior", "resect_image",
        "resection",),
    "geometry.intersection": ("BatchIntersection", "IntersectionResult", "MIN_RAY_ANGLE_RAD",
        "closest_point_to_rays", "intersect", "intersect_batch", "intersect_project",
        "intersect_two_rays_closed",),
    "geometry.blender_frame": ("blender_matrix_world", "blender_to_world", "choose_origin",
        "orientation_from_blender_matrix", "world_to_blender",),
    "adjustment.bundle": ("BundleOptions", "BundleResult", "W_TEST_CRITICAL", "bundle_adjust",),
    "adjustment.bundle.initial": ("initialize",),
    "orientation.relative_orientation": ("CRITICAL_CONDITION", "DANGER_CYLINDER_RELATIVE_RMS",
        "NEAR_CRITICAL_CONDITION", "PARAMETER_NAMES", "RelativeOrientationResult", "cameras_from_parameters",
        "danger_cylinder", "gruber_six_point", "hallert_relative_orientation", "jerie_relative_orientation",
        "pair_photo_coords", "parameters_from_cameras", "relative_orientation", "y_parallax",),
    "orientation.model": ("ScaleTransfer", "StereoModel", "chain_models", "form_model", "ray_scale_factors",
        "scale_transfer",),
    "orientation.absolute_orientation": ("AbsoluteOrientationResult", "COLLINEAR_RATIO_TOL", "OrientedModel",
        "absolute_orientation", "orient_model",),
    "orientation.epipolar": ("Rectification", "SearchInterval", "epipolar_distances", "epipolar_lines",
        "epipoles", "essential_from_orientation", "essential_from_points", "fundamental_from_orientation",
        "fundamental_from_points", "normal_case_rectification", "rectify_points", "resample_normal_case",
        "sampson_distances", "search_interval", "unrectify_points",),
    "planning.flight_plan": ("FlightCamera", "FlightPlan", "INS_ACCURACY_CLASSES", "RHO_ARCSEC",
        "attitude_ground_error_m", "bundle_block_accuracy_m", "flying_height_m",
        "height_accuracy_m", "image_motion_um", "ins_classes_sufficient", "max_exposure_time_s",
        "parse_scale", "plan_flight", "planimetric_accuracy_m", "required_attitude_accuracy_arcsec",
        "scale_from_gsd", "scale_from_height", "write_photo_centres_csv",),
    "adjustment.bal_adjust": ("solve_bal",),
    "measurement.measure": ("MeasureResult", "measure_point", "predict_point",),
    "io.project_csv": ("read_point_list", "read_project", "write_project",),
    "report.html": ("write_html_report", "write_pdf_report",),
    "pointcloud": ("PointCloud",),
    "surface.dense": ("DenseOptions", "DenseResult", "DepthMap", "NoStereoPairsError", "PairCandidate",
        "PairMatch", "dense_reconstruct", "fuse_depth_maps", "match_pair", "select_pairs",
        "voxel_downsample",),
    "surface.dsm": ("GroundFilterOptions", "GroundFilterResult", "dsm_from_cloud", "dtm_from_dsm",
        "fill_holes",),
    "ortho.orthophoto": ("OrthoGrid", "OrthoPlane", "OrthoResult", "OrthoView", "orthomosaic", "orthorectify",
        "visible_from", "write_orthophoto", "gsd_from_scale",),
    "ortho.rectify": ("RectifyResult", "rectify",),
    "io.raster": ("GeoRef", "read_geotiff", "write_geotiff", "write_png_preview",),
    "surface.mesh": ("EmptyMeshError", "MeshOptions", "MeshResult", "mesh_from_cloud", "mesh_from_dem",),
    "surface.texture": ("NoTextureViewsError", "TextureOptions", "TextureResult", "bake_texture",
        "uv_atlas",),
    "io.ply": ("read_mesh_ply", "read_ply", "write_mesh_ply", "write_ply",),
    "io.mesh_export": ("export_glb", "export_model", "export_obj", "export_ply",),
    "workflows.orient": ("GeoreferencePolicy", "OrientMethod", "OrientOptions", "OrientationResult",
        "orient_photos", "orient_project",),
    "workflows.photos": ("Photos", "photo_path",),
    "workflows.surface": ("PROFILES", "SurfaceOptions", "build_surface",),
}

# (``collinearity.project`` is not exported: ``engine.project`` is the project data module)
_MODULE_OF = {name: mod for mod, names in _EXPORTS_BY_MODULE.items() for name in names}

__all__ = sorted(_MODULE_OF)


def __getattr__(name: str):
    mod = _MODULE_OF.get(name)
    if mod is None:
        raise AttributeError(f"module 'engine' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{mod}"), name)
    globals()[name] = value  # later lookups bypass __getattr__
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
