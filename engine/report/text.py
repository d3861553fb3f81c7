"""Readable reports of adjustment results (shared by the CLI and, later, the add-on)."""
from __future__ import annotations

import math

__all__ = ["table", "bundle_report_text", "result_dict"]


def table(rows, headers, floatfmt=".4f") -> str:
    """Plain-text table of ``rows`` (lists) under ``headers`` (None prints as ``-``)."""
    def fmt(v):
        if v is None:
            return "-"
        if isinstance(v, float):
            return format(v, floatfmt) if math.isfinite(v) else str(v)
        return str(v)
    cells = [[fmt(v) for v in r] for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h) for i, h in enumerate(headers)]
    out = ["  ".join(h.rjust(w) for h, w in zip(headers, widths)), "  ".join("-" * w for w in widths)]
    out += ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in cells]
    return "\n".join(out)


def result_dict(result) -> dict:
    """The ``to_dict()`` form of a bundle result, the input of every report.

    Accepts a :class:`engine.adjustment.bundle.BundleResult`, its ``to_dict()`` (also loaded from
    a ``pglab adjust --json`` file), a ``run_sample`` result.json with the bundle under
    ``"bundle"``, and result files written before the image angles had ``_deg`` keys (``omega``
    … ``skappa`` in degrees), whose angle keys are renamed.
    """
    from ..adjustment.bundle.result import IMAGE_ANGLE_KEYS

    if hasattr(result, "to_dict"):
        return result.to_dict()
    if not isinstance(result, dict):
        raise TypeError(f"expected a BundleResult or its to_dict(), got {type(result).__name__}")
    if "sigma0" not in result and isinstance(result.get("bundle"), dict):
        result = result["bundle"]
    images = result.get("images")
    if isinstance(images, dict) and any(isinstance(e, dict) and k in e for e in images.values()
                                        for k in IMAGE_ANGLE_KEYS):
        result = dict(result)
        result["images"] = {iid: {(k + "_deg" if k in IMAGE_ANGLE_KEYS else k): v for k, v in e.items()}
                            for iid, e in images.items()}
    return result


def _g(d, k):
    v = d.get(k)
    return None if v is None else float(v)


def bundle_report_text(d, max_rows: int = 60) -> str:
    """Text report of a bundle result (a BundleResult or its ``to_dict()``, see :func:`result_dict`)."""
    d = result_dict(d)
    L = []
    s0 = d.get("sigma0")
    L.append("Bundle block adjustment")
    L.append(f"  datum: {d['datum']}   observations: {d['n_observations']}   unknowns: {d['n_unknowns']}   "
             f"redundancy: {d['redundancy']}")
    L.append(f"  sigma0 (a posteriori, unit weight): {'-' if s0 is None else f'{s0:.4f}'}   iterations: "
             f"{d['iterations']}   converged: {d['converged']} ({d['reason']})   {d['seconds']:.2f} s")
    L.append(f"  cost 1/2 sum(v'Pv): initial {d['initial_cost']:.6g}  final {d['final_cost']:.6g}")
    L.append("")
    L.append("Interior orientation")
    rows = []
    for cid, c in d["cameras"].items():
        std = c.get("std", {})
        for name in ("f", "cx", "cy", "k1", "k2", "k3", "p1", "p2", "b1", "b2"):
            if name in c.get("estimated", []) or c[name] != 0.0:
                rows.append([cid, name, c[name], std.get(name), "estimated" if name in c.get("estimated", []) else "fixed"])
    L.append(table(rows, ["camera", "param", "value", "std", ""], ".6g"))
    for w in d.get("warnings", []):
        L.append(f"  warning: {w}")
    L.append("")
    L.append("Exterior orientation (angles in degrees)")
    rows = [[iid, e["X0"], e["Y0"], e["Z0"], e["omega_deg"], e["phi_deg"], e["kappa_deg"], _g(e, "sX0"), _g(e, "sY0"),
             _g(e, "sZ0"), _g(e, "somega_deg"), _g(e, "sphi_deg"), _g(e, "skappa_deg"),
             d["image_rms"].get(iid, {}).get("rms_px")]
            for iid, e in d["images"].items()]
    L.append(table(rows[:max_rows], ["image", "X0", "Y0", "Z0", "omega", "phi", "kappa", "sX0", "sY0", "sZ0",
                                     "somega", "sphi", "skappa", "rms px"], ".4f"))
    if len(rows) > max_rows:
        L.append(f"  ... {len(rows) - max_rows} more images in the JSON")
    for key, title in (("control", "Control points: adjusted − given [m]"), ("check", "Check points: intersected − given [m]")):
        part = d.get(key) or {}
        res = part.get("residuals") or []
        if not res:
            continue
        L.append("")
        L.append(title)
        if key == "control":
            rows = [[r["point"], r["vX"], r["vY"], r["vZ"], "fixed" if r.get("fixed") else ""] for r in res]
            L.append(table(rows[:max_rows], ["point", "vX", "vY", "vZ", ""], ".4f"))
        else:
            rows = [[r["point"], r["rays"], r["dX"], r["dY"], r["dZ"]] for r in res]
            L.append(table(rows[:max_rows], ["point", "rays", "dX", "dY", "dZ"], ".4f"))
        if part.get("rmse"):
            L.append("  RMSE X %s  Y %s  Z %s" % tuple("-" if v is None else f"{v:.4f}" for v in part["rmse"]))
    bl = d.get("blunders") or []
    rm = d.get("removed") or []
    if rm:
        L.append("")
        L.append(f"Removed observations (data snooping, |w| > critical): {len(rm)}")
        L.append(table([[b["image"], b["point"], b["w"], b.get("line")] for b in rm], ["image", "point", "w", "line"], ".2f"))
    if bl:
        L.append("")
        L.append(f"Suspected blunders (Baarda w-test): {len(bl)}")
        L.append(table([[b["image"], b["point"], b["w"], b.get("line")] for b in bl[:max_rows]],
                       ["image", "point", "w", "line"], ".2f"))
    return "\n".join(L)
