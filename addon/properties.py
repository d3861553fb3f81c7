"""Scene-level data of Photogrammetry Lab (``scene.pglab``): the whole project, settings, results.

Float64 storage
---------------
``FloatProperty`` is float32 (~7 significant digits): X = 4 213 013.1234 m would lose the
millimetres.  Every engine number that must survive a save/reload exactly is therefore kept
as **text**: a ``*_repr`` ``StringProperty`` holding ``repr()`` of the float64 values
separated by single spaces (``repr`` round-trips bit-exactly, also ``inf``/``nan``); an
empty string means "unknown" (None in the engine).  :func:`encode_floats` /
:func:`decode_floats` convert.  The float fields shown in the panel (``X``, ``f_px`` …) are
read-only float32 *views* computed from that text.

Layout (all ``CollectionProperty`` items are keyed by ``name`` = engine id)
---------------------------------------------------------------------------
``scene.pglab.cameras``        id, width, height, ``io_repr`` (f cx cy k1 k2 k3 p1 p2 b1 b2, px),
                               ``pixel_size_repr``
``scene.pglab.images``         id, camera, file, ``filepath`` (photo on disk), ``x0_repr`` (m),
                               ``opk_repr`` (rad), ``sigma_x0_repr``, ``sigma_opk_repr``,
                               ``x0_gnss_repr``
``scene.pglab.points``         id, ``xyz_repr`` (m), ``sigma_repr`` (m), ``role`` enum
``scene.pglab.observations``   image, point, ``uv_repr`` (px, u right v down), ``sigma_repr``
``scene.pglab.distances``      point1, point2, ``value_repr``, ``sigma_repr``
``scene.pglab.settings``       panel defaults of the operators (orientation method, bundle flags…)
``scene.pglab.result``         last orientation: method, σ0, redundancy, control/check RMSE,
                               per-observation image residuals and per-point residuals,
                               ``details_json`` (the engine result's ``to_dict()``)

Point empties carry ``obj.pglab.role``: an enum whose getter/setter read and write the
scene's point item (one source of truth), so the role is editable on the object too.
"""
from __future__ import annotations

import math

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, IntProperty,
                       PointerProperty, StringProperty)
from bpy.types import PropertyGroup

__all__ = ["PGLAB_PG_scene", "PGLAB_PG_camera", "PGLAB_PG_image", "PGLAB_PG_point",
           "PGLAB_PG_observation", "PGLAB_PG_distance", "PGLAB_PG_measurement", "PGLAB_PG_settings", "PGLAB_PG_result",
           "PGLAB_PG_object", "set_sigma0", "encode_floats", "decode_floats", "self_calibrate_text",
           "ROLE_ITEMS"]

# Backing ID-property key of the read-only ``sigma0`` display value (an ID-property double).
_SIGMA0_KEY = "pglab_sigma0_value"

ROLE_ITEMS = [
    ("control", "Control", "Surveyed point used as control in the orientation"),
    ("check", "Check", "Surveyed point only compared after the orientation"),
    ("tie", "Tie", "Point without surveyed coordinates"),
]
_ROLES = [r[0] for r in ROLE_ITEMS]


# ============================================================================ float64 text
def encode_floats(values) -> str:
    """Float64 values → exact text (``repr`` joined by spaces); None → ``""``."""
    if values is None:
        return ""
    try:
        seq = [float(v) for v in values]
    except TypeError:  # a scalar
        seq = [float(values)]
    return " ".join(repr(v) for v in seq)


def decode_floats(text: str, n: int | None = None):
    """Inverse of :func:`encode_floats`: a float64 ``(n,)`` array, or None for empty text."""
    import numpy as np

    text = (text or "").strip()
    if not text:
        return None
    vals = np.array([float(t) for t in text.split()], dtype=np.float64)
    if n is not None and len(vals) != n:
        raise ValueError(f"stored value {text!r} has {len(vals)} components, expected {n}")
    return vals


def _component(attr: str, k: int):
    """Getter of component ``k`` of a ``*_repr`` text (NaN when unknown), for display."""

    def get(self):
        text = getattr(self, attr)
        parts = text.split()
        if k >= len(parts):
            return math.nan
        return float(parts[k])
    return get


# ============================================================================ project items
class PGLAB_PG_camera(PropertyGroup):
    """Interior orientation of one camera (``name`` = camera id)."""

    width: IntProperty(name="Width", min=0, description="Image width in pixels")
    height: IntProperty(name="Height", min=0, description="Image height in pixels")
    io_repr: StringProperty(name="IO", description="f cx cy k1 k2 k3 p1 p2 b1 b2 as exact float64 text (px)")
    pixel_size_repr: StringProperty(name="Pixel Size", description="Pixel pitch in mm (float64 text)")
    f_px: FloatProperty(name="f [px]", get=_component("io_repr", 0), precision=3)
    cx: FloatProperty(name="cx [px]", get=_component("io_repr", 1), precision=3)
    cy: FloatProperty(name="cy [px]", get=_component("io_repr", 2), precision=3)
    k1: FloatProperty(name="k1", get=_component("io_repr", 3), precision=6)
    k2: FloatProperty(name="k2", get=_component("io_repr", 4), precision=6)
    k3: FloatProperty(name="k3", get=_component("io_repr", 5), precision=6)
    p1: FloatProperty(name="p1", get=_component("io_repr", 6), precision=6)
    p2: FloatProperty(name="p2", get=_component("io_repr", 7), precision=6)
    # + calib_f … calib_p: the self-calibration of this camera in the bundle (_calib_flags)


#: the self-calibration toggles: flag → (label, what is estimated)
_CALIB_FLAGS = {"calib_f": ("f", "the principal distance"), "calib_pp": ("cx, cy", "the principal point"),
                "calib_k1": ("k1", "radial distortion k1"), "calib_k2": ("k2", "radial distortion k2"),
                "calib_k3": ("k3", "radial distortion k3"), "calib_p": ("p1, p2", "decentering distortion"),
                "calib_b": ("b1, b2", "affinity and shear")}


def _calib_flags(whose: str, names) -> dict:
    """BoolProperties ``calib_*`` of ``names`` ("Estimate <whose>…")."""
    return {n: BoolProperty(name=_CALIB_FLAGS[n][0], description=f"Estimate {whose}{_CALIB_FLAGS[n][1]}")
            for n in names}


# a camera's flags: added to the Orient panel's list for this camera (the others stay fixed)
PGLAB_PG_camera.__annotations__.update(_calib_flags("this camera's ", list(_CALIB_FLAGS)[:6]))


class PGLAB_PG_image(PropertyGroup):
    """One photo (``name`` = image id) with its exterior orientation."""

    camera: StringProperty(name="Camera")
    file: StringProperty(name="File", description="File name as in images.csv")
    filepath: StringProperty(name="Photo", subtype='FILE_PATH', description="Photo on disk (relative to the .blend once saved)")
    x0_repr: StringProperty(name="X0", description="Projection centre (m, float64 text)")
    opk_repr: StringProperty(name="ω φ κ", description="Attitude in radians (float64 text)")
    sigma_x0_repr: StringProperty(name="σX0")
    sigma_opk_repr: StringProperty(name="σωφκ")
    x0_gnss_repr: StringProperty(name="X0 GNSS")

    def _oriented(self):
        return bool(self.x0_repr.strip()) and bool(self.opk_repr.strip())

    oriented: BoolProperty(name="Oriented", get=_oriented)
    X0: FloatProperty(name="X0", get=_component("x0_repr", 0), precision=4)
    Y0: FloatProperty(name="Y0", get=_component("x0_repr", 1), precision=4)
    Z0: FloatProperty(name="Z0", get=_component("x0_repr", 2), precision=4)


class PGLAB_PG_point(PropertyGroup):
    """One object point (``name`` = point id)."""

    xyz_repr: StringProperty(name="XYZ", description="Coordinates (m, float64 text; nan = axis not surveyed)")
    sigma_repr: StringProperty(name="σXYZ", description="σ per axis (m); inf = axis not observed")
    xyz_approx_repr: StringProperty(name="XYZ approx")
    role: EnumProperty(name="Role", items=ROLE_ITEMS, default="tie")
    X: FloatProperty(name="X", get=_component("xyz_repr", 0), precision=4)
    Y: FloatProperty(name="Y", get=_component("xyz_repr", 1), precision=4)
    Z: FloatProperty(name="Z", get=_component("xyz_repr", 2), precision=4)


class PGLAB_PG_observation(PropertyGroup):
    """A measured image point (pixels, u right, v down)."""

    image: StringProperty(name="Image")
    point: StringProperty(name="Point")
    uv_repr: StringProperty(name="uv")
    sigma_repr: StringProperty(name="σuv")


def _typed_float(v) -> float:
    """The decimal value a user typed into a float32 field (shortest float32 repr)."""
    import numpy as np
    return float(str(np.float32(v)))


def _scalar_view(attr: str, allow_empty: bool):
    """Getter / setter of a float32 view of the float64 text ``attr`` (empty: 0 shown;
    setting 0 empties it when ``allow_empty``)."""

    def get(self):
        parts = getattr(self, attr).split()
        return float(parts[0]) if parts else 0.0

    def set(self, value):
        v = _typed_float(value)
        setattr(self, attr, "" if (allow_empty and v == 0.0) else repr(v))
    return get, set


class PGLAB_PG_distance(PropertyGroup):
    """A scale bar: a known distance between two points (engine ``Distance``); ``distance`` and
    ``sigma`` are editable float32 views of the float64 text."""

    point1: StringProperty(name="Point 1")
    point2: StringProperty(name="Point 2")
    value_repr: StringProperty(name="Distance")
    sigma_repr: StringProperty(name="σ")
    distance: FloatProperty(name="Distance", unit='LENGTH', precision=4, min=0.0,
                            get=_scalar_view("value_repr", False)[0], set=_scalar_view("value_repr", False)[1],
                            description="Known distance between the two points (m)")
    sigma: FloatProperty(name="σ", unit='LENGTH', precision=4, min=0.0,
                         get=_scalar_view("sigma_repr", True)[0], set=_scalar_view("sigma_repr", True)[1],
                         description="σ of the distance (m; 0 = the engine's default weight)")


class PGLAB_PG_measurement(PropertyGroup):
    """A measured distance between two points (``pglab.measure_distance``)."""

    point1: StringProperty(name="Point 1")
    point2: StringProperty(name="Point 2")
    distance_repr: StringProperty(name="Distance", description="m (float64 text)")
    sigma_repr: StringProperty(name="σ", description="m (float64 text); empty: unknown")
    scaled: BoolProperty(name="Scaled", description="The block had a scale (control, GNSS or a scale bar)")


# ============================================================================ results
class PGLAB_PG_image_residual(PropertyGroup):
    """Image residual ``v = computed − observed`` of one observation (px, u right, v down)."""

    image: StringProperty()
    point: StringProperty()
    vx: FloatProperty(precision=4)
    vy: FloatProperty(precision=4)


class PGLAB_PG_point_residual(PropertyGroup):
    """Object-space residual of a control point (adjusted − given) or check-point error (m)."""

    point: StringProperty()
    kind: StringProperty(description="control or check")
    vX: FloatProperty(precision=4)
    vY: FloatProperty(precision=4)
    vZ: FloatProperty(precision=4)


class PGLAB_PG_result(PropertyGroup):
    """The last orientation / adjustment (written by ``scene_project.store_project``)."""

    method: StringProperty(name="Method")
    has_sigma0: BoolProperty(default=False)
    sigma0: FloatProperty(name="σ0", precision=4)
    redundancy: IntProperty(name="Redundancy")
    control_rmse_repr: StringProperty(name="Control RMSE")
    check_rmse_repr: StringProperty(name="Check RMSE")
    image_residuals: CollectionProperty(type=PGLAB_PG_image_residual)
    point_residuals: CollectionProperty(type=PGLAB_PG_point_residual)
    warnings: StringProperty(name="Warnings")
    details_json: StringProperty(name="Details", description="Engine result as JSON")


# ============================================================================ settings
# the orientation methods and bundle choices of the panel: the operator's (from the engine's enums);
# the defaults: the engine's (BundleOptions, OrientOptions, measure_point), as the operators'
from .engine.adjustment.bundle.options import BundleOptions  # noqa: E402
from .engine.options import option_default  # noqa: E402
from .engine.workflows.orient import OrientOptions  # noqa: E402
from .ops_measure import METHOD_DEFAULT as _MEASURE_DEFAULT, METHOD_ITEMS as _MEASURE_ITEMS  # noqa: E402
from .ops_orient import (DATUM_ITEMS as _DATUM_ITEMS, MATCHER_ITEMS as _MATCHER_ITEMS,  # noqa: E402
                         METHOD_ITEMS as _METHOD_ITEMS, ROBUST_ITEMS as _ROBUST_ITEMS)
from .engine.sfm.options import SfMOptions  # noqa: E402
from .ops_masks import MASK_DEFAULT as _MASK_DEFAULT, MASK_ITEMS as _MASK_ITEMS  # noqa: E402
from .ops_scale import scale_bar_props as _scale_bar_props  # noqa: E402


def _bundle_default(name):
    return option_default(BundleOptions, name)


class PGLAB_PG_settings(PropertyGroup):
    """Panel defaults passed to the operators."""

    orient_method: EnumProperty(name="Method", items=_METHOD_ITEMS, default="resection")
    left_image: StringProperty(name="Left", description="Left photo of the stereo pair")
    right_image: StringProperty(name="Right", description="Right photo of the stereo pair")
    self_calibrate: StringProperty(name="Self-calibrate", default="",
                                   description="IO parameters to estimate, e.g. f,cx,cy,k1,k2")
    # + calib_f … calib_b: the self-calibration toggles of every camera (_calib_flags)
    robust: EnumProperty(name="Robust", items=_ROBUST_ITEMS, default=str(_bundle_default("robust")))
    snoop: BoolProperty(name="Data Snooping", default=_bundle_default("snoop"))
    remove_blunders: BoolProperty(name="Remove Blunders", default=_bundle_default("remove_blunders"))
    image_sigma_px: FloatProperty(name="σ image [px]", default=_bundle_default("image_sigma_px"), min=1e-4)
    image_planes: BoolProperty(name="Image Planes", default=False,
                               description="Show each photo on a plane in front of its camera")
    measure_method: EnumProperty(name="Refine", default=_MEASURE_DEFAULT, items=_MEASURE_ITEMS)
    gcp_sigma: FloatProperty(name="σ GCP [m]", default=option_default(OrientOptions, "control_sigma_m"), min=0.0,
                             description="σ of imported control coordinates that carry no σ of their own")
    measure_point_id: StringProperty(name="Point", default="",
                                     description="Id of the point to measure (empty: a new point P1, P2, …)")
    datum: EnumProperty(name="Datum", items=_DATUM_ITEMS, default=str(_bundle_default("datum")))
    sfm_max_image_size: IntProperty(name="Image Size", default=option_default(SfMOptions, "max_image_size"),
                                    min=-1, description="SfM features on photos downscaled to this size "
                                                        "(px, −1 = full resolution)")
    sfm_matcher: EnumProperty(name="Matcher", items=_MATCHER_ITEMS, default=str(option_default(SfMOptions, "matcher")))
    sfm_max_features: IntProperty(name="Features", default=option_default(SfMOptions, "max_num_features"), min=16,
                                  description="SIFT features per photo at most")
    mask_mode: EnumProperty(name="Masks", items=_MASK_ITEMS, default=_MASK_DEFAULT,
                            description="Background masks of the photos (SfM features; Preview Mask)")
    active_camera: StringProperty(name="Camera", description="The camera shown in the camera editor")
    # + point_a, point_b, bar_distance, bar_sigma: the scale bar to add / the distance to measure
    # local frame
    frame_mode: EnumProperty(name="Frame", default="points", items=[
        ("points", "Three Points", "Origin, a point on +X, a point in the XY plane (Y side)"),
        ("vertical_edge", "Vertical Edge", "Z along a vertical edge (bottom → top), X towards a point"),
        ("camera_up", "Camera Up", "Z = the mean up vector of the oriented cameras, X towards a point")])
    frame_origin: StringProperty(name="Origin", description="Point at the origin of the local frame")
    frame_x: StringProperty(name="X Point", description="Point on the +X axis")
    frame_plane: StringProperty(name="Plane Point", description="Point in the XY plane on the +Y side")
    frame_edge_bottom: StringProperty(name="Edge Bottom", description="Bottom point of a vertical edge")
    frame_edge_top: StringProperty(name="Edge Top", description="Top point of the vertical edge")


PGLAB_PG_settings.__annotations__.update(_calib_flags("", _CALIB_FLAGS))
PGLAB_PG_settings.__annotations__.update(_scale_bar_props("bar_distance", "bar_sigma"))


def self_calibrate_text(settings) -> str:
    """The IO parameters ticked in the panel plus the free text, e.g. ``"f,cx,cy,k1"``."""
    names = []
    for flag, params in (("calib_f", ("f",)), ("calib_pp", ("cx", "cy")), ("calib_k1", ("k1",)),
                         ("calib_k2", ("k2",)), ("calib_k3", ("k3",)), ("calib_p", ("p1", "p2")),
                         ("calib_b", ("b1", "b2"))):
        if getattr(settings, flag):
            names += params
    names += [n.strip() for n in settings.self_calibrate.split(",") if n.strip()]
    return ",".join(dict.fromkeys(names))


# ============================================================================ scene / object
def _get_sigma0(self) -> float:
    return float(self.get(_SIGMA0_KEY, 0.0))


def set_sigma0(scene, value: float) -> None:
    """Store the a-posteriori σ0 of the last adjustment (the UI field itself is read-only)."""
    scene.pglab[_SIGMA0_KEY] = float(value)


class PGLAB_PG_scene(PropertyGroup):
    """Per-scene state.  The scene origin is float64 text, see :mod:`addon.scene_origin`."""

    project_path: StringProperty(
        name="Project",
        description="Project folder (cameras.csv, images.csv, points.csv, observations.csv)",
        subtype='DIR_PATH',
        default="",
    )
    origin_repr: StringProperty(
        name="Scene Origin",
        description=(
            "World coordinates of the Blender origin, stored as exact float64 text "
            "(X Y Z separated by spaces); Blender locations are world minus this offset"
        ),
        default="",
    )
    sigma0: FloatProperty(
        name="σ0",
        description="A-posteriori standard deviation of unit weight of the last adjustment",
        get=_get_sigma0,
        precision=4,
    )
    status: StringProperty(
        name="Status",
        description="Result of the last Photogrammetry Lab operation",
        default="",
    )
    frame_json: StringProperty(name="Object Frame", description="Object frame definition (JSON)")
    cameras: CollectionProperty(type=PGLAB_PG_camera)
    images: CollectionProperty(type=PGLAB_PG_image)
    points: CollectionProperty(type=PGLAB_PG_point)
    observations: CollectionProperty(type=PGLAB_PG_observation)
    distances: CollectionProperty(type=PGLAB_PG_distance)
    measurements: CollectionProperty(type=PGLAB_PG_measurement)
    local_frame_json: StringProperty(
        name="Local Frame", description="The local frames applied, newest last (JSON list of {matrix: 4×4 world → "
                                        "local similarity as exact text, origin: the scene origin before})")
    settings: PointerProperty(type=PGLAB_PG_settings)
    result: PointerProperty(type=PGLAB_PG_result)
    active_image_index: IntProperty(name="Active Image", default=0)
    active_point_index: IntProperty(name="Active Point", default=0)
    active_distance_index: IntProperty(name="Active Scale Bar", default=0)
    active_measurement_index: IntProperty(name="Active Measurement", default=0)


def _object_point(obj):
    pid = obj.id_data.get("pglab_point") if obj is not None else None
    scene = bpy.context.scene
    if pid is None or scene is None or not hasattr(scene, "pglab"):
        return None
    return scene.pglab.points.get(pid)


def _get_obj_role(self):
    pt = _object_point(self)
    role = pt.role if pt is not None else self.id_data.get("role", "tie")
    return _ROLES.index(role) if role in _ROLES else 2


def _set_obj_role(self, value):
    role = _ROLES[value]
    pt = _object_point(self)
    if pt is not None:
        pt.role = role
    self.id_data["role"] = role


class PGLAB_PG_object(PropertyGroup):
    """Per-object data (``obj.pglab``): the editable role of a point empty."""

    role: EnumProperty(name="Role", items=ROLE_ITEMS, get=_get_obj_role, set=_set_obj_role,
                       description="Role of this point in the orientation (stored on the scene's point)")

