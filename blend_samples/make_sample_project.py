"""Generate the embedded synthetic sample project ``blend_samples/tombstone_targets/``.

A standing tombstone (slab 0.80 × 1.20 × 0.15 m on a 1.20 × 0.50 × 0.30 m base) carries
signalised targets; six convergent photos are taken from 1.8-2.2 m with a 4000 × 3000 px
camera with mild lens distortion.  Coordinates are in a 7-digit survey grid (UTM-like
E/N/height) so that float32 pitfalls show.  Image measurements get Gaussian noise
σ = 0.25 px (fixed seed), so the files are reproducible: every number within a relative and
absolute 1e-12 (the last of the 17 digits of a float depends on the machine's maths library,
so the files are compared by their numbers, never as text; engine.synthetic.compare):

    python blend_samples/make_sample_project.py            # rewrites the folder
    python blend_samples/make_sample_project.py --check    # verifies the committed files

The truth (exact camera poses, interior orientation, target coordinates) is in
``truth.json``.  Control = 8 targets spread in 3D; the rest are check points.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile

from engine.synthetic.compare import ABS, REL, folder_differences
from engine.synthetic.tombstone_targets import build

HERE = os.path.dirname(os.path.abspath(__file__))


def write(folder: str) -> None:
    from engine.io.project_csv import write_project

    proj, truth = build()
    write_project(proj, folder)
    with open(os.path.join(folder, "truth.json"), "w") as fh:
        json.dump(truth, fh, indent=1)
        fh.write("\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join(HERE, "tombstone_targets"))
    ap.add_argument("--check", action="store_true", help="regenerate to a temp dir and compare")
    a = ap.parse_args(argv)
    if a.check:
        with tempfile.TemporaryDirectory() as td:
            write(td)
            diffs = folder_differences(a.out, td, rel=REL, abs_tol=ABS)
        if diffs:
            print(f"{len(diffs)} differences (relative {REL:g}, absolute {ABS:g}):", *diffs[:20], sep="\n  ")
            return 1
        print(f"sample project is reproducible (every number within relative {REL:g} / absolute {ABS:g})")
        return 0
    os.makedirs(a.out, exist_ok=True)
    write(a.out)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
