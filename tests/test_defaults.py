"""The defaults a user gets are the engine's: from ``pglab``, from the add-on and from the sample.

Every stage's defaults are written once, in its options dataclass (``SfMOptions``,
``BundleOptions``, ``OrientOptions``, ``SurfaceOptions`` = the ``standard`` profile,
``DenseOptions``, ``MeshOptions``, ``TextureOptions``, ``ExportOptions``, ``OrthoOptions``) or,
for a stage function without one, in its signature (:func:`engine.options.param_default`).

* Command line: every option of every ``pglab`` command that has a default is either listed in
  :data:`CLI_ENGINE_DEFAULTS` (and equal to the engine's value) or in :data:`CLI_OWN` (a choice
  of the command itself, with no engine counterpart); a new flag with a literal default fails
  here.  Flags whose default comes from the profile are None in argparse: the options the
  command builds from its arguments (``engine.cli.<module>.*_options``) are compared instead —
  what the user ends up with.
* Add-on: the RNA defaults of the registered operators and property groups (looked up through
  ``bpy.ops`` and the scene's pointer properties, not the add-on's modules).
* Sample: ``blend_samples/pipeline.py --print-options`` on a dataset without hints.
"""
from __future__ import annotations

import argparse
import json

import pytest
from helpers import run_script

from engine.adjustment.bundle.options import BundleOptions
from engine.options import option_default, param_default
from engine.ortho.orthophoto import OrthoOptions
from engine.sfm.options import SfMOptions
from engine.surface.dense import DenseOptions
from engine.surface.mesh import MeshOptions
from engine.surface.texture import TextureOptions
from engine.workflows.orient import OrientOptions
from engine.workflows.surface import DEFAULT_PROFILE, ExportOptions, SurfaceOptions


def _bundle(name):
    return option_default(BundleOptions, name)


def _orient(name):
    return option_default(OrientOptions, name)


def _sfm(name):
    return option_default(SfMOptions, name)


def _joined(names) -> str:
    return ",".join(map(str, names))


def _cli_engine_defaults() -> dict:
    from engine.measurement.measure import measure_point  # noqa: F401  (its defaults: CLI None)
    from engine.orientation.epipolar import resample_normal_case
    from engine.orientation.interior import fit_fiducials
    from engine.ortho.rectify import rectify
    from engine.surface.dsm import GroundFilterOptions, dsm_from_cloud
    from engine.surface.mesh import mesh_from_dem
    from engine.planning.flight_plan import plan_flight
    from engine.surface.masks import MaskOptions
    from engine.workflows.surface import DSMOptions

    bundle = {"self_calibrate": _joined(_bundle("self_calibrate")), "robust": _bundle("robust"),
              "datum": _bundle("datum"), "sigma_px": _bundle("image_sigma_px")}
    d = {("resection", "roles"): _joined(_orient("roles")), ("dlt", "roles"): _joined(_orient("roles")),
         ("absolute", "type"): _orient("absolute_kind"),
         ("interior", "model"): param_default(fit_fiducials, "model"),
         ("epipolar", "resampling"): param_default(resample_normal_case, "method"),
         ("bal", "max_iterations"): _bundle("max_iterations"),
         ("sfm", "gcp_sigma"): _orient("control_sigma_m"), ("sfm", "max_size"): _sfm("max_image_size"),
         ("sfm", "matcher"): _sfm("matcher"), ("sfm", "self_calibrate"): _joined(_sfm("self_calibrate")),
         ("sfm", "masks"): _sfm("masks"),
         ("dense", "masks"): MaskOptions().mode, ("texture", "masks"): MaskOptions().mode,
         ("dense", "profile"): DEFAULT_PROFILE, ("dense", "min_views"): DenseOptions().min_views,
         ("dense", "depth_tolerance"): DenseOptions().depth_tolerance,
         ("dense", "block_size"): DenseOptions().block_size, ("dense", "mode"): DenseOptions().sgbm_mode,
         ("dense", "refine"): DenseOptions().refine, ("dense", "dsm_stat"): param_default(dsm_from_cloud, "stat"),
         ("dense", "max_window"): GroundFilterOptions().max_window_m,
         ("mesh", "profile"): DEFAULT_PROFILE, ("mesh", "trim"): MeshOptions().trim_factor,
         ("mesh", "threads"): MeshOptions().num_threads, ("mesh", "dsm_step"): param_default(mesh_from_dem, "step"),
         ("texture", "profile"): DEFAULT_PROFILE, ("texture", "padding"): TextureOptions().padding,
         ("texture", "formats"): _joined(ExportOptions().formats), ("texture", "origin"): ExportOptions().origin,
         ("ortho", "resampling"): OrthoOptions().resampling, ("ortho", "feather"): OrthoOptions().feather_px,
         ("ortho", "tile"): OrthoOptions().tile_px, ("rectify", "resampling"): param_default(rectify, "resampling"),
         # the size limits (docs/data_safety.md)
         ("plan", "max_images"): param_default(plan_flight, "max_images"),
         ("dense", "max_pixels"): DenseOptions().max_pixels, ("dense", "max_cells"): DSMOptions().max_cells,
         ("mesh", "max_faces"): MeshOptions().max_faces, ("texture", "max_pixels"): SurfaceOptions().max_texture_pixels,
         ("ortho", "max_pixels"): OrthoOptions().max_pixels, ("rectify", "max_pixels"): OrthoOptions().max_pixels}
    for cmd in ("relative", "model"):
        d[(cmd, "method")] = _orient("relative_method")
        d[(cmd, "bx")] = _orient("bx")
    for cmd in ("adjust", "report"):
        d.update({(cmd, k): v for k, v in bundle.items()})
    return d


#: options with a default that is the command's own choice (no engine counterpart)
CLI_OWN = {
    ("block", "method"),        # which block adjustment function (engine.cli.orient._BLOCK_METHODS)
    ("transform2d", "type"),    # fit_transform2d has no default kind: the command picks affine
    ("transform3d", "type"),    # which 3D transformation function
    ("report", "angle_unit"),   # the report's unit of the σ of ω φ κ (report_sections' own default too)
}


def _subcommands():
    from engine.cli.app import build_parser
    ap = build_parser()
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices


def _with_default(parser):
    for act in parser._actions:
        if act.dest in ("help", "json") or act.default in (None, False, argparse.SUPPRESS):
            continue
        yield act


def test_every_cli_default_is_the_engines():
    expected = _cli_engine_defaults()
    unknown, wrong, seen = [], [], set()
    for cmd, parser in _subcommands().items():
        for act in _with_default(parser):
            key = (cmd, act.dest)
            seen.add(key)
            if key in CLI_OWN:
                continue
            if key not in expected:
                unknown.append(f"pglab {cmd} {act.option_strings[0]} = {act.default!r}")
            elif act.default != expected[key] and act.default != str(expected[key]):
                wrong.append(f"pglab {cmd} {act.option_strings[0]} = {act.default!r}, engine {expected[key]!r}")
    assert not unknown, "defaults written in the command line (take them from the engine):\n" + "\n".join(unknown)
    assert not wrong, "command-line defaults that differ from the engine's:\n" + "\n".join(wrong)
    assert set(expected) | CLI_OWN == seen, "stale entries in the tables of this test"


def _args(*argv):
    from engine.cli.app import build_parser
    return build_parser().parse_args(list(argv))


def _validated(opt):
    opt.validate()
    return opt


def test_cli_options_are_the_engines(tmp_path):
    """What a user ends up with when giving no option: the options each command builds."""
    from engine.cli import _common, dense, mesh, ortho, sfm

    std = _validated(SurfaceOptions()).to_dict()
    assert dense.surface_options(_args("dense", "P")).to_dict() == std
    assert mesh.mesh_options(_args("mesh", "P")).to_dict() == std
    assert mesh.texture_options(_args("texture", "P")).to_dict() == std
    assert ortho.ortho_options(_args("ortho", "P", "--out", "O")).to_dict() == _validated(OrthoOptions()).to_dict()
    for cmd in ("adjust", "report"):
        argv = [cmd, "P"] + (["--out", "R.html"] if cmd == "report" else [])
        assert _common.bundle_options(_args(*argv)) == _validated(BundleOptions())
    o = sfm.orient_options(_args("sfm", "IMAGES", "--out", "O")).validate()
    assert o.sfm == SfMOptions().validate()
    # pglab sfm self-calibrates the georeferenced bundle like the SfM bundle; without --gcp/--gps/
    # --geo it keeps the free frame (OrientOptions' "auto" policy does the same without a project)
    assert o.bundle == BundleOptions(self_calibrate=_sfm("self_calibrate")).validate()
    assert str(o.georeference) == "none" and o.control_sigma_m == _orient("control_sigma_m")


def test_cli_measure_plan_block_defaults_are_the_engine_functions():
    """``pglab measure`` / ``plan`` / ``block`` leave their defaults to the engine functions (None)."""
    for argv, dests in ((("measure", "P", "--point", "X"), ("method", "half_size", "r_min", "r_max", "max_move")),
                        (("plan", "--f-mm", "1", "--width-px", "1", "--height-px", "1", "--pixel-um", "1",
                          "--area", "0,0,1,1", "--gsd", "1"), ("p", "q", "terrain", "direction")),
                        (("block", "M", "C"), ("sigma",))):
        a = _args(*argv)
        assert all(getattr(a, d) is None for d in dests), argv


# ------------------------------------------------------------------------------ the add-on
def _props(rna) -> dict:
    return {p.identifier: p.default for p in rna.properties if p.identifier != "rna_type" and hasattr(p, "default")}


def _operator(bpy, name) -> dict:
    return _props(getattr(bpy.ops.pglab, name).get_rna_type())


def _property_group(bpy, identifier) -> dict:
    """The RNA defaults of the add-on's property group ``identifier`` (found through the scene)."""
    seen = set()

    def walk(rna):
        for p in rna.properties:
            ft = getattr(p, "fixed_type", None) if p.type == "POINTER" else None
            if ft is None or ft.identifier in seen:
                continue
            if ft.identifier == identifier:
                return ft
            if ft.identifier.startswith("PGLAB"):
                seen.add(ft.identifier)
                found = walk(ft)
                if found is not None:
                    return found
        return None

    rna = walk(bpy.types.Scene.bl_rna)
    assert rna is not None, f"no property group {identifier} under the scene"
    return _props(rna)


def _close(a, b) -> bool:
    """RNA floats are float32."""
    if isinstance(b, float) or isinstance(a, float):
        return a == pytest.approx(b, rel=1e-6)
    return a == b or a == str(b)


#: add-on properties meaning "automatic" / "off" by a sentinel (the engine's None)
_NONE_SENTINEL = {"octree_depth": 0, "voxel_size": 0.0, "padding": -1}


@pytest.mark.bpy
def test_addon_defaults_are_the_engines(blender):
    import bpy

    from engine.measurement.measure import measure_point

    bad = []

    def same(where, got, want):
        for k, v in want.items():
            if k not in got:
                bad.append(f"{where}: no property {k}")
            elif not _close(got[k], v):
                bad.append(f"{where}.{k} = {got[k]!r}, engine {v!r}")

    bundle = {"self_calibrate": _joined(_bundle("self_calibrate")), "robust": _bundle("robust"),
              "snoop": _bundle("snoop"), "remove_blunders": _bundle("remove_blunders"),
              "image_sigma_px": _bundle("image_sigma_px")}
    same("pglab.orient", _operator(bpy, "orient"),
         {**bundle, "max_image_size": _sfm("max_image_size"), "images": _joined(_orient("images")),
          "left": _orient("left"), "right": _orient("right"), "datum": _bundle("datum"),
          "max_num_features": _sfm("max_num_features"), "matcher": _sfm("matcher")})
    same("PGLAB_PG_settings", _property_group(bpy, "PGLAB_PG_settings"),
         {k: bundle[k] for k in ("robust", "snoop", "remove_blunders", "image_sigma_px")}
         | {"gcp_sigma": _orient("control_sigma_m"), "datum": _bundle("datum"),
            "sfm_max_image_size": _sfm("max_image_size"), "sfm_matcher": _sfm("matcher"),
            "sfm_max_features": _sfm("max_num_features")})
    r_min, r_max = param_default(measure_point, "radius_px_range")
    same("pglab.measure_point", _operator(bpy, "measure_point"),
         {"method": param_default(measure_point, "method"), "half_size": param_default(measure_point, "half_size"),
          "r_min": r_min, "r_max": r_max})
    settings = SurfaceOptions().settings()
    surface = {"profile": DEFAULT_PROFILE, "target_faces": settings["target_faces"],
               "max_image_size": settings["dense_image_size"], "pairs_per_image": settings["pairs_per_image"],
               "octree_depth": settings["octree_depth"], "voxel_size": settings["mesh_voxel"],
               "texture_size": settings["texture_size"], "padding": settings["uv_padding"]}
    surface = {k: (_NONE_SENTINEL[k] if v is None else v) for k, v in surface.items()}
    same("PGLAB_PG_surface", _property_group(bpy, "PGLAB_PG_surface"), surface)
    for op, keys in (("build_mesh", ("target_faces", "max_image_size", "pairs_per_image", "octree_depth",
                                     "voxel_size")),
                     ("uv_unwrap", ("texture_size", "padding")), ("texture", ("texture_size",))):
        same(f"pglab.{op}", _operator(bpy, op), {k: surface[k] for k in keys})
    assert not bad, "add-on defaults that differ from the engine's:\n" + "\n".join(bad)


@pytest.mark.bpy
def test_addon_choices_are_the_engines(blender):
    """The ortho planes are the engine's PlaneKind (in its order); the measuring refinements are
    measure_point's methods plus the add-on's "none"; the robust losses are RobustLoss; the
    datums are Datum (without "none"), the SfM matchers Matcher."""
    import bpy

    from engine.adjustment.bundle.options import RobustLoss
    from engine.options import choices
    from engine.ortho.frames import PlaneKind

    def items(rna, name):
        return [i.identifier for i in rna.properties[name].enum_items]

    settings = bpy.types.Scene.bl_rna.properties["pglab"].fixed_type.properties["settings"].fixed_type
    ortho = bpy.types.Scene.bl_rna.properties["pglab_ortho"].fixed_type
    assert items(ortho, "plane") == items(bpy.ops.pglab.render_ortho.get_rna_type(), "plane") == choices(PlaneKind)
    measure = bpy.ops.pglab.measure_point.get_rna_type()
    assert items(measure, "method") == items(settings, "measure_method") == ["none", "lsm", "circle"]
    orient = bpy.ops.pglab.orient.get_rna_type()
    assert items(orient, "robust") == items(settings, "robust") == choices(RobustLoss)
    # the datums of the bundle: the engine's Datum without "none" (a BAL-only minimisation)
    from engine.adjustment.bundle.options import Datum
    from engine.sfm.options import Matcher
    assert items(orient, "datum") == items(settings, "datum") == [d for d in choices(Datum) if d != "none"]
    assert items(orient, "matcher") == items(settings, "sfm_matcher") == choices(Matcher)


# ------------------------------------------------------------------------------ the sample
def test_sample_defaults_are_the_engines(tmp_path):
    """``pipeline.py`` on a dataset without hints: the engine's SfM and surface options, except
    the job's own choices listed here."""
    (tmp_path / "images").mkdir()
    for name in ("a.jpg", "b.jpg"):
        (tmp_path / "images" / name).write_bytes(b"")
    p = run_script("blend_samples/pipeline.py", "--print-options", "--data", tmp_path)
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout)
    sfm = json.loads(json.dumps({k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(SfMOptions()).items()
                                 if k != "progress"}, default=str))
    # the job's own: COLMAP and Poisson threads capped (--threads, the shared 2-core machine)
    assert got["sfm"].pop("num_threads") == 2 and sfm.pop("num_threads") == -1
    assert got["sfm"] == sfm
    std = _validated(SurfaceOptions()).to_dict()
    # the job's own: Poisson threads (--threads); no voxel filter in a free SfM frame; the export
    # keeps world coordinates in OBJ / PLY and adds the dense cloud
    for d in (got["surface"], std):
        d["mesh"].pop("num_threads")
        d["mesh"].pop("voxel_size")
        d.pop("export")
    assert got["surface"] == std
