"""SfM benchmark on Sceaux Castle (11 × 2832×2128 px): wall time per stage.

Runs the workflow's SfM (:func:`engine.workflows.orient.orient_photos`, free frame: that is
:func:`engine.sfm.reconstruction.run_sfm`) with ``num_threads`` COLMAP threads (default 2) at the
given SIFT size (default ``SfMOptions.max_image_size``, 3000 px, i.e. the full 2832 px
resolution) and prints the times
from ``SfMResult.stats["seconds"]`` (features, matching, mapping, conversion, our bundle,
total), the registration and the reprojection figures.

    .venv/bin/python benchmarks/bench_sfm.py [--size 3000] [--threads 2] [--time-limit 300]

``--time-limit`` (seconds) cancels the run through the progress callback when it takes
longer (then rerun with ``--size 2000``).  ``--data`` defaults to ``../shared/data``.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import time

from _common import sceaux_images
from engine.errors import Cancelled
from engine.sfm.options import SfMOptions, option_default
from engine.workflows.orient import GeoreferencePolicy, OrientOptions, orient_photos

ROOT = pathlib.Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--size", type=int, default=option_default(SfMOptions, "max_image_size"),
                    help="SIFT max_image_size (px); -1 = full")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--features", type=int, default=option_default(SfMOptions, "max_num_features"))
    ap.add_argument("--time-limit", type=float, default=300.0)
    ap.add_argument("--json", default=None, help="also write the stats to this file")
    a = ap.parse_args(argv)
    images = sceaux_images(a.data)
    if images is None:
        return 2
    t0 = time.perf_counter()
    last = {"msg": ""}

    def progress(frac, msg):
        last["msg"] = msg
        return (time.perf_counter() - t0) < a.time_limit

    opts = OrientOptions(sfm=SfMOptions(max_image_size=a.size, max_num_features=a.features, num_threads=a.threads),
                         georeference=GeoreferencePolicy.NONE)
    try:
        res = orient_photos(images, opts, progress=progress).detail.sfm
    except Cancelled:
        print(f"cancelled after {time.perf_counter() - t0:.1f} s (limit {a.time_limit} s) at: {last['msg']}")
        return 1
    st = res.stats
    s = st["seconds"]
    cam = next(iter(res.project.cameras.values()))
    print(f"Sceaux Castle, SIFT size {a.size}, {a.features} features, {a.threads} threads")
    for k in ("features", "matching", "mapping", "conversion", "bundle", "total"):
        print(f"  {k:<11s} {s.get(k, float('nan')):8.2f} s")
    print(f"  registered  {st['n_registered']}/{st['n_images']}")
    print(f"  points / observations  {st['n_points']} / {st['n_observations']}  "
          f"(mean track {st['mean_track_length']:.2f})")
    kp = st.get("n_keypoints") or {}
    if kp:
        print(f"  mean keypoints / image {sum(kp.values()) / len(kp):.0f}, verified pairs {st.get('n_verified_pairs')}")
    print(f"  reprojection: COLMAP {st['colmap_mean_reprojection_error_px']:.3f} px, ours mean "
          f"{st['mean_reprojection_error_px']:.3f} px, RMS {st['rms_reprojection_error_px']:.3f} px")
    if res.bundle is not None:
        print(f"  bundle: {res.bundle.iterations} it., sigma0 {res.bundle.sigma0:.3f}")
    print(f"  f = {cam.f:.1f} px ({(cam.f / 2905.88 - 1) * 100:+.2f} % vs 2905.88), k1 = {cam.k1:.4g}")
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(st, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
