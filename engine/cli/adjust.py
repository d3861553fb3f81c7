"""``pglab adjust`` (bundle block adjustment of a project) and ``pglab bal`` (BAL problems)."""
from __future__ import annotations

from ._common import (add_bundle_arguments, add_function_tolerance_argument, add_in_place_argument, bundle_default,
                      guard_outputs, integer, orient_bundle, progress_printer, table)


def cmd_adjust(a):
    """The bundle method of :func:`engine.workflows.orient.orient_project`; prints its BundleResult."""
    from ..measurement.project_frame import has_scale
    from ..report.html import UNSCALED_NOTE
    from ..report.text import bundle_report_text
    guard_outputs(a, folders=[(a.out, "--out"), (a.colmap, "--colmap")], inputs=[a.project], project_out=True)
    p, res = orient_bundle(a)
    d = res.bundle.to_dict()
    print(bundle_report_text(d))
    if not has_scale(p):
        print(UNSCALED_NOTE)
    if a.out:
        from ..io.project_csv import write_project
        write_project(p, a.out)
        print(f"adjusted project written to {a.out}")
    if a.colmap:
        from ..io.colmap_text import write_colmap_text
        write_colmap_text(p, a.colmap)
        print(f"adjusted model written as COLMAP text to {a.colmap}")
    return d


def cmd_bal(a):
    from ..adjustment.bal_adjust import solve_bal
    r = solve_bal(a.file, max_iterations=a.max_iterations, drop_behind=not a.keep_behind,
                  function_tolerance=a.function_tolerance, progress=progress_printer(a.progress))
    print(table([[k, v] for k, v in r.items() if not isinstance(v, (list, dict))], ["item", "value"], ".8g"))
    return r


def add_commands(add) -> None:
    p = add("adjust", cmd_adjust, "bundle block adjustment of a project folder")
    p.add_argument("project")
    add_bundle_arguments(p)
    p.add_argument("--out", help="write the adjusted project folder here (not the input folder unless --in-place)")
    p.add_argument("--colmap", help="write the adjusted model as COLMAP text (cameras/images/points3D.txt) here")
    p.add_argument("--progress", action="store_true", help="print progress lines on stderr")
    add_in_place_argument(p)
    p = add("bal", cmd_bal, "solve a BAL problem (Snavely camera model)")
    p.add_argument("file")
    p.add_argument("--max-iterations", type=integer(1, 100_000), default=bundle_default("max_iterations"),
                   help="Levenberg–Marquardt iterations, 1 to 100000")
    add_function_tolerance_argument(p)
    p.add_argument("--keep-behind", action="store_true", help="keep observations behind their camera")
    p.add_argument("--progress", action="store_true")
