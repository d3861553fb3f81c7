"""Local frame of the Orient section: ``pglab.set_local_frame`` and ``pglab.undo_local_frame``.

A block oriented without control (SfM, free network) lives in an arbitrary frame.  The user
picks a local frame on it:

* ``mode="points"``: ``origin``, a point on +X (``x_point``) and a point in the XY plane on the
  +Y side (``plane_point``): :func:`engine.geometry.local_frame.local_frame`;
* ``mode="vertical_edge"``: +Z along a vertical edge from ``edge_bottom`` to ``edge_top``
  (:func:`engine.geometry.local_frame.up_from_points`), the origin and +X towards ``x_point``
  (levelled: :func:`engine.geometry.local_frame.levelled_frame`);
* ``mode="camera_up"``: +Z the mean up vector of the oriented photos
  (:func:`engine.measurement.project_frame.mean_camera_up`), origin and +X as above.

The frame is one similarity ``local_from_world`` (scale 1).  The whole scene follows it: the
project (camera centres and attitudes, points, σ, distances:
:func:`engine.measurement.project_frame.transform_project`) and every other object of the
scene (model meshes, dense clouds, ortho cameras, Inspect drawings) by the same 4 × 4 in Blender
coordinates, ``B' = T(−o') · M · T(o) · B`` (``o`` / ``o'`` the float64 scene origin before /
after: the new origin is a round point near the transformed project, usually 0, so Blender's
float32 coordinates stay small).  The last adjustment result belongs to the old frame and is
forgotten (Inspect and Measure Distance adjust again when needed; the orthophoto files already
written stay in the old frame).

Every frame applied is kept on the scene (``scene.pglab.local_frame_json``: the 4 × 4 as exact
text, the scene origin and the object frame definition ``frame_json`` before it; the object
frame becomes ``{"type": "local", …}``); ``pglab.undo_local_frame`` applies the inverse of the
last one and restores its origin and object frame.  Both run under the one guarded runner.
"""
from __future__ import annotations

import json

import bpy
from bpy.props import EnumProperty, StringProperty
from bpy.types import Operator

from . import scene_origin
from .guard import UserError, guarded

__all__ = ["PGLAB_OT_set_local_frame", "PGLAB_OT_undo_local_frame", "FRAME_MODES", "applied_frames",
           "blender_matrix"]

FRAME_MODES = [
    ("points", "Three Points", "Origin, a point on +X, a point in the XY plane (+Y side)"),
    ("vertical_edge", "Vertical Edge", "+Z along a vertical edge (bottom → top), origin, +X towards a point"),
    ("camera_up", "Camera Up", "+Z the mean up vector of the oriented photos, origin, +X towards a point"),
]
_LABELS = {"origin": "Origin", "x_point": "X Point", "plane_point": "Plane Point", "edge_bottom": "Edge Bottom",
           "edge_top": "Edge Top"}
#: custom keys of the objects rebuilt from the project by store_project (not moved here)
_PROJECT_KEYS = ("pglab_image", "pglab_point", "pglab_plane")


def applied_frames(scene) -> list:
    """The local frames applied to the scene, oldest first: ``[{"matrix": 4×4, "origin": (3,)}]``."""
    text = scene.pglab.local_frame_json
    return json.loads(text) if text.strip() else []


def blender_matrix(M, origin_before, origin_after):
    """The 4 × 4 acting on Blender coordinates for the world 4 × 4 ``M``:
    ``T(−origin_after) · M · T(origin_before)``."""
    import numpy as np
    A = np.eye(4)
    A[:3, 3] = origin_before
    B = np.eye(4)
    B[:3, 3] = -np.asarray(origin_after, float)
    return B @ np.asarray(M, float) @ A


def _move_objects(scene, A) -> int:
    """Apply the Blender-frame 4 × 4 ``A`` to every top-level object that is not built from the
    project (children follow their parents); returns their number."""
    from mathutils import Matrix
    M = Matrix([[float(v) for v in row] for row in A])
    n = 0
    for obj in scene.objects:
        if obj.parent is not None or any(obj.get(k) is not None for k in _PROJECT_KEYS):
            continue
        obj.matrix_world = M @ obj.matrix_world
        n += 1
    bpy.context.view_layer.update()  # matrix_world as Blender evaluates it from the new loc/rot/scale
    return n


def _apply(context, T, record: dict | None):
    """Transform the scene's project and objects by the similarity ``T`` (world → new world);
    ``record`` is pushed on the frame stack (None: the last one was undone, ``origin`` restored
    by the caller).  Returns the number of other objects moved."""
    import numpy as np
    from .engine.geometry.blender_frame import choose_origin
    from .engine.geometry.local_frame import matrix4
    from .engine.measurement.project_frame import transform_project
    from .scene_project import clear_result, project_from_scene, store_project
    scene = context.scene
    project = project_from_scene(scene)
    new = transform_project(project, T)
    before = scene_origin.get_origin(scene)
    if record is not None:
        xyz = [p.XYZ for p in new.points.values() if p.XYZ is not None]
        xyz += [im.X0 for im in new.images.values() if im.X0 is not None]
        after = choose_origin(np.array(xyz, float).reshape(-1, 3))
    else:
        after = np.asarray(applied_frames(scene)[-1]["origin"], float)
    scene_origin.set_origin(scene, after)
    store_project(scene, new)
    clear_result(scene)
    moved = _move_objects(scene, blender_matrix(matrix4(T), before, after))
    frames = applied_frames(scene)
    if record is None:
        scene.pglab.frame_json = frames.pop().get("frame_json", "")
    else:
        record["frame_json"] = scene.pglab.frame_json  # the object frame before (ENU, UTM, …)
        scene.pglab.frame_json = json.dumps({"type": "local", "mode": record["mode"], "points": record["points"],
                                             "axes": "right-handed local frame (m)"})
        frames.append(record)
    scene.pglab.local_frame_json = json.dumps(frames) if frames else ""
    return moved


class PGLAB_OT_set_local_frame(Operator):
    """Put the project into a local frame picked on points (three points, or levelled by a vertical edge
    or the photos' mean up); every object follows, Undo Local Frame goes back"""

    bl_idname = "pglab.set_local_frame"
    bl_label = "Set Local Frame"
    bl_options = {'REGISTER', 'UNDO'}

    mode: EnumProperty(name="Frame", items=FRAME_MODES, default="points")
    origin: StringProperty(name="Origin", description="Point that becomes (0, 0, 0)")
    x_point: StringProperty(name="X Point", description="Point on the +X axis (levelled: its horizontal direction)")
    plane_point: StringProperty(name="Plane Point", description="Three points: a point in the XY plane, +Y side")
    edge_bottom: StringProperty(name="Edge Bottom", description="Vertical edge: its bottom point")
    edge_top: StringProperty(name="Edge Top", description="Vertical edge: its top point")

    def execute(self, context):
        return guarded(self, context, lambda: self._run(context))

    def _run(self, context):
        from .engine.geometry.local_frame import levelled_frame, local_frame, matrix4, up_from_points
        from .engine.measurement.project_frame import mean_camera_up
        from .scene_project import project_from_scene
        scene = context.scene
        project = project_from_scene(scene)
        xyz = project.point_coordinates()
        if not xyz:
            raise UserError("No point with coordinates: orient the photos first (3 Orient)")
        need = {"points": ("origin", "x_point", "plane_point"),
                "vertical_edge": ("origin", "x_point", "edge_bottom", "edge_top"),
                "camera_up": ("origin", "x_point")}[self.mode]
        pts = {}
        for name in need:
            pid = getattr(self, name)
            label = _LABELS[name]
            if not pid:
                raise UserError(f"give the {label} (a point id) for the {self.mode.replace('_', ' ')} frame")
            if pid not in xyz:
                raise UserError(f"{label}: point {pid!r} has no coordinates (measure it in two photos and orient)")
            pts[name] = xyz[pid]
        if self.mode == "points":
            T = local_frame(pts["origin"], pts["x_point"], pts["plane_point"])
        else:
            up = (up_from_points(pts["edge_bottom"], pts["edge_top"]) if self.mode == "vertical_edge"
                  else mean_camera_up(project))
            T = levelled_frame(up, pts["origin"], pts["x_point"])
        record = {"matrix": [[repr(float(v)) for v in row] for row in matrix4(T)],
                  "origin": [float(v) for v in scene_origin.get_origin(scene)], "mode": self.mode,
                  "points": {k: getattr(self, k) for k in need}}
        moved = _apply(context, T, record)
        n = len(applied_frames(scene))
        return (f"Local frame ({self.mode.replace('_', ' ')}, origin {self.origin}): project and {moved} other "
                f"object(s) transformed; {n} frame(s) applied (Undo Local Frame goes back); "
                "next: 3 Orient ▸ Bundle Adjustment for the precision in the new frame")


class PGLAB_OT_undo_local_frame(Operator):
    """Undo the last local frame: the project and every object back into the frame before it"""

    bl_idname = "pglab.undo_local_frame"
    bl_label = "Undo Local Frame"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        return guarded(self, context, lambda: self._run(context))

    def _run(self, context):
        import numpy as np
        from .engine.geometry.local_frame import from_matrix4
        frames = applied_frames(context.scene)
        if not frames:
            raise UserError("No local frame to undo: set one first (3 Orient ▸ Set Local Frame)")
        M = np.array([[float(v) for v in row] for row in frames[-1]["matrix"]], float)
        T = from_matrix4(np.linalg.inv(M))
        moved = _apply(context, T, None)
        return f"Undid the local frame: project and {moved} other object(s) back; {len(frames) - 1} frame(s) left"
