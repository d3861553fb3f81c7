"""The one guarded runner of the add-on: every operator's work runs through :func:`guarded`.

Contract
--------
Before the work, :class:`SceneSnapshot` records the scene state an operator may change:

* every PGLab property group attached to the scene (``scene.pglab``, ``scene.pglab_surface``,
  …) as Blender stores it: every value set, every collection item, the custom keys such as the
  σ0 backing value (:func:`dump_groups`; put back without running update callbacks);
* the data blocks that exist (objects, collections, cameras, meshes, materials, images, …, by
  their session uid);
* every object's name, transform (``matrix_basis``), visibility, object data, custom keys,
  collections and the material slots of its data; the selection and the active object;
* the scene's camera and world and the render resolution (set by the project import).

The work then runs and returns its message (or a set of operator return flags, passed
through).  Data blocks it wants to delete go through :func:`remove_later`: they leave the scene
at once but are only removed when the run succeeds.  On **any** exception the scene is put
back exactly: the new data blocks are removed, the property groups and object states restored
(the objects waiting for removal come back), and when the project objects (camera objects,
point empties, image planes) were touched they are rebuilt from the restored project
(:func:`addon.scene_project.update_objects`).  Then the operator reports:

* :class:`engine.errors.Cancelled` → ``{'WARNING'}`` ``Cancelled: <operator> (<stage>)``;
* any other :class:`engine.errors.PglabError` (the engine's ``InputError`` as
  ``file:line: field: problem``, ``DegenerateGeometryError``, the add-on's :class:`UserError`)
  and ``OSError`` → ``{'ERROR'}`` with the message;
* anything else (a bug, ``MemoryError``, a missing module …) → ``{'ERROR'}``
  ``<TypeName>: <message>`` and the traceback printed to the console;

and returns ``{'CANCELLED'}``.  ``scene.pglab.status`` — the one field recording the last
operation — is set to the report line.  ``KeyboardInterrupt`` / ``SystemExit`` restore the
scene and propagate.
"""
from __future__ import annotations

import traceback

import bpy

from .engine.errors import Cancelled, PglabError

__all__ = ["UserError", "SceneSnapshot", "guarded", "remove_later", "dump_groups", "load_groups", "failure_report"]

#: bpy.data collections whose new data blocks a failed operator removes (objects first)
DATA_KINDS = ("objects", "collections", "cameras", "lights", "meshes", "curves", "materials", "node_groups",
              "textures", "images", "worlds")
#: custom keys that mark the objects built from the project (:mod:`addon.scene_project`)
_PROJECT_KEYS = ("pglab_image", "pglab_point", "pglab_plane")
_RENDER_ATTRS = ("resolution_x", "resolution_y", "resolution_percentage", "pixel_aspect_x", "pixel_aspect_y")


class UserError(PglabError):
    """A problem the user can fix (nothing selected, no project, unsaved .blend …): reported as
    its message, like every engine error."""


# ============================================================================ property groups
def _plain(v):
    """An ID-property value as plain Python (groups → dict, arrays → list)."""
    if hasattr(v, "to_dict"):
        return v.to_dict()
    if hasattr(v, "to_list"):
        return v.to_list()
    return v


def _custom_keys(struct, registered) -> dict:
    return {k: _plain(struct[k]) for k in struct.keys() if k not in registered}


def _group_names() -> list:
    """The scene's PGLab pointer properties (``pglab``, ``pglab_surface``, …)."""
    return [p.identifier for p in bpy.types.Scene.bl_rna.properties
            if p.identifier.startswith("pglab") and p.type == 'POINTER']


def _storage(scene, create: bool = False):
    """The ID properties holding the values of the scene's registered properties: Blender 5's
    system properties, the scene's own ID properties before (None: nothing stored yet)."""
    get = getattr(scene, "bl_system_properties_get", None)
    return scene if get is None else get(do_create=create)


def dump_groups(scene) -> dict:
    """``{group name: its stored values as plain Python}`` of the scene's PGLab property groups
    — every value set, collection item and custom key, exactly as Blender stores them (``{}``:
    all defaults); :func:`load_groups` puts them back."""
    storage = _storage(scene)
    keys = set(storage.keys()) if storage is not None else set()
    return {k: storage[k].to_dict() if k in keys else {} for k in _group_names()}


def load_groups(scene, saved: dict) -> None:
    """Put a :func:`dump_groups` back (groups that differ only; no update callbacks run)."""
    now = dump_groups(scene)
    for name, values in saved.items():
        if now.get(name) == values:
            continue
        storage = _storage(scene, create=True)
        if name in storage.keys():
            group = storage[name]
            group.clear()
            group.update(values)
        else:
            storage[name] = values


# ============================================================================ snapshot
_OBJECT_REGISTERED = None


def _object_registered():
    global _OBJECT_REGISTERED
    if _OBJECT_REGISTERED is None:
        _OBJECT_REGISTERED = frozenset(p.identifier for p in bpy.types.Object.bl_rna.properties)
    return _OBJECT_REGISTERED


def _uid(idblock):
    """The session-unique id of a data block (never reused, unlike its memory address)."""
    return None if idblock is None else idblock.session_uid


def _name(idblock):
    return None if idblock is None else idblock.name


def _uids(kind: str) -> set:
    return {x.session_uid for x in getattr(bpy.data, kind)}


def _object_data() -> dict:
    """``{session uid: data block}`` of the kinds of object data the add-on makes."""
    return {x.session_uid: x for kind in ("cameras", "lights", "meshes", "curves")
            if hasattr(bpy.data, kind) for x in getattr(bpy.data, kind)}


class _ObjectState:
    """What an operator may change on an existing object."""

    __slots__ = ("obj", "name", "matrix", "trs", "hide_viewport", "hide_render", "data", "custom", "collections",
                 "materials", "project")

    def __init__(self, obj):
        self.obj = obj
        self.name = obj.name
        self.matrix = obj.matrix_basis.copy()
        # the components Blender composes matrix_basis of: put back exactly (setting a matrix
        # decomposes it again, off by float32 rounding for a rotated object)
        self.trs = (obj.rotation_mode, obj.location.copy(), obj.rotation_euler.copy(),
                    obj.rotation_quaternion.copy(), tuple(obj.rotation_axis_angle), obj.scale.copy())
        self.hide_viewport, self.hide_render = obj.hide_viewport, obj.hide_render
        self.data = _uid(obj.data)
        self.custom = _custom_keys(obj, _object_registered())
        self.collections = {_uid(c): c for c in obj.users_collection}
        mats = getattr(obj.data, "materials", None)
        self.materials = None if mats is None else [_uid(m) for m in mats]
        self.project = any(k in self.custom for k in _PROJECT_KEYS)

    def restore_data(self, data_by_uid: dict) -> None:
        """The object's data block back (when it was replaced and still exists)."""
        obj = self.obj
        if _uid(obj.data) != self.data and self.data in data_by_uid:
            obj.data = data_by_uid[self.data]

    def restore(self, data_by_uid: dict) -> None:
        obj = self.obj
        if obj.name != self.name:
            obj.name = self.name
        self.restore_data(data_by_uid)
        if obj.matrix_basis != self.matrix:
            mode, loc, euler, quat, axis_angle, scale = self.trs
            obj.rotation_mode = mode
            obj.location, obj.rotation_euler, obj.rotation_quaternion = loc, euler, quat
            obj.rotation_axis_angle, obj.scale = axis_angle, scale
        if obj.hide_viewport != self.hide_viewport:
            obj.hide_viewport = self.hide_viewport
        if obj.hide_render != self.hide_render:
            obj.hide_render = self.hide_render
        registered = _object_registered()
        for key in [k for k in obj.keys() if k not in registered and k not in self.custom]:
            del obj[key]
        for key, value in self.custom.items():
            if key not in obj.keys() or _plain(obj[key]) != value:
                obj[key] = value
        now = {_uid(c): c for c in obj.users_collection}
        for uid, coll in self.collections.items():
            if uid not in now:
                try:
                    coll.objects.link(obj)
                except (ReferenceError, RuntimeError):
                    pass  # the collection is gone
        for uid, coll in now.items():
            if uid not in self.collections:
                coll.objects.unlink(obj)
        mats = getattr(obj.data, "materials", None)
        if self.materials is not None and mats is not None and _uid(obj.data) == self.data \
                and [_uid(m) for m in mats] != self.materials:
            by_uid = {m.session_uid: m for m in bpy.data.materials}
            mats.clear()
            for uid in self.materials:
                mats.append(by_uid.get(uid))


class SceneSnapshot:
    """The scene state an operator may change (see the module docstring); :meth:`restore` puts it
    back.  ``SceneSnapshot(context)`` takes it."""

    def __init__(self, context):
        scene = self.scene = context.scene
        self.view_layer = getattr(context, "view_layer", None) or scene.view_layers[0]
        self.groups = dump_groups(scene)
        self.blocks = {k: _uids(k) for k in DATA_KINDS if hasattr(bpy.data, k)}
        self.objects = {o.session_uid: _ObjectState(o) for o in bpy.data.objects}
        self.image_planes = any(s.custom.get("pglab_plane") is not None for s in self.objects.values())
        # by name: a removed project object comes back as a new object of the same name
        self.scene_attrs = {"camera": _name(scene.camera), "world": _name(scene.world)}
        self.render = {k: getattr(scene.render, k) for k in _RENDER_ATTRS}
        vl = self.view_layer
        self.selected = {o.name for o in vl.objects if o.select_get(view_layer=vl)}
        self.active = _name(vl.objects.active)

    # ------------------------------------------------------------------ what changed
    def new_blocks(self, kind: str) -> list:
        """The data blocks of ``bpy.data.<kind>`` made since the snapshot."""
        before = self.blocks[kind]
        return [x for x in getattr(bpy.data, kind) if x.session_uid not in before]

    def changed_groups(self) -> list:
        """Names of the scene's PGLab property groups that differ from the snapshot."""
        now = dump_groups(self.scene)
        return [k for k, values in self.groups.items() if now.get(k) != values]

    # ------------------------------------------------------------------ restore
    def restore(self) -> None:
        """Put the scene back as it was when the snapshot was taken."""
        scene = self.scene
        pg_changed = "pglab" in self.changed_groups()
        data_by_uid = _object_data()
        alive = _uids("objects")
        for uid, state in self.objects.items():  # the old data back before the new is removed
            if uid in alive:
                state.restore_data(data_by_uid)
        _remove_blocks({kind: self.new_blocks(kind) for kind in self.blocks})
        load_groups(scene, self.groups)
        alive = _uids("objects")
        if pg_changed or any(s.project for uid, s in self.objects.items() if uid not in alive):
            self._rebuild_project_objects()
            alive = _uids("objects")
        data_by_uid = _object_data()
        for uid, state in self.objects.items():
            if uid in alive:
                try:
                    state.restore(data_by_uid)
                except (ReferenceError, RuntimeError, TypeError, AttributeError) as err:
                    print(f"Photogrammetry Lab: could not restore the object {state.name}: {err}")
        for attr, coll in (("camera", bpy.data.objects), ("world", bpy.data.worlds)):
            want = self.scene_attrs[attr]
            if _name(getattr(scene, attr)) != want:
                setattr(scene, attr, coll.get(want) if want is not None else None)
        for attr, value in self.render.items():
            if getattr(scene.render, attr) != value:
                setattr(scene.render, attr, value)
        vl = self.view_layer
        vl.update()  # the view layer's bases of removed / rebuilt objects
        for o in vl.objects:
            if o is None:
                continue
            want = o.name in self.selected
            if o.select_get(view_layer=vl) != want:
                o.select_set(want, view_layer=vl)
        if _name(vl.objects.active) != self.active:
            vl.objects.active = vl.objects.get(self.active) if self.active is not None else None

    def _rebuild_project_objects(self) -> None:
        """Camera objects, image planes and point empties again from the restored project."""
        from . import scene_project
        try:
            project = scene_project.project_from_scene(self.scene)
            scene_project.update_objects(self.scene, project, self.image_planes)
        except Exception as err:  # noqa: BLE001 - the user gets the original error
            print(f"Photogrammetry Lab: could not rebuild the project objects: {err}")
            traceback.print_exc()


def _remove_blocks(by_kind: dict) -> None:
    """Remove data blocks (``{bpy.data kind: [blocks]}``), all at once or one by one."""
    blocks = [x for kind in DATA_KINDS for x in by_kind.get(kind, ())]
    if not blocks:
        return
    try:
        bpy.data.batch_remove(blocks)
        return
    except (ReferenceError, RuntimeError, TypeError):
        pass
    for kind in DATA_KINDS:
        for x in by_kind.get(kind, ()):
            try:
                getattr(bpy.data, kind).remove(x)
            except (ReferenceError, RuntimeError):
                pass


# ============================================================================ deferred removal
#: removals waiting for the end of the guarded runs in progress (innermost last)
_PENDING: list[list] = []


def remove_later(idblock, remove) -> None:
    """Remove the data block ``idblock`` by ``remove(idblock)`` when the guarded run succeeds.

    Until then an object is only unlinked from its collections and renamed out of the way (the
    new object that replaces it gets its name), any other data block stays as it is; a failure
    puts everything back exactly.  Outside a guarded run the removal happens at once.
    """
    if not _PENDING:
        remove(idblock)
        return
    if isinstance(idblock, bpy.types.Object):
        for coll in list(idblock.users_collection):
            coll.objects.unlink(idblock)
        idblock.name = f"{idblock.name} (removed)"
    _PENDING[-1].append((idblock, remove))


def _end_run(pending, commit: bool) -> None:
    for k in range(len(_PENDING) - 1, -1, -1):
        if _PENDING[k] is pending:
            del _PENDING[k]
            break
    if commit:
        for idblock, remove in pending:
            try:
                remove(idblock)
            except ReferenceError:
                pass  # removed meanwhile
            except Exception as err:  # noqa: BLE001 - the work succeeded: a leftover, not a failure
                print(f"Photogrammetry Lab: could not remove a replaced data block: {err}")
                traceback.print_exc()


# ============================================================================ runner
def failure_report(err: BaseException, label: str) -> tuple[set, str]:
    """``(report type, line)`` of a failure (see the module docstring)."""
    if isinstance(err, Cancelled):
        what = str(err).strip()
        if what.lower().startswith("cancelled"):
            what = what[len("cancelled"):].lstrip(" :")
        return {'WARNING'}, f"Cancelled: {label}" + (f" ({what})" if what else "")
    if isinstance(err, (PglabError, OSError)):
        return {'ERROR'}, str(err) or type(err).__name__
    return {'ERROR'}, f"{type(err).__name__}: {err}" if str(err) else type(err).__name__


def guarded(op, context, work, snapshot: SceneSnapshot | None = None) -> set:
    """Run ``work()`` for the operator ``op`` under the contract of the module docstring.

    Parameters
    ----------
    op : bpy.types.Operator
        Reports go to it; ``op.bl_label`` names it in the messages.
    context : bpy.types.Context
    work : callable
        ``work() -> str | set | None``: the message of a successful run (reported as INFO and
        stored as ``scene.pglab.status``), or operator return flags (passed through).
    snapshot : SceneSnapshot, optional
        The state to restore on failure (default: taken now).

    Returns
    -------
    set
        ``{'FINISHED'}``, the flags ``work`` returned, or ``{'CANCELLED'}`` after a failure.
    """
    snap = snapshot if snapshot is not None else SceneSnapshot(context)
    pending = []
    _PENDING.append(pending)
    try:
        out = work()
    except BaseException as err:
        _end_run(pending, commit=False)
        try:
            snap.restore()
        except Exception as restore_err:  # noqa: BLE001 - never hide the original error
            print(f"Photogrammetry Lab: restoring the scene failed: {restore_err}")
            traceback.print_exc()
        if not isinstance(err, Exception):
            raise
        label = getattr(op, "bl_label", "Photogrammetry Lab")
        kind, line = failure_report(err, label)
        if not isinstance(err, (PglabError, OSError)):
            print(f"Photogrammetry Lab: {label} failed unexpectedly:")
            traceback.print_exception(type(err), err, err.__traceback__)
        op.report(kind, line)
        context.scene.pglab.status = line if kind == {'WARNING'} else f"Failed: {line}"
        return {'CANCELLED'}
    _end_run(pending, commit=True)
    if isinstance(out, set):
        return out
    if out:
        context.scene.pglab.status = str(out)
        op.report({'INFO'}, str(out))
    return {'FINISHED'}
