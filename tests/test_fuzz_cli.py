"""Seeded fuzzing of every ``pglab`` command family (docs/data_safety.md, "Arguments").

For each family a valid command line over a small scene (tests/_cli_scene.py) is mutated
(extreme numbers, negatives, 0, inf, nan, huge, empty strings, wrong types, missing files,
folders, files, comma lists, path-like ids, dropped and repeated options, ``--overwrite``) and
run in-process through :func:`engine.cli.main`.  Every run must end with exit code 0, 2 or 3
(never a traceback), and nothing may change outside the run's own output folder: the input
tree is compared before and after every run.  ``PGLAB_FUZZ_N`` scales the number of runs
(default 1, about 3000 runs; e.g. ``PGLAB_FUZZ_N=10`` for ten times as many) and
``PGLAB_FUZZ_SEED`` shifts the seeds (other argument vectors).
"""
from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from _cli_scene import POINTS, build_scene, listing
from engine.cli import main

SCALE = float(os.environ.get("PGLAB_FUZZ_N", "1"))
#: added to every family's seed (another seed explores other argument vectors)
SEED = int(os.environ.get("PGLAB_FUZZ_SEED", "0"))
#: no single run may take longer than this [s] (a hang fails the test instead of blocking CI)
RUN_LIMIT_S = 120

NUMBERS = ["0", "-0", "-1", "-5", "1", "2", "3.5", "7", "16", "24", "1e-9", "1e-300", "1e9", "1e308", "-1e308",
           "inf", "-inf", "nan", "NaN", "100000000", "99999999999999999999", "0x10", "1_000", "+4", "1e"]
TEXTS = ["", " ", "abc", "a\nb", "1,2", ",", ",,", "1,2,3", "6000,4000", "-1,-2", "0,0", "A,B,C", "A,,B",
         "../../x", "none", "auto", "f,zz", "ε", "--", "-"]
#: output flags (their value is a path of the run's output area); ("dense", "--dsm") too
OUT_FLAGS = {"--out", "--json", "--model-csv", "--colmap", "--pdf", "--dtm"}


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """Inputs under ``in/`` (never to be changed), outputs under ``w/``, the cwd deep in ``w``."""
    import trimesh

    from engine.io.ply import write_mesh_ply, write_ply
    from engine.pointcloud import PointCloud
    root = tmp_path_factory.mktemp("fuzz")
    s = build_scene(root / "in")
    inp = root / "in"
    w = root / "w"
    (w / "cwd" / "a" / "b").mkdir(parents=True)
    (w / "exists.txt").write_text("x")
    (w / "full").mkdir()
    (w / "full" / "f.txt").write_text("x")
    # point lists, fiducials, models, control of a photoplan, BAL, ODM files, cloud, mesh
    pts = {k: np.array(v) for k, v in POINTS.items()}
    (inp / "src2.csv").write_text("".join(f"{k},{v[0]},{v[1]}\n" for k, v in pts.items()))
    (inp / "dst2.csv").write_text("".join(f"{k},{2 * v[0] + 1},{2 * v[1] - 3}\n" for k, v in pts.items()))
    (inp / "model.csv").write_text("id,x,y,z\n" + "".join(f"{k},{v[0] / 10},{v[1] / 10},{v[2] / 10}\n"
                                                          for k, v in pts.items()))
    (inp / "models").mkdir()
    for m, ks in (("m1", "ABCDE"), ("m2", "DEFGH")):
        (inp / "models" / f"{m}.csv").write_text("id,x,y,z\n" + "".join(
            f"{k},{pts[k][0] / 10 + 1},{pts[k][1] / 10},{pts[k][2] / 10}\n" for k in ks))
    (inp / "fid.csv").write_text("name,mx,my,cx,cy\n" + "".join(
        f"F{i},{100 + 10 * x + 0.1 * i},{100 - 10 * y},{x},{y}\n"
        for i, (x, y) in enumerate([(-10, -10), (10, -10), (10, 10), (-10, 10), (0, 10), (10, 0)])))
    (inp / "ctrl.csv").write_text("id,u,v,X,Y\nA,10,10,0,10\nB,150,12,14,10\nC,148,110,14,0\nD,12,108,0,0\n")
    (inp / "bal.txt").write_text("2 3 6\n" + "".join(f"{c} {p} {0.01 * (c + p)} {-0.02 * p}\n"
                                                     for c in range(2) for p in range(3))
                                 + "\n".join(["0.01", "0.02", "0.0", "0.0", "0.0", "-3.0", "500.0", "0", "0",
                                              "0.0", "-0.01", "0.01", "1.0", "0.0", "-3.0", "500.0", "0", "0"])
                                 + "\n" + "\n".join(f"{x}" for x in (0, 0, 0, 1, 0.5, 0.2, -0.5, 1, 0.1)) + "\n")
    (inp / "gcp2.txt").write_text("WGS84 UTM 33N\n500000 5000000 100 10 10 p0.png A\n"
                                  "500010 5000000 100 20 10 p0.png B\n")
    (inp / "geo_empty.txt").write_text("EPSG:32633\n")
    (inp / "one_photo").mkdir()
    (inp / "one_photo" / "p0.png").write_bytes((s["photos"] / "p0.png").read_bytes())
    g = np.mgrid[0:20, 0:20].reshape(2, -1).T * 5.0 + 150.0
    xyz = np.column_stack([g, np.full(len(g), 100.0)])
    write_ply(inp / "cloud.ply", PointCloud(xyz, normals=np.tile([0.0, 0.0, 1.0], (len(g), 1))))
    box = trimesh.creation.box(extents=(80.0, 80.0, 10.0))
    box.apply_translation((220.0, 200.0, 100.0))
    write_mesh_ply(inp / "mesh.ply", np.asarray(box.vertices), np.asarray(box.faces))
    return {"s": s, "in": inp, "w": w, "root": root}


def _families(x):
    """name → (runs, [base argv, …]); ``{O}`` is the run's output folder."""
    s, i = x["s"], x["in"]
    P, a, b = str(s["project"]), s["ids"][0], s["ids"][1]
    J = "{O}/r.json"
    return {
        "project/info": (300, [["info", P, "--json", J]]),
        "orient": (800, [["resection", P, "--image", a, "--roles", "control", "--json", J],
                         ["dlt", P, "--image", b, "--roles", "control,check"],
                         ["intersect", P, "--resect", "--points", "A,B,E"],
                         ["relative", P, "--left", a, "--right", b, "--method", "dependent", "--bx", "1"],
                         ["model", P, "--left", a, "--right", b, "--bx", "2", "--model-csv", "{O}/m.csv",
                          "--absolute", "similarity"],
                         ["absolute", str(i / "model.csv"), str(s["points"]), "--type", "similarity", "--check", "A"],
                         ["block", str(i / "models"), str(s["points"]), "--method", "spatial", "--sigma", "0.01"]]),
        "transforms": (500, [["transform2d", str(i / "src2.csv"), str(i / "dst2.csv"), "--type", "affine"],
                             ["transform3d", str(s["points"]), str(i / "model.csv"), "--type", "similarity"],
                             ["interior", str(i / "fid.csv"), "--model", "affine", "--json", J]]),
        "adjust/bal": (250, [["adjust", P, "--out", "{O}/adj", "--sigma-px", "1", "--self-calibrate", "f",
                              "--datum", "auto", "--colmap", "{O}/colmap"],
                             ["bal", str(i / "bal.txt"), "--max-iterations", "5"]]),
        "epipolar": (150, [["epipolar", P, "--left", a, "--right", b, "--out", "{O}", "--resampling", "bilinear"]]),
        "measure": (150, [["measure", P, "--point", "E", "--half-size", "6", "--max-move", "5", "--out", "{O}/p"]]),
        "sfm": (100, [["sfm", str(i / "one_photo"), "--out", "{O}/p", "--max-size", "500", "--gcp-sigma", "0.01"],
                      ["sfm", str(s["photos"]), "--out", "{O}/p", "--geo", str(i / "geo_empty.txt")],
                      ["sfm", str(s["photos"]), "--out", "{O}/p", "--gcp", str(i / "gcp2.txt"), "--check", "A"]]),
        "dense": (14, [["dense", P, "--out", "{O}", "--max-size", "80", "--pairs-per-image", "1", "--quiet",
                        "--min-views", "2", "--voxel", "2", "--depth-range", "200,400", "--block-size", "5"]]),
        "mesh": (30, [["mesh", P, "--cloud", str(i / "cloud.ply"), "--out", "{O}", "--faces", "300", "--depth", "5",
                       "--threads", "1", "--trim", "3", "--quiet"],
                      ["mesh", P, "--dsm", str(s["dem"]), "--out", "{O}", "--dsm-step", "4", "--faces", "200"]]),
        "texture": (20, [["texture", P, "--mesh", str(i / "mesh.ply"), "--out", "{O}", "--size", "64", "--formats",
                          "ply,obj", "--padding", "2", "--origin", "auto", "--quiet"]]),
        "ortho": (250, [["ortho", P, "--dem", str(s["dem"]), "--gsd", "8", "--out", "{O}", "--tile", "64",
                         "--feather", "2", "--images", a],
                        ["ortho", P, "--plane", "A,B,C", "--scale", "2000", "--dpi", "10", "--out", "{O}", "--mosaic"],
                        ["rectify", str(s["photos"] / "p0.png"), str(i / "ctrl.csv"), "--gsd", "0.5",
                         "--out", "{O}/r.tif"]]),
        "plan": (400, [["plan", "--f-mm", "100", "--width-px", "1000", "--height-px", "800", "--pixel-um", "4",
                        "--area", "0,0,1000,1000", "--gsd", "0.5", "--p", "0.6", "--q", "0.3", "--speed", "50",
                        "--out", "{O}/c.csv"]]),
        "report": (12, [["report", P, "--out", "{O}/r.html", "--no-plots", "--sigma-px", "1"]]),
    }


def _out_values(x, o):
    w = x["w"]
    return [o, f"{o}/sub", str(w / "exists.txt"), str(w / "full"), "../../x", f"{w}/abs/x", "", " ",
            str(x["s"]["project"]), f"{o}/r.json"]


def _in_values(x):
    s, i = x["s"], x["in"]
    return [str(i / "missing.csv"), str(i), str(s["points"]), str(s["photos"]), str(s["dem"]), str(s["project"]),
            str(i / "models"), str(i / "cloud.ply"), "/dev/null", ""]


def _mutate(argv, rng, x, o):
    argv = list(argv)
    cmd = argv[0]
    for _ in range(int(rng.integers(1, 4))):
        r = rng.random()
        slots = [k for k in range(1, len(argv)) if not argv[k].startswith("--")]
        if r < 0.72 and slots:
            k = int(rng.choice(slots))
            flag = argv[k - 1] if argv[k - 1].startswith("--") else None
            if flag in OUT_FLAGS or (cmd == "dense" and flag == "--dsm"):
                pool = _out_values(x, o)
            elif flag is None:  # a positional: an input
                pool = _in_values(x) + TEXTS[:6]
            else:
                pool = NUMBERS + TEXTS + _in_values(x)[:4]
            argv[k] = str(pool[int(rng.integers(len(pool)))])
        elif r < 0.82:
            flags = [k for k in range(1, len(argv)) if argv[k].startswith("--") and argv[k] not in OUT_FLAGS]
            if flags:
                k = int(rng.choice(flags))
                n = 2 if k + 1 < len(argv) and not argv[k + 1].startswith("--") else 1
                del argv[k:k + n]
        elif r < 0.92:
            flags = [t for t in argv if t.startswith("--") and t not in OUT_FLAGS]
            if flags:
                argv += [str(rng.choice(flags)), str(rng.choice(NUMBERS + TEXTS))]
        else:
            argv.append("--overwrite")
    return argv


def _alarm(signum, frame):
    raise TimeoutError(f"a pglab run took longer than {RUN_LIMIT_S} s")


@pytest.mark.parametrize("family", ["project/info", "orient", "transforms", "adjust/bal", "epipolar", "measure",
                                    "sfm", "dense", "mesh", "texture", "ortho", "plan", "report"])
def test_fuzz_family(world, family, capsys, monkeypatch):
    if family == "sfm":
        pytest.importorskip("pycolmap")
    runs, bases = _families(world)[family]
    rng = np.random.default_rng(sum(map(ord, family)) + SEED)  # seeded per family
    monkeypatch.chdir(world["w"] / "cwd" / "a" / "b")
    inputs = listing(world["in"])
    snapshot = {p: (world["in"] / p).stat().st_mtime_ns for p in inputs}
    failures, codes = [], {}
    old = signal.signal(signal.SIGALRM, _alarm)
    try:
        for k in range(max(1, int(round(runs * SCALE)))):
            o = str(world["w"] / family.replace("/", "_") / f"run{k}")
            base = bases[k % len(bases)]
            argv = [t.replace("{O}", o) for t in base]
            argv = argv if k < len(bases) else _mutate(argv, rng, world, o)
            signal.alarm(RUN_LIMIT_S)
            try:
                code = main(argv)
            except BaseException as e:  # a traceback: the bug this test looks for
                failures.append((argv, f"{type(e).__name__}: {e}"))
                continue
            finally:
                signal.alarm(0)
                capsys.readouterr()
            codes[code] = codes.get(code, 0) + 1
            if code not in (0, 2, 3):
                failures.append((argv, f"exit code {code}"))
            if k < len(bases) and code != 0 and family not in ("sfm",):
                failures.append((argv, f"the unmutated base command failed with exit code {code}"))
            now = listing(world["in"])
            if now != inputs or any((world["in"] / p).stat().st_mtime_ns != t for p, t in snapshot.items()):
                failures.append((argv, f"changed the inputs: {sorted(now ^ inputs)[:5]}"))
                inputs = now
                snapshot = {p: (world["in"] / p).stat().st_mtime_ns for p in inputs}
    finally:
        signal.signal(signal.SIGALRM, old)
    assert not failures, f"{len(failures)} failing runs of {family} (exit codes {codes}):\n" + "\n".join(
        f"  {argv!r}\n    -> {why}" for argv, why in failures[:12])
    assert codes.get(2, 0) > 0  # the mutations reach the argument checks


def test_the_arguments_of_issue_13_exit_2_naming_the_option(world, tmp_path, capsys):
    """The option values of issue 13 that ended in tracebacks, were accepted silently or were
    reported as geometry: each is now exit 2 with one line naming the option."""
    s = world["s"]
    P, a, b = str(s["project"]), s["ids"][0], s["ids"][1]
    o = str(tmp_path / "o")
    ortho = ["ortho", P, "--dem", str(s["dem"]), "--out", o]
    plan = ["plan", "--f-mm", "100", "--width-px", "11310", "--height-px", "17310", "--pixel-um", "3.76",
            "--area", "0,0,4000,7000"]
    cases = [
        (ortho + ["--gsd", "inf"], "--gsd"), (ortho + ["--gsd", "1e-9"], "--max-pixels: the ortho grid"),
        (ortho + ["--gsd", "0.01"], "--max-pixels"),
        (ortho + ["--gsd", "4", "--tile", "0"], "--tile"), (ortho + ["--gsd", "4", "--tile", "7"], "--tile"),
        (ortho + ["--gsd", "4", "--tile", "100000000"], "--tile"),
        (["ortho", P, "--plane", "A,B,C", "--scale", "0", "--dpi", "300", "--out", o], "--scale"),
        (["dense", P, "--voxel", "-1", "--out", o], "--voxel"),
        (plan + ["--gsd", "1e-9"], "--max-images: the block would have about"),
        (["adjust", P, "--sigma-px", "inf"], "--sigma-px"), (["adjust", P, "--sigma-px", "-1"], "--sigma-px"),
        (["info", P, "--json", str(tmp_path)], "--json"),
        (["adjust", P, "--out", str(s["points"])], "--out"),
        (["mesh", P, "--faces", "-5", "--out", o], "--faces"),
        (["texture", P, "--padding", "-3", "--out", o], "--padding"),
        (["texture", P, "--size", "100000", "--out", o], "--size"),
        (["texture", P, "--size", "16384", "--mesh", str(world["in"] / "mesh.ply"), "--out", o], "--size"),
        (["dense", P, "--depth-range", "6000,4000", "--out", o], "--depth-range"),
        (["bal", str(world["in"] / "bal.txt"), "--max-iterations", "-1"], "--max-iterations"),
        (["intersect", P, "--points", "NOPE"], "unknown point"),
        (["relative", P, "--left", a, "--right", a], "--right"),
        (["epipolar", P, "--left", b, "--right", b], "--right"),
        (["sfm", str(s["photos"]), "--out", o, "--geo", str(world["in"] / "geo_empty.txt")],
         "geo_empty.txt: image_name: no image positions"),
        # the size limits (docs/data_safety.md, "Sizes")
        (["dense", P, "--max-pixels", "100", "--out", o], "--max-pixels: a depth map of camera c would have 1.92e+04"),
        (["dense", P, "--dsm", f"{o}.tif", "--gsd", "1e-6", "--out", o], "--max-cells: a "),
        (["mesh", P, "--cloud", str(world["in"] / "cloud.ply"), "--depth", "14", "--out", o], "--depth: a Poisson mesh"),
        (["mesh", P, "--dsm", str(s["dem"]), "--max-faces", "10", "--faces", "5", "--out", o], "--max-faces: the 2.5D"),
        (["rectify", str(s["photos"] / "p0.png"), str(world["in"] / "ctrl.csv"), "--gsd", "1e-6", "--out",
          f"{o}.tif"], "--max-pixels: the ortho grid"),
    ]
    for argv, text in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert text in err and err.count("\n") == 1, (argv, err)
    assert not os.path.exists(o)  # refused before anything was written
