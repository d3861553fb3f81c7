"""Orthophoto benchmark: bounded memory, and speed/equality against orthority (``oty frame``).

(a) memory — a 20000 × 20000 px orthophoto from a 10000 × 10000 px RGB photo (uncompressed
    TIFF opened as ``np.memmap``; DEM 1200 × 1200 cells) is streamed tile by tile into a tiled
    GeoTIFF by :func:`engine.ortho.orthophoto.write_orthophoto`; the peak resident set size of that process
    (``ru_maxrss``) is recorded.  Target < 2 GB.
(b) orthority — the NGI aerial frames of ``../shared/data/orthority_ngi_odm_testdata`` (4 × 640 ×
    1152 px, DEM 24 m) are orthorectified at 5 m by orthority's ``oty frame`` (installed in a
    throwaway venv, it needs numpy 2: ``python3 -m venv /tmp/oty_venv && /tmp/oty_venv/bin/pip
    install orthority``) and by this engine, both with bilinear (and cubic) resampling and
    bilinear DEM interpolation, Deflate output, no overviews, no internal mask.  Both run as
    separate processes and the wall time of the whole process (start-up, reading, ortho,
    writing) is taken, best of ``--repeat``.  Then the frames upsampled 4× (2560 × 4608 px,
    orthos at 1.25 m, ~16 Mpx each) so that the ortho step dominates.  Equality: our ortho is
    recomputed on orthority's exact output grid and compared pixel by pixel (mean absolute
    difference over the pixels valid in both, per band, in DN).

Run: ``.venv/bin/python benchmarks/bench_ortho.py [memory|orthority|all] [--oty /tmp/oty_venv/bin/oty]``
Results are printed and written to ``/tmp/bench_ortho/results.json``.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

DATA = os.path.join(os.path.dirname(HERE), "shared", "data", "orthority_ngi_odm_testdata")
if not os.path.isdir(DATA):
    DATA = "/work/shared/data/orthority_ngi_odm_testdata"
WORK = "/tmp/bench_ortho"
PY = sys.executable


# ------------------------------------------------------------------------------ memory
def memory_child(out_dir: str) -> dict:
    """Build the 10000² source and stream the 20000² ortho (runs in its own process)."""
    import tifffile

    from engine.geometry.camera import Camera
    from engine.geometry.collinearity import DEM
    from engine.ortho.orthophoto import write_orthophoto
    from engine.synthetic import look_at

    os.makedirs(out_dir, exist_ok=True)
    src = os.path.join(out_dir, "src_10000.tif")
    N = 10000
    mm = tifffile.memmap(src, shape=(N, N, 3), dtype=np.uint8, photometric="rgb")
    rng = np.random.default_rng(0)
    for r in range(0, N, 500):  # strip by strip: a textured pattern, never the whole image in RAM
        v, u = np.mgrid[r:r + 500, 0:N]
        mm[r:r + 500, :, 0] = ((u // 7 + v // 5) % 256).astype(np.uint8)
        mm[r:r + 500, :, 1] = ((u * 3 + v) % 251).astype(np.uint8)
        mm[r:r + 500, :, 2] = rng.integers(0, 255, (500, N), dtype=np.uint8)
    mm.flush()
    del mm
    img = tifffile.memmap(src, mode="r")
    cam = Camera("big", N, N, f=10000.0, cx=N / 2, cy=N / 2, k1=-0.02)
    X0 = np.array([500.0, 500.0, 1100.0])
    R = look_at(X0, [500.0, 500.0, 100.0], up=(0, 1, 0))
    a = np.arange(1200) - 100.0 + 0.5
    A, B = np.meshgrid(a, a[::-1])
    z = (100.0 + 10.0 * np.sin(A / 90.0) * np.cos(B / 70.0)).astype(np.float32)
    dem = DEM(z=z, x_min=-100.0, y_max=1100.0, dx=1.0, dy=1.0)
    t0 = time.perf_counter()
    res = write_orthophoto(os.path.join(out_dir, "ortho_20000.tif"), img, cam, R, X0, dem, 0.05,
                           bounds=(0.0, 0.0, 1000.0, 1000.0), resampling="bilinear", tile_px=1024,
                           epsg=32633, compression=None)
    dt = time.perf_counter() - t0
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    size = os.path.getsize(res.files[0])
    return {"ortho_px": [res.grid.width, res.grid.height], "source_px": [N, N], "seconds": dt,
            "peak_rss_mb": peak_kb / 1024.0, "coverage": res.coverage, "file_mb": size / 2 ** 20}


def bench_memory() -> dict:
    out = os.path.join(WORK, "memory")
    r = subprocess.run([PY, os.path.abspath(__file__), "_memory", out], capture_output=True, text=True)
    if r.returncode:
        raise RuntimeError(r.stderr)
    res = json.loads(r.stdout.strip().splitlines()[-1])
    shutil.rmtree(out, ignore_errors=True)
    print(f"memory: ortho {res['ortho_px'][0]} x {res['ortho_px'][1]} from {res['source_px'][0]}² px in "
          f"{res['seconds']:.1f} s, peak RSS {res['peak_rss_mb']:.0f} MB (target < 2048 MB)")
    return res


# ---------------------------------------------------------------------------- orthority
def _ngi_views(up: int = 1, frame_dir=None):
    from engine.geometry.camera import Camera
    from engine.geometry.rotation import matrix_from_opk
    from engine.io.opk_csv import read_opk_csv

    W, H = 640 * up, 1152 * up
    # orthority: f_px = focal_len · im_size / sensor_size; cx = cy = 0 → centre (see tests)
    cam = Camera("dmc", W, H, f=120.0 * W / 92.16, cx=W / 2, cy=H / 2)
    return [(row.name, os.path.join(frame_dir or os.path.join(DATA, "ngi"), row.name + ".tif"), cam,
             matrix_from_opk(*row.opk), row.X0) for row in read_opk_csv(os.path.join(DATA, "io", "ngi_xyz_opk.csv"))]


def ours_child(args_json: str) -> dict:
    """Our whole job in one process: read DEM + photos, orthorectify, write GeoTIFF + world + prj."""
    a = json.loads(args_json)
    from engine.io.raster import read_geotiff, read_image
    from engine.ortho.orthophoto import write_orthophoto

    t0 = time.perf_counter()
    dem, g = read_geotiff(os.path.join(DATA, "ngi", "dem.tif"))
    core = 0.0
    for name, path, cam, R, X0 in _ngi_views(a["up"], a["frame_dir"]):
        img = read_image(path)
        t1 = time.perf_counter()
        write_orthophoto(os.path.join(a["out"], name + "_ortho.tif"), img, cam, R, X0, dem, a["res"],
                         resampling=a["interp"], georef=g, tile_px=512, compression=a.get("compress", "zlib"))
        core += time.perf_counter() - t1
    return {"seconds_in_process": time.perf_counter() - t0, "seconds_ortho": core}


def _run_timed(cmd) -> tuple[float, str]:
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if r.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{r.stderr[-3000:]}")
    return dt, r.stdout


def _upsampled_inputs(up: int) -> tuple[str, str]:
    """Frames upsampled ``up``× (cv2 bicubic, uncompressed TIFF) and the matching int-param yaml."""
    import cv2
    import tifffile

    from engine.io.raster import read_image

    d = os.path.join(WORK, f"up{up}")
    os.makedirs(d, exist_ok=True)
    for name, path, *_ in _ngi_views(1):
        dst = os.path.join(d, name + ".tif")
        if not os.path.exists(dst):
            img = read_image(path)
            big = cv2.resize(img, (img.shape[1] * up, img.shape[0] * up), interpolation=cv2.INTER_CUBIC)
            tifffile.imwrite(dst, big, photometric="rgb")
    yml = os.path.join(d, "int_param.yaml")
    with open(yml, "w") as fh:
        fh.write(f"Integraph DMC:\n    type: pinhole\n    im_size: [{640 * up}, {1152 * up}]\n"
                 "    focal_len: 120.0\n    sensor_size: [92.16, 165.888]\n    cx: 0.0\n    cy: 0.0\n")
    return d, yml


def _compare(oty_dir: str, up: int, frame_dir, interp: str) -> dict:
    """Our ortho on orthority's grid vs orthority's: MAD over common valid pixels."""
    from engine.io.raster import read_geotiff, read_image
    from engine.ortho.orthophoto import orthorectify

    dem, _ = read_geotiff(os.path.join(DATA, "ngi", "dem.tif"))
    mads, n_both, n_oty, n_ours = [], 0, 0, 0
    for name, path, cam, R, X0 in _ngi_views(up, frame_dir):
        o, go = read_geotiff(os.path.join(oty_dir, name + "_ORTHO.tif"))
        H, W = o.shape[:2]
        res = orthorectify(read_image(path), cam, R, X0, dem, go.dx,
                           bounds=(go.x_min, go.y_max - H * go.dy, go.x_min + W * go.dx, go.y_max),
                           resampling=interp)
        vo = (o != 0).any(axis=-1)
        both = vo & res.valid
        mads.append(float(np.abs(o.astype(np.int32) - res.image.astype(np.int32))[both].mean()))
        n_both += int(both.sum())
        n_oty += int(vo.sum())
        n_ours += int(res.valid.sum())
    return {"mad_dn": float(np.mean(mads)), "mad_per_frame": mads, "common_valid_px": n_both,
            "valid_px_orthority": n_oty, "valid_px_ours": n_ours}


def bench_orthority(oty: str, repeat: int = 3) -> dict:
    if not os.path.exists(oty):
        print(f"orthority not installed at {oty}: skipped (see the module docstring)")
        return {}
    results = {}
    cases = [(1, 5.0, "bilinear", "deflate"), (1, 5.0, "bicubic", "deflate"),
             (4, 1.25, "bilinear", "deflate"), (4, 1.25, "bicubic", "deflate"),
             (4, 1.25, "bilinear", "none"), (4, 1.25, "bicubic", "none")]
    for up, res, interp, comp in cases:
        frame_dir, yml = (None, os.path.join(DATA, "io", "ngi_int_param.yaml")) if up == 1 else _upsampled_inputs(up)
        frames = [p for _, p, *_ in _ngi_views(up, frame_dir)]
        oty_interp = {"bilinear": "bilinear", "bicubic": "cubic"}[interp]
        key = f"up{up}_{interp}_{comp}"
        oty_dir = os.path.join(WORK, f"oty_{key}")
        our_dir = os.path.join(WORK, f"ours_{key}")
        oty_comp = ["--compress", "deflate"] if comp == "deflate" else \
            ["-co", "COMPRESS=NONE", "-co", "TILED=YES", "-co", "BLOCKXSIZE=512", "-co", "BLOCKYSIZE=512"]
        t_oty, t_ours, inproc = [], [], []
        for _ in range(repeat):
            for d in (oty_dir, our_dir):
                shutil.rmtree(d, ignore_errors=True)
                os.makedirs(d)
            dt, _ = _run_timed([oty, "frame", "--dem", os.path.join(DATA, "ngi", "dem.tif"), "--int-param", yml,
                                "--ext-param", os.path.join(DATA, "io", "ngi_xyz_opk.csv"), "--res", str(res),
                                "--interp", oty_interp, "--dem-interp", "bilinear", "--no-build-ovw", *oty_comp,
                                "--no-write-mask", "--out-dir", oty_dir, *frames])
            t_oty.append(dt)
            args = json.dumps({"up": up, "frame_dir": frame_dir, "res": res, "interp": interp, "out": our_dir,
                               "compress": "zlib" if comp == "deflate" else None})
            dt, out = _run_timed([PY, os.path.abspath(__file__), "_ours", args])
            t_ours.append(dt)
            inproc.append(json.loads(out.strip().splitlines()[-1]))
        cmp_ = _compare(oty_dir, up, frame_dir, interp)
        r = {"frames": len(frames), "frame_px": [640 * up, 1152 * up], "res_m": res, "output": comp,
             "orthority_s": min(t_oty), "ours_s": min(t_ours), "speedup": min(t_oty) / min(t_ours),
             "ours_ortho_only_s": min(i["seconds_ortho"] for i in inproc), **cmp_}
        results[key] = r
        print(f"{key}: orthority {r['orthority_s']:.2f} s, ours {r['ours_s']:.2f} s "
              f"(ortho step {r['ours_ortho_only_s']:.2f} s) → {r['speedup']:.2f}×; "
              f"MAD {r['mad_dn']:.3f} DN over {r['common_valid_px']} common px", flush=True)
    return results


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("what", nargs="?", default="all", choices=["all", "memory", "orthority", "_memory", "_ours"])
    ap.add_argument("arg", nargs="?")
    ap.add_argument("--oty", default="/tmp/oty_venv/bin/oty")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    if a.what == "_memory":
        print(json.dumps(memory_child(a.arg)))
        return 0
    if a.what == "_ours":
        print(json.dumps(ours_child(a.arg)))
        return 0
    os.makedirs(WORK, exist_ok=True)
    out = {"cpu_count": os.cpu_count()}
    if a.what in ("all", "orthority"):
        out["orthority"] = bench_orthority(a.oty, a.repeat)
    if a.what in ("all", "memory"):
        out["memory"] = bench_memory()
    with open(os.path.join(WORK, "results.json"), "w") as fh:
        json.dump(out, fh, indent=2)
    print(f"results → {os.path.join(WORK, 'results.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
