"""The data-safety rules of docs/data_safety.md, one test (or more) per rule.

1. ids → safe, unique file names (engine.io.names);
2. nothing is written outside --out;
3. --out equal to (or inside) an input needs --in-place;
4. existing outputs need --overwrite, checked before any work; files not written are kept;
5. a project folder is replaced as a unit (kill-during-write test);
6. the origin side-car describes exactly the files written (texture --origin none).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from _cli_scene import build_scene, listing
from engine.cli import main
from engine.errors import InputError
from engine.io.atomic import JOURNAL, KILL_ENV, TX_PREFIX, recover_folder, write_folder_transaction
from engine.io.names import id_from_name, inside, output_path, safe_name, safe_names
from engine.io.project_csv import read_project, write_project


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return build_scene(tmp_path_factory.mktemp("safety"))


@pytest.fixture(scope="module")
def evil_scene(tmp_path_factory):
    """The scene with image ids that are paths."""
    return build_scene(tmp_path_factory.mktemp("evil"), ids=("../../x", "/abs/x"))


# ------------------------------------------------------------------------- 1. names
@pytest.mark.parametrize("ident, name", [
    ("IMG_0001", "IMG_0001"), ("../../x", "%2E.%2F..%2Fx"), ("/abs/x", "%2Fabs%2Fx"), ("a/b", "a%2Fb"),
    ("a_b", "a_b"), (".hidden", "%2Ehidden"), ("..", "%2E%2E"), ("CON", "%43ON"), ("nul.txt", "%6Eul.txt"),
    ("x.", "x%2E"), ('a:b*c?"<>|\\', "a%3Ab%2Ac%3F%22%3C%3E%7C%5C"), ("tab\there", "tab%09here"),
    ("50%", "50%25"), ("Ž", "%C5%BD")])
def test_safe_name_is_a_plain_reversible_file_name(ident, name):
    assert safe_name(ident) == name
    assert id_from_name(name) == ident
    assert os.path.basename(name) == name and not name.startswith(".")


def test_safe_names_long_ids_and_collisions():
    long = "x" * 500
    n = safe_name(long)
    assert len(n) <= 120 and n != safe_name("x" * 499)  # cut + hash: still distinct
    assert safe_names(["a/b", "a_b"]) == {"a/b": "a%2Fb", "a_b": "a_b"}  # the dense collision is gone
    with pytest.raises(InputError, match="map to the same file name"):
        safe_names(["IMG_1", "img_1"])  # case-insensitive file systems
    with pytest.raises(InputError, match="empty id"):
        safe_name("")


def test_output_path_stays_inside(tmp_path):
    assert output_path(tmp_path, "a.tif") == os.path.join(tmp_path, "a.tif")
    for bad in ("../x", "/abs/x", "a/../../x", ""):
        with pytest.raises(InputError, match="outside the output folder"):
            output_path(tmp_path, bad)
    assert inside(tmp_path, tmp_path / "a" / "b") and not inside(tmp_path / "a", tmp_path)


# --------------------------------------------------------- 2. nothing written outside --out
def test_ortho_and_epipolar_with_path_ids_write_only_inside_out(evil_scene, tmp_path):
    s = evil_scene
    before = listing(s["root"])
    out = s["root"] / "o"
    assert main(["ortho", str(s["project"]), "--dem", str(s["dem"]), "--gsd", "8", "--out", str(out)]) == 0
    assert sorted(os.listdir(out)) == sorted(f"{safe_name(i)}_ortho{e}" for i in s["ids"] for e in (".tif", ".tfw",
                                                                                                      ".prj"))
    e = s["root"] / "e"
    assert main(["epipolar", str(s["project"]), "--left", s["ids"][0], "--right", s["ids"][1], "--out", str(e)]) == 0
    assert sorted(os.listdir(e)) == sorted(f"{safe_name(i)}_normal.png" for i in s["ids"])
    new = listing(s["root"]) - before
    assert all(p.startswith(("o", "e")) for p in new), new
    assert not os.path.exists("/abs/x_ortho.tif") and not (s["root"].parent / "x_ortho.tif").exists()


def test_dense_depth_maps_of_ids_a_slash_b_and_a_b_are_two_files(scene, tmp_path, monkeypatch):
    """The names of ``pglab dense`` (the matching itself replaced: only the writing is tested)."""
    import shutil

    from engine.pointcloud import PointCloud
    from engine.workflows import surface
    p = read_project(scene["project"])
    ids = list(p.images)
    p.images = {new: p.images[old] for new, old in zip(("a/b", "a_b"), ids)}
    for new, im in p.images.items():
        im.id = new
    p.observations = []
    write_project(p, tmp_path / "P")

    class DM:
        def __init__(self, v):
            self.v = v

        def to_npz_dict(self):
            return {"depth": np.full((2, 2), self.v)}

    class Res:
        cloud = PointCloud(np.zeros((3, 3)))
        depth_maps = {"a/b": DM(1.0), "a_b": DM(2.0)}
        pairs = []
        stats = {"seconds": {"total": 0.0, "matching": 0.0, "fusion": 0.0}}

        def to_dict(self):
            return {"stats": {"seconds": {}}}

    monkeypatch.setattr(surface, "dense_stage", lambda *a, **k: Res())
    shutil.rmtree(tmp_path / "P" / "dense", ignore_errors=True)
    assert main(["dense", str(tmp_path / "P"), "--quiet"]) == 0
    d = tmp_path / "P" / "dense" / "depth"
    assert sorted(os.listdir(d)) == ["a%2Fb.npz", "a_b.npz"]
    assert float(np.load(d / "a%2Fb.npz")["depth"][0, 0]) == 1.0 and float(np.load(d / "a_b.npz")["depth"][0, 0]) == 2.0
    summary = json.loads((tmp_path / "P" / "dense" / "summary.json").read_text())
    assert summary["depth_map_files"] == {"a/b": "a%2Fb.npz", "a_b": "a_b.npz"}
    # two ids with one name on a case-insensitive file system: refused before the work
    p.images = {k: v for k, v in zip(("IMG_1", "img_1"), p.images.values())}
    for k, im in p.images.items():
        im.id = k
    write_project(p, tmp_path / "Q")
    assert main(["dense", str(tmp_path / "Q"), "--quiet"]) == 2
    assert not (tmp_path / "Q" / "dense").exists()


# ------------------------------------------------------------ 3. --out equal to an input
def test_adjust_out_equal_to_the_input_needs_in_place(scene, tmp_path, capsys):
    import shutil
    P = tmp_path / "P"
    shutil.copytree(scene["project"], P)
    before = (P / "images.csv").read_text()
    for out in (P, P / "sub"):
        assert main(["adjust", str(P), "--out", str(out)]) == 2
        assert "--in-place" in capsys.readouterr().err
    assert (P / "images.csv").read_text() == before and not (P / "sub").exists()
    assert main(["adjust", str(P), "--out", str(P), "--in-place"]) == 0
    assert (P / "images.csv").read_text() != before  # the adjusted EO replaced the approximate one
    # an output file that is an input file
    capsys.readouterr()
    for extra in ([], ["--overwrite"]):
        assert main(["model", str(P), "--left", scene["ids"][0], "--right", scene["ids"][1], "--model-csv",
                     str(P / "images.csv"), *extra]) == 2
        assert "file of the input folder" in capsys.readouterr().err


# ------------------------------------------------------- 4. --overwrite, files kept, early
def test_non_empty_out_needs_overwrite_and_unrelated_files_are_kept(scene, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    (out / "distances.csv").write_text("point1,point2,distance\nA,B,10.0\n")
    assert main(["adjust", str(scene["project"]), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and "--overwrite" in err and "sigma0" not in err
    assert sorted(os.listdir(out)) == ["distances.csv", "notes.txt"]  # before any work: nothing written
    assert main(["adjust", str(scene["project"]), "--out", str(out), "--overwrite"]) == 0
    assert (out / "notes.txt").read_text() == "mine"
    # distances.csv is a project file: replaced by the project's (header-only: it has none), never deleted
    assert (out / "distances.csv").read_text().splitlines() == ["point1,point2,distance,sigma"]
    assert read_project(out).distances == []


def test_existing_output_files_and_wrong_kinds_of_path(scene, tmp_path, capsys):
    P = str(scene["project"])
    js = tmp_path / "r.json"
    js.write_text("{}")
    assert main(["info", P, "--json", str(js)]) == 2 and "--overwrite" in capsys.readouterr().err
    assert js.read_text() == "{}"
    assert main(["info", P, "--json", str(js), "--overwrite"]) == 0 and json.loads(js.read_text())["images"] == 2
    assert main(["info", P, "--json", str(tmp_path)]) == 2 and "is a folder" in capsys.readouterr().err
    assert main(["adjust", P, "--out", str(js)]) == 2 and "is an existing file" in capsys.readouterr().err
    plan = ["plan", "--f-mm", "100", "--width-px", "1000", "--height-px", "800", "--pixel-um", "4",
            "--area", "0,0,1000,1000", "--gsd", "0.5"]
    text = js.read_text()
    assert main(plan + ["--out", str(js)]) == 2 and "--overwrite" in capsys.readouterr().err
    assert js.read_text() == text
    assert main(plan + ["--out", str(tmp_path / "c.csv")]) == 0 and (tmp_path / "c.csv").exists()


def test_json_is_strict(scene, tmp_path):
    js = tmp_path / "r.json"
    assert main(["resection", str(scene["project"]), "--image", scene["ids"][0], "--no-initial",
                 "--json", str(js)]) in (0, 3)
    if js.exists():
        json.loads(js.read_text(), parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))


# ------------------------------------------------------------- 5. project replaced as a unit
def _projects_equal(a, b) -> bool:
    return {n: (a / n).read_text() for n in ("cameras.csv", "images.csv", "points.csv", "observations.csv")} == \
        {n: (b / n).read_text() for n in ("cameras.csv", "images.csv", "points.csv", "observations.csv")}


_WRITER = """
import sys
from engine.io.project_csv import read_project, write_project
p = read_project(sys.argv[1])
for im in p.images.values():
    im.X0 = im.X0 + 1.0
p.observations = p.observations[:-1]
write_project(p, sys.argv[2])
"""


def test_kill_during_write_leaves_the_old_or_the_new_project(scene, tmp_path):
    import shutil
    rng = np.random.default_rng(7)
    old = tmp_path / "old"
    shutil.copytree(scene["project"], old)
    new = tmp_path / "new"
    subprocess.run([sys.executable, "-c", _WRITER, str(old), str(new)], check=True, env=dict(os.environ))
    steps = 4 + 1 + 4 + 1  # 4 temporary files, the journal, 4 renames, the journal's removal
    seen = set()
    for k in list(range(1, steps + 1)) + [int(v) for v in rng.integers(1, steps + 1, 3)]:
        target = tmp_path / f"t{k}"
        shutil.rmtree(target, ignore_errors=True)
        shutil.copytree(old, target)
        (target / "photo.jpg").write_bytes(b"foreign")
        env = dict(os.environ, **{KILL_ENV: str(k)})
        r = subprocess.run([sys.executable, "-c", _WRITER, str(old), str(target)], env=env)
        assert r.returncode == -9, (k, r.returncode)
        read_project(target)  # completes or cleans an interrupted transaction
        names = os.listdir(target)
        assert JOURNAL not in names and not [n for n in names if n.startswith(TX_PREFIX)], (k, names)
        assert (target / "photo.jpg").read_bytes() == b"foreign"
        is_old, is_new = _projects_equal(target, old), _projects_equal(target, new)
        assert is_old != is_new, k
        seen.add("old" if is_old else "new")
    assert seen == {"old", "new"}


def test_transaction_journal_is_completed_and_stale_temps_cleaned(tmp_path):
    (tmp_path / "a.csv").write_text("old a")
    (tmp_path / "b.csv").write_text("old b")
    # a writer (pid 999999999: not running) that died after its journal and one rename
    (tmp_path / f"{TX_PREFIX}999999999.x.b.csv.tmp").write_text("new b")
    (tmp_path / "a.csv").write_text("new a")
    (tmp_path / JOURNAL).write_text(json.dumps({"version": 1, "pid": 999999999, "renames": [
        [f"{TX_PREFIX}999999999.x.a.csv.tmp", "a.csv"], [f"{TX_PREFIX}999999999.x.b.csv.tmp", "b.csv"]]}))
    (tmp_path / f"{TX_PREFIX}999999998.y.c.csv.tmp").write_text("stale")
    assert recover_folder(tmp_path)
    assert sorted(os.listdir(tmp_path)) == ["a.csv", "b.csv"]
    assert (tmp_path / "b.csv").read_text() == "new b"
    # a journal naming files outside the folder is refused, not followed
    (tmp_path / JOURNAL).write_text(json.dumps({"version": 1, "pid": 1, "renames": [["../x", "a.csv"]]}))
    with pytest.raises(ValueError, match="outside the folder"):
        recover_folder(tmp_path)
    os.remove(tmp_path / JOURNAL)
    assert write_folder_transaction(tmp_path, {"a.csv": "3"}) == [os.path.join(tmp_path, "a.csv")]
    with pytest.raises(ValueError):
        write_folder_transaction(tmp_path, {"../a.csv": "x"})


# -------------------------------------------------------------- 6. side-car = files written
@pytest.mark.parametrize("origin", ["none", "auto", "float32", "1000,2000,30"])
def test_origin_sidecar_describes_the_written_files(tmp_path, origin):
    import trimesh

    from engine.io.ply import read_mesh_ply
    from engine.io.sidecar import read_origin_sidecar
    from engine.workflows.surface import ExportOptions, SurfaceOptions, export_stage
    V = np.array([[654321.125, 5123456.5, 250.25], [654322.0, 5123456.5, 250.0], [654321.5, 5123457.25, 251.0]])
    mesh = trimesh.Trimesh(V, [[0, 1, 2]], process=False,
                           visual=trimesh.visual.TextureVisuals(uv=np.array([[0, 0], [1, 0], [0, 1.0]])))
    opt = SurfaceOptions()
    opt.export = ExportOptions(formats=("obj", "ply"), origin=origin)
    files = export_stage(tmp_path, mesh, np.full((8, 8, 3), 128, np.uint8), opt)
    obj_path = next(f for f in files["obj"] if f.endswith(".obj"))
    sc = read_origin_sidecar(obj_path)
    with open(obj_path) as fh:
        vo = np.array([[float(t) for t in ln.split()[1:4]] for ln in fh if ln.startswith("v ")])
    np.testing.assert_allclose(vo + np.asarray(sc.origin), V, atol=1e-6)  # world = file + origin
    assert sc.world_coordinates == (origin in ("none", "float32"))
    ply_path = next(f for f in files["ply"] if f.endswith(".ply"))
    sc = read_origin_sidecar(ply_path)
    np.testing.assert_allclose(read_mesh_ply(ply_path).vertices + np.asarray(sc.origin), V, atol=1e-9)
