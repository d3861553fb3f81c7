"""``pglab sfm``: structure from motion (pycolmap) + our bundle [+ georeferencing]; the chain is
:func:`engine.workflows.orient.orient_photos`."""
from __future__ import annotations

import os

from ._common import (add_in_place_argument, guard_outputs, id_list, integer, parse_selfcal, progress_printer,
                      real, stage_error, write_json)

#: field of an SfM / orientation options error → its flag
_FLAGS = {"max_image_size": "--max-size", "control_sigma_m": "--gcp-sigma", "check_ids": "--check",
          "gcp_file": "--gcp", "geo_file": "--geo", "georeference": "--gcp/--geo/--gps"}


def _policy(a):
    from ..workflows.orient import GeoreferencePolicy as G
    if a.gcp:
        return G.GCP_LIST
    if a.geo:
        return G.GEO_TXT
    return G.EXIF_GPS if a.gps else G.NONE


def orient_options(a):
    """The :class:`~engine.workflows.orient.OrientOptions` of ``pglab sfm``'s arguments."""
    from ..adjustment.bundle.options import BundleOptions
    from ..sfm.options import SfMOptions
    from ..workflows.orient import OrientOptions
    calib = parse_selfcal(a.self_calibrate)
    masker = None
    if a.masks == "auto":
        from ..surface.masks import MaskOptions
        from ..workflows.photos import auto_masker
        masker = auto_masker(MaskOptions(mode=a.masks))
    return OrientOptions(sfm=SfMOptions(max_image_size=a.max_size, matcher=a.matcher, self_calibrate=calib,
                                        masks=a.masks, auto_masker=masker),
                         bundle=BundleOptions(self_calibrate=calib), georeference=_policy(a), gcp_file=a.gcp,
                         geo_file=a.geo, check_ids=tuple(a.check or ()),
                         control_sigma_m=a.gcp_sigma)


def cmd_sfm(a):
    from ..io.project_csv import write_project
    from ..workflows.orient import GeoreferencePolicy as G, orient_photos
    from ..errors import InputError
    from ..workflows.orient import OrientMethod
    guard_outputs(a, folders=[(a.out, "--out")], inputs=[a.images, a.gcp, a.geo])
    opts = orient_options(a)
    try:
        opts.validate(OrientMethod.SFM)
    except InputError as e:
        raise stage_error(e, _FLAGS) from None
    if not a.verbose:  # COLMAP's own INFO lines; warnings and errors still show
        import pycolmap
        pycolmap.logging.minloglevel = 1
    res = orient_photos(a.images, opts, progress=progress_printer(True))
    r, geo = res.detail.sfm, res.detail.georeference
    d = {"sfm": r.to_dict()}
    st = r.stats
    print(f"SfM: {len(r.registered)}/{len(r.registered) + len(r.unregistered)} images oriented, "
          f"mean reprojection error {st.get('mean_reprojection_error_px', float('nan')):.3f} px")
    for cid, c in r.project.cameras.items():
        print(f"  camera {cid}: f {c.f:.2f} px, cx {c.cx:.2f}, cy {c.cy:.2f}, k1 {c.k1:.5f}")
    if r.unregistered:
        print(f"  not oriented: {', '.join(r.unregistered)}")
        for n in r.unregistered:  # why (engine.sfm.recovery)
            print(f"    {r.unregistered_reasons.get(n, n)}")
    if geo is not None and geo.policy == G.GCP_LIST:
        g = geo.result
        d["georeference"] = g.to_dict()
        d["crs"] = geo.crs
        n_gcp = sum(1 for pt in res.project.points.values() if pt.role in ("control", "check"))
        print(f"georeferenced to {n_gcp} GCPs ({geo.crs}); see result.json for residuals")
        for key, rmse in (("control", res.control_rmse), ("check", res.check_rmse)):
            if rmse:
                print(f"  {key} RMSE X %s  Y %s  Z %s" % tuple("-" if v is None else f"{v:.4f}" for v in rmse))
    elif geo is not None:
        g = geo.result
        d["gps"] = g.to_dict()
        print(f"georeferenced to the camera positions ({'geo.txt' if a.geo else 'EXIF GPS'}): "
              f"{len(g.used)} used, {len(g.rejected)} rejected, residual RMS {g.gps_rms:.3f} m")
    write_project(res.project, a.out)
    write_json(os.path.join(a.out, "result.json"), d, strict=True)
    print(f"project written to {a.out} (result.json inside)")
    return d


def add_commands(add) -> None:
    from ..options import choices, option_default
    from ..sfm.options import MaskMode, Matcher, SfMOptions
    from ..workflows.orient import OrientOptions
    p = add("sfm", cmd_sfm, "structure from motion (pycolmap) + bundle adjustment [+ georeferencing to GCPs]")
    p.add_argument("images", help="folder of photos")
    p.add_argument("--out", required=True, help="project folder to write (a non-empty one needs --overwrite)")
    add_in_place_argument(p)
    p.add_argument("--gcp", help="ODM/OpenSfM gcp_list.txt")
    p.add_argument("--check", type=id_list, help="comma-separated GCP names used as check points")
    p.add_argument("--gcp-sigma", type=real(1e-9, 1e9), default=option_default(OrientOptions, "control_sigma_m"),
                   help="σ of the GCP coordinates [m]")
    p.add_argument("--gps", action="store_true", help="without --gcp: georeference to the photos' EXIF GPS")
    p.add_argument("--geo", help="without --gcp: georeference to the camera positions of an ODM geo.txt")
    p.add_argument("--max-size", type=integer(-1, 100_000), default=option_default(SfMOptions, "max_image_size"),
                   help="largest image side for SIFT [px] (-1 = full size)")
    p.add_argument("--matcher", default=str(option_default(SfMOptions, "matcher")), choices=choices(Matcher))
    p.add_argument("--self-calibrate", default=",".join(option_default(SfMOptions, "self_calibrate")), type=str,
                   help="IO parameters estimated by our bundle")
    p.add_argument("--masks", default=str(option_default(SfMOptions, "masks")), choices=choices(MaskMode),
                   help="no SIFT features in the background: none, files (the photos' <photo>.mask.png), "
                        "auto (those files, else automatic masks of a uniform or dark background)")
    p.add_argument("--verbose", action="store_true", help="show COLMAP's log lines")
