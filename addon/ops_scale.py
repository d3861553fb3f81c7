"""Scale bars and distance measurements (Control section).

``pglab.add_scale_bar(point_a, point_b, distance, sigma)`` stores a known distance between two
points of the project (signalised targets or tie points: any point id of the project) as an
engine :class:`~engine.project.Distance` in the project's ``distances`` (``distances.csv`` of
the project folder); the bundle adjustment uses them as observations (the automatic datum of
3 Orient becomes a fixed image scaled by the bars when there is no control and no GNSS:
:func:`addon.ops_orient.resolve_datum`).  A second bar between the same two points replaces the
first.  ``pglab.remove_scale_bar(index)`` removes one; distance and σ are editable in the
panel's list (float32 views of the float64 text).

``pglab.measure_distance(point_a, point_b)`` measures the distance between two adjusted points
with its σ from their covariances (the scene's last bundle result) and keeps it in the
measurement list of the panel (``scene.pglab.measurements``), flagged *unscaled* while the
block has no scale (:func:`addon.ops_orient.scale_source`).  ``pglab.remove_measurement``
removes one.

With empty point ids the two selected point empties are used (sorted by name).  Every operator
runs under the one guarded runner.
"""
from __future__ import annotations

import math

from bpy.props import FloatProperty, IntProperty, StringProperty
from bpy.types import Operator

from .guard import UserError, guarded

__all__ = ["PGLAB_OT_add_scale_bar", "PGLAB_OT_remove_scale_bar", "PGLAB_OT_measure_distance",
           "PGLAB_OT_remove_measurement", "selected_point_ids", "point_pair", "length_text", "UNSCALED",
           "remember_result", "live_result", "scale_bar_props"]

#: how lengths read while the block has no scale (no control, no GNSS, no scale bar)
UNSCALED = "unscaled"


def selected_point_ids(context) -> list:
    """Ids of the selected point empties (``obj["pglab_point"]``), sorted by id."""
    objs = getattr(context, "selected_objects", None) or []
    return sorted({str(o["pglab_point"]) for o in objs if o.get("pglab_point") is not None})


def point_pair(context, project, a: str, b: str) -> tuple[str, str]:
    """The two point ids of a scale bar / measurement: ``a`` and ``b``, or (both empty) the two
    selected point empties.  Both must be points of ``project`` and differ."""
    if not a and not b:
        sel = selected_point_ids(context)
        if len(sel) != 2:
            raise UserError(f"give Point A and Point B, or select exactly two point empties ({len(sel)} selected)")
        a, b = sel
    if not a or not b:
        raise UserError("give both points (Point A and Point B)")
    known = set(project.points) | {o.point for o in project.observations}
    for pid in (a, b):
        if pid not in known:
            raise UserError(f"unknown point {pid!r}: measure it in the photos first (2 Control ▸ Measure Point)")
    if a == b:
        raise UserError(f"Point A and Point B are the same point {a!r}")
    return a, b


def length_text(value, scaled: bool, sigma=None) -> str:
    """A length for the panel: ``"1.2345 m ± 0.0012"``, or with ``"unscaled"`` in place of the
    unit when the block has no scale."""
    if value is None or not math.isfinite(value):
        return "-"
    unit = "m" if scaled else UNSCALED
    text = f"{value:.4f} {unit}"
    if sigma is not None and math.isfinite(sigma):
        text += f" ± {sigma:.4f}"
    return text


def _typed(v) -> float:
    from .properties import _typed_float
    return _typed_float(v)


def scale_bar_props(distance: str = "distance", sigma: str = "sigma") -> dict:
    """The properties of a scale bar to add: the two points, the known distance and its σ
    (``distance`` / ``sigma``: their names; the operator's and the panel settings')."""
    return {
        "point_a": StringProperty(name="Point A", description="First point (empty: the two selected point empties)"),
        "point_b": StringProperty(name="Point B", description="Second point"),
        distance: FloatProperty(name="Distance", default=1.0, min=0.0, unit='LENGTH', precision=4,
                                description="Known distance between the points (m)"),
        sigma: FloatProperty(name="σ", default=0.001, min=0.0, unit='LENGTH', precision=4,
                             description="σ of the distance (m; 0 = the engine's default weight)")}


class PGLAB_OT_add_scale_bar(Operator):
    """Add a scale bar: a known distance between two points (targets or tie points), used by the bundle"""

    bl_idname = "pglab.add_scale_bar"
    bl_label = "Add Scale Bar"
    bl_options = {'REGISTER', 'UNDO'}
    __annotations__ = scale_bar_props()

    def execute(self, context):
        return guarded(self, context, lambda: self._run(context))

    def _run(self, context):
        from .engine.project import Distance
        from .scene_project import project_from_scene, store_project
        project = project_from_scene(context.scene)
        a, b = point_pair(context, project, self.point_a, self.point_b)
        d = _typed(self.distance)
        if not (d > 0 and math.isfinite(d)):
            raise UserError(f"the distance {a}–{b} must be a positive length in metres")
        s = _typed(self.sigma)
        pair = {a, b}
        kept = [x for x in project.distances if {x.point1, x.point2} != pair]
        replaced = len(project.distances) - len(kept)
        project.distances = kept + [Distance(a, b, d, s if s > 0 else None)]
        store_project(context.scene, project)
        return (f"Scale bar {a}–{b} = {d:.4f} m" + (f" ± {s:.4f}" if s > 0 else "")
                + (" (replaced the earlier one)" if replaced else "")
                + f"; {len(project.distances)} scale bar(s); next: 3 Orient ▸ Bundle Adjustment")


class _RemoveOne:
    """Mixin of the operators removing one item of a list of ``scene.pglab`` (``_collection``,
    its active index ``_active``): ``index`` or the active item; ``self._remove(context, k)``
    (→ message) runs under the one guarded runner."""

    bl_options = {'REGISTER', 'UNDO'}
    index: IntProperty(name="Index", default=-1, description="Item to remove (−1: the active one)")
    _collection = _active = _what = ""

    def execute(self, context):
        return guarded(self, context, lambda: self._remove(context, self._index(context)))

    def _index(self, context) -> int:
        pg = context.scene.pglab
        n = len(getattr(pg, self._collection))
        k = self.index if self.index >= 0 else getattr(pg, self._active)
        if not 0 <= k < n:
            raise UserError(f"no {self._what} {k} (the list has {n}): add one first")
        return k

    def _left(self, context, k: int) -> int:
        """After removing item ``k``: the next item is the active one; returns the number left."""
        return _clamp_active(context.scene.pglab, self._collection, self._active, k)


def _clamp_active(pg, collection: str, active: str, k: int) -> int:
    """Make the item after the removed ``k`` the active one (``pg.<active>``) of
    ``pg.<collection>``; returns the number of items left."""
    n = len(getattr(pg, collection))
    setattr(pg, active, max(0, min(k, n - 1)))
    return n


class PGLAB_OT_remove_scale_bar(_RemoveOne, Operator):
    """Remove a scale bar"""

    bl_idname = "pglab.remove_scale_bar"
    bl_label = "Remove Scale Bar"
    _collection, _active, _what = "distances", "active_distance_index", "scale bar"

    def _remove(self, context, k):
        from .scene_project import project_from_scene, store_project
        project = project_from_scene(context.scene)
        gone = project.distances.pop(k)
        store_project(context.scene, project)
        return f"Removed the scale bar {gone.point1}–{gone.point2}; {self._left(context, k)} left"


class PGLAB_OT_measure_distance(Operator):
    """Measure the distance between two adjusted points with its σ (from the bundle's covariances)"""

    bl_idname = "pglab.measure_distance"
    bl_label = "Measure Distance"
    bl_options = {'REGISTER', 'UNDO'}

    __annotations__ = {k: v for k, v in scale_bar_props().items() if k.startswith("point")}

    def execute(self, context):
        return guarded(self, context, lambda: self._run(context))

    def _run(self, context):
        from .engine.measurement.project_frame import has_scale
        from .ops_inspect import scene_project
        from .properties import encode_floats
        project = scene_project(context)
        a, b = point_pair(context, project, self.point_a, self.point_b)
        result = live_result(context, project)
        missing = [p for p in (a, b) if p not in result.points]
        if missing:
            raise UserError(f"point(s) {', '.join(missing)} are not in the adjustment: measure them in two oriented "
                            "photos and adjust (3 Orient)")
        d, s = _distance_with_sigma(result, a, b)
        scaled = has_scale(project)
        item = context.scene.pglab.measurements.add()
        item.point1, item.point2 = a, b
        item.distance_repr = encode_floats([d])
        item.sigma_repr = encode_floats(None if s is None else [s])
        item.scaled = scaled
        context.scene.pglab.active_measurement_index = len(context.scene.pglab.measurements) - 1
        return f"{a}–{b}: {length_text(d, scaled, s)}" + ("" if scaled else
                                                          " (no scale: add a scale bar or control points)")


#: the last live bundle results (with their joint point covariance, which the scene's JSON result
#: does not keep), by the fingerprint of the project they adjusted; in memory only
_LIVE: dict = {}


def remember_result(project, bundle) -> None:
    """Keep the live :class:`~engine.adjustment.bundle.BundleResult` of ``project`` (the orient
    operator calls this) for :func:`live_result`."""
    _LIVE.clear()
    if bundle is not None:
        _LIVE[project.fingerprint()] = bundle


def live_result(context, project):
    """The bundle result of ``project`` with its joint covariance: the one the last orientation
    of this very project gave (:func:`remember_result`), else a bundle (the automatic datum of
    :func:`addon.ops_orient.resolve_datum`) on a copy of the project — the scene is not changed."""
    bundle = _LIVE.get(project.fingerprint())
    if bundle is not None:
        return bundle
    import copy
    from .engine.adjustment.bundle import BundleOptions
    from .engine.errors import Cancelled, PglabError
    from .engine.workflows.orient import OrientMethod, OrientOptions, orient_project
    from .ops_orient import resolve_datum
    if not project.observations:
        raise UserError("The project has no image observations: orient the photos first (3 Orient)")
    datum, _note = resolve_datum(project, str(BundleOptions().datum))
    try:
        out = orient_project(copy.deepcopy(project), OrientMethod.BUNDLE,
                             OrientOptions(bundle=BundleOptions(datum=datum)))
    except Cancelled:
        raise
    except PglabError as err:
        raise UserError(f"Bundle adjustment failed ({err}): orient the photos first (3 Orient)") from err
    remember_result(project, out.bundle)
    return out.bundle


def _distance_with_sigma(result, a, b):
    """Distance [m] between the adjusted points ``a`` and ``b`` and its σ (from their joint
    covariance; without it the σ of the separate covariances, None when unknown): the engine's
    :func:`engine.measurement.distance.distance_with_sigma`."""
    from .engine.measurement.distance import distance_with_sigma
    m = distance_with_sigma(result, a, b)
    return m.distance, (m.sigma if m.sigma is not None else m.sigma_independent)


class PGLAB_OT_remove_measurement(_RemoveOne, Operator):
    """Remove a distance measurement from the list"""

    bl_idname = "pglab.remove_measurement"
    bl_label = "Remove Measurement"
    _collection, _active, _what = "measurements", "active_measurement_index", "measurement"

    def _remove(self, context, k):
        pg = context.scene.pglab
        what = f"{pg.measurements[k].point1}–{pg.measurements[k].point2}"
        pg.measurements.remove(k)
        return f"Removed the measurement {what}; {self._left(context, k)} left"
