"""BAL problem files (engine.io.bal): reading the shared problems, the model, conversion, errors."""
from __future__ import annotations

import bz2
import gzip
import time

import numpy as np
import pytest

from engine.geometry.collinearity import project_pixels, project_with_depth
from engine.errors import InputError
from engine.io.bal import (BALProblem, bal_cost, bal_points_in_front, bal_project, bal_residuals,
                           bal_to_project, nominal_image_sizes, project_to_bal, read_bal, write_bal)
from helpers import required_dir

# header counts (cams, points, observations) as listed in shared/data/bal_problems/README.md
README_COUNTS = {
    "ladybug/problem-49-7776-pre.txt": (49, 7776, 31843),
    "ladybug/bal-ladybug-problem-49-7776-pre-shrink-1800.txt": (49, 1800, 10863),
    "gtsam_subsets/dubrovnik-3-7-pre.txt": (3, 7, 19),
    "gtsam_subsets/dubrovnik-3-7-18-pre.txt": (3, 7, 18),
    "gtsam_subsets/dubrovnik-1-1-pre.txt": (1, 1, 1),
}
# "initial cost 0.5*sum(r^2) under the BAL model" and per-coordinate RMS stated in that README
README_COSTS = {
    "ladybug/problem-49-7776-pre.txt": (8.509125e+05, 5.169),
    "ladybug/bal-ladybug-problem-49-7776-pre-shrink-1800.txt": (2.345198e+05, 4.646),
    "gtsam_subsets/dubrovnik-3-7-pre.txt": (2.764220e+03, 12.06),
}
LADYBUG = "ladybug/problem-49-7776-pre.txt"


@pytest.fixture
def bal_dir(data_dir):
    return required_dir(data_dir / "bal_problems")


@pytest.fixture
def ladybug(bal_dir):
    return read_bal(bal_dir / LADYBUG)


# ============================================================================ shared data
def test_every_file_reads_with_readme_counts(bal_dir):
    files = sorted(p for p in bal_dir.rglob("*.txt"))
    assert files, "no BAL files found"
    seen = set()
    for f in files:
        rel = f.relative_to(bal_dir).as_posix()
        if "README" in f.name:
            continue
        prob = read_bal(f)
        seen.add(rel)
        counts = (prob.n_cameras, prob.n_points, prob.n_observations)
        assert prob.cameras.shape == (counts[0], 9) and prob.points.shape == (counts[1], 3)
        assert prob.observations.shape == (counts[2], 2)
        assert prob.cameras.dtype == np.float64 and prob.cam_idx.dtype == np.int64
        if rel in README_COUNTS:
            assert counts == README_COUNTS[rel], rel
    assert set(README_COUNTS) <= seen


@pytest.mark.parametrize("rel", sorted(README_COSTS))
def test_initial_cost_matches_readme(bal_dir, rel):
    prob = read_bal(bal_dir / rel)
    cost, rms = README_COSTS[rel]
    c = bal_cost(prob)
    assert c == pytest.approx(cost, rel=1e-6)  # README gives 7 significant digits
    r = bal_residuals(prob)
    assert np.sqrt(np.mean(r ** 2)) == pytest.approx(rms, abs=6e-3)
    assert c == pytest.approx(0.5 * np.sum(r ** 2))


def test_ladybug_reads_fast(bal_dir):
    t = time.perf_counter()
    read_bal(bal_dir / LADYBUG)
    assert time.perf_counter() - t < 1.0  # ~0.1 s here; a line-by-line parser is several times slower


def test_ladybug_in_front_mask(ladybug):
    m = bal_points_in_front(ladybug)
    assert m.shape == (31843,) and m.dtype == bool
    # 31 observations of the raw "-pre" problem have the point behind its camera
    assert int(m.sum()) == 31812
    # the same answer from the engine's own depth after conversion (d_z < 0 is in front)
    prj, ex = bal_to_project(ladybug)
    front = np.empty(len(m), dtype=bool)
    for c, iid in enumerate(ex["image_ids"]):
        sel = ladybug.cam_idx == c
        img = prj.images[iid]
        _, dz = project_with_depth(ladybug.points[ladybug.pt_idx[sel]], img.R(), img.X0, 1.0)
        front[sel] = dz < 0
    np.testing.assert_array_equal(front, m)


def _engine_reprojection(prob: BALProblem):
    """Observations predicted by the engine's collinearity + distortion, back in BAL coords."""
    prj, ex = bal_to_project(prob)
    out = np.empty((prob.n_observations, 2))
    for c, iid in enumerate(ex["image_ids"]):
        sel = prob.cam_idx == c
        if not sel.any():
            continue
        img = prj.images[iid]
        cam = prj.cameras[img.camera]
        uv = project_pixels(cam, img.R(), img.X0, prob.points[prob.pt_idx[sel]])
        out[sel] = np.stack([uv[:, 0] - cam.cx, cam.cy - uv[:, 1]], axis=1)
    return prj, ex, out


def test_bal_to_project_reprojects_like_bal(ladybug):
    prj, ex, pred_engine = _engine_reprojection(ladybug)
    pred_bal = bal_project(ladybug.cameras, ladybug.points, ladybug.cam_idx, ladybug.pt_idx)
    assert np.abs(pred_engine - pred_bal).max() < 1e-6
    # observations converted to our pixels: u = x + W/2, v = H/2 - y, all inside the nominal frame
    assert len(prj.observations) == ladybug.n_observations
    uv = np.array([o.uv for o in prj.observations])
    sizes = ex["sizes"][ladybug.cam_idx]
    np.testing.assert_allclose(uv[:, 0], ladybug.observations[:, 0] + sizes[:, 0] / 2, atol=1e-12)
    np.testing.assert_allclose(uv[:, 1], sizes[:, 1] / 2 - ladybug.observations[:, 1], atol=1e-12)
    assert (uv > 0).all() and (uv < sizes).all()
    cam0 = prj.cameras["0"]
    assert cam0.k1 == ladybug.cameras[0, 7] and cam0.k2 == ladybug.cameras[0, 8]
    assert cam0.f == ladybug.cameras[0, 6] and cam0.cx == cam0.width / 2


def _random_problem(rng, C=4, P=30, strong=True, negative_f=False) -> BALProblem:
    cams = np.zeros((C, 9))
    cams[:, :3] = rng.normal(scale=0.6, size=(C, 3))
    cams[:, 3:5] = rng.normal(scale=0.5, size=(C, 2))
    cams[:, 5] = -8.0
    cams[:, 6] = rng.uniform(400, 1500, C) * (np.where(rng.random(C) < 0.5, -1, 1) if negative_f else 1)
    cams[:, 7] = rng.uniform(-0.3, 0.3, C) if strong else 0.0
    cams[:, 8] = rng.uniform(-0.1, 0.1, C) if strong else 0.0
    pts = rng.normal(scale=1.5, size=(P, 3))
    ci = np.repeat(np.arange(C), P)
    pi = np.tile(np.arange(P), C)
    obs = bal_project(cams, pts, ci, pi) + rng.normal(scale=0.5, size=(C * P, 2))
    return BALProblem(cams, pts, ci.astype(np.int64), pi.astype(np.int64), obs)


@pytest.mark.parametrize("negative_f", [False, True])
def test_distortion_model_is_identical(negative_f):
    """BAL's k1, k2 on p = -P/Pz (y up) are our k1, k2 on y-down normalised coordinates."""
    prob = _random_problem(np.random.default_rng(7), negative_f=negative_f)
    assert (prob.cameras[:, 7] != 0).all()
    prj, ex, pred_engine = _engine_reprojection(prob)
    pred_bal = bal_project(prob.cameras, prob.points, prob.cam_idx, prob.pt_idx)
    assert np.abs(pred_engine - pred_bal).max() < 1e-6
    assert ex["flipped"].tolist() == (prob.cameras[:, 6] < 0).tolist()
    assert all(c.f > 0 for c in prj.cameras.values())
    # the in-front test survives the flip
    dz_front = []
    for c, iid in enumerate(ex["image_ids"]):
        img = prj.images[iid]
        sel = prob.cam_idx == c
        dz_front.append(project_with_depth(prob.points[prob.pt_idx[sel]], img.R(), img.X0, 1.0)[1] < 0)
    np.testing.assert_array_equal(np.concatenate(dz_front), bal_points_in_front(prob))


def test_project_to_bal_inverts_bal_to_project():
    prob = _random_problem(np.random.default_rng(3))
    prj, _ = bal_to_project(prob)
    back, ex = project_to_bal(prj)
    assert ex["image_ids"] == [str(c) for c in range(prob.n_cameras)]
    np.testing.assert_array_equal(back.cam_idx, prob.cam_idx)
    np.testing.assert_array_equal(back.pt_idx, prob.pt_idx)
    np.testing.assert_array_equal(back.points, prob.points)
    np.testing.assert_allclose(back.observations, prob.observations, atol=1e-12)
    np.testing.assert_allclose(back.cameras, prob.cameras, atol=1e-12)
    assert bal_cost(back) == pytest.approx(bal_cost(prob), rel=1e-12)
    prj.cameras["0"].p1 = 1e-4
    with pytest.raises(ValueError, match="p1"):
        project_to_bal(prj)


def test_nominal_sizes():
    s = nominal_image_sizes([0, 0, 1], [[10.2, -3.0], [-4.0, 20.0], [0.5, 0.5]], 3)
    assert s.tolist() == [[42, 42], [4, 4], [42, 42]]  # camera 2 has no observations


# ============================================================================ writing
@pytest.mark.parametrize("suffix", [".txt", ".txt.bz2", ".txt.gz"])
def test_write_read_round_trip(tmp_path, suffix):
    prob = _random_problem(np.random.default_rng(11))
    path = tmp_path / f"p{suffix}"
    write_bal(prob, path)
    if suffix.endswith(".bz2"):
        assert path.read_bytes().startswith(b"BZh")
    if suffix.endswith(".gz"):
        assert path.read_bytes().startswith(b"\x1f\x8b")
    back = read_bal(path)
    for name in ("cameras", "points", "cam_idx", "pt_idx", "observations"):
        np.testing.assert_array_equal(getattr(back, name), getattr(prob, name))
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_ladybug_round_trip_exact(ladybug, tmp_path):
    write_bal(ladybug, tmp_path / "l.txt")
    back = read_bal(tmp_path / "l.txt")
    for name in ("cameras", "points", "cam_idx", "pt_idx", "observations"):
        np.testing.assert_array_equal(getattr(back, name), getattr(ladybug, name))


def test_write_rejects_bad_problem(tmp_path):
    prob = _random_problem(np.random.default_rng(1))
    prob.pt_idx = prob.pt_idx.copy()
    prob.pt_idx[0] = 999
    with pytest.raises(ValueError, match="pt_idx"):
        write_bal(prob, tmp_path / "x.txt")
    assert not (tmp_path / "x.txt").exists()


# ============================================================================ malformed input
GOOD = """2 2 3
0 0 1.5 -2.5
1 0 3.0 4.0
1 1 -1e1 2
0.1
0.2
0.3
0 0 -5 500 0 0
0 0 0 0 0 -5 600 0.01 0.001
1 2 3
4 5 6
"""


def _err(tmp_path, text, name="p.txt") -> InputError:
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(InputError) as ei:
        read_bal(p)
    return ei.value


def test_good_small_file_any_layout(tmp_path):
    p = tmp_path / "p.txt"
    p.write_text(GOOD)
    prob = read_bal(p)
    assert prob.cameras.tolist()[1] == [0, 0, 0, 0, 0, -5, 600, 0.01, 0.001]
    assert prob.points.tolist() == [[1, 2, 3], [4, 5, 6]]
    assert prob.cam_idx.tolist() == [0, 1, 1] and prob.pt_idx.tolist() == [0, 0, 1]
    p.write_text(GOOD.replace("\n", "\r\n").replace("0.3\n", "0.3\n\n\n"))  # CRLF, blank lines
    assert read_bal(p).observations.tolist() == prob.observations.tolist()
    (tmp_path / "p.bz2").write_bytes(bz2.compress(GOOD.encode()))
    assert read_bal(tmp_path / "p.bz2").points.tolist() == prob.points.tolist()
    (tmp_path / "p.gz").write_bytes(gzip.compress(GOOD.encode()))
    assert read_bal(tmp_path / "p.gz").cameras.tolist() == prob.cameras.tolist()
    p.write_text(GOOD.rstrip("\n"))  # no final newline
    assert read_bal(p).points.tolist() == prob.points.tolist()


@pytest.mark.parametrize("text, line, field, problem", [
    ("", 1, "header", "empty"),
    ("\n\n", 1, "header", "empty"),
    ("2 2\n", 1, "header", "expected 3 values"),
    ("2 x 3\n", 1, "num_points", "'x' is not a non-negative integer"),
    ("2 -2 3\n", 1, "num_points", "non-negative"),
    ("0 0 3\n", 1, "header", "3 observations but 0 cameras"),
    (GOOD.replace("1 0 3.0 4.0", "1 0 3.0"), 3, "observation", "expected 4 values"),
    (GOOD.replace("1 0 3.0 4.0", "1 0 3.0 4.0 5"), 3, "observation", "got 5"),
    (GOOD.replace("1 0 3.0 4.0", "2 0 3.0 4.0"), 3, "camera", "index 2 out of range 0..1"),
    (GOOD.replace("1 0 3.0 4.0", "-1 0 3.0 4.0"), 3, "camera", "out of range"),
    (GOOD.replace("1 1 -1e1 2", "1 7 -1e1 2"), 4, "point", "index 7 out of range 0..1"),
    (GOOD.replace("1 1 -1e1 2", "1 99999999999999999999 -1e1 2"), 4, "point", "out of range 0..1"),
    (GOOD.replace("1 1 -1e1 2", "1 1 -1e400 2"), 4, "x", "'-1e400' is not a finite"),
    (GOOD.replace("1 0 3.0 4.0", "1.0 0 3.0 4.0"), 3, "camera", "'1.0' is not an integer"),
    (GOOD.replace("1 0 3.0 4.0", "1 0 3.0 abc"), 3, "y", "'abc' is not a number"),
    (GOOD.replace("1 0 3.0 4.0", "1 0 nan 4.0"), 3, "x", "'nan' is not a finite"),
    (GOOD.replace("1 0 3.0 4.0", "1 0 inf 4.0"), 3, "x", "not a finite"),
    (GOOD.replace("1 0 3.0 4.0", "1 0 3_0 4.0"), 3, "character", "'_'"),
    (GOOD.replace("1 1 -1e1 2", "1 0 -1e1 2"), 4, "point", "observes point 0 twice (first on line 3)"),
    (GOOD.replace("0.2\n", "0.2x\n"), 6, "camera 0 ry", "'0.2x' is not a number"),
    (GOOD.replace("0 0 -5 600 0.01 0.001", "0 0 -5 600 NaN 0.001"), 9, "camera 1 k1", "not a finite"),
    (GOOD.replace("4 5 6\n", "4 5 six\n"), 11, "point 1 Z", "'six' is not a number"),
    ("2 2 3\n0 0 1 2\n1 0 3 4\n", 4, "observation", "file ends after 2 of 3 observations"),
    (GOOD.replace("4 5 6\n", "4 5\n"), 12, "point 1 Z", "file ends after 23 of 24"),
    (GOOD.replace("4 5 6\n", ""), 11, "point 1 X", "truncated"),
    (GOOD + "7\n", 12, "end of file", "unexpected data '7'"),
    (GOOD.replace("4 5 6\n", "4 5 6 7 8\n"), 11, "end of file", "2 extra values"),
    ("1 1 2\n0 0 1 2\n0 0 3 4\n" + "0\n" * 12, 3, "point", "twice"),
])
def test_malformed(tmp_path, text, line, field, problem):
    e = _err(tmp_path, text)
    assert e.line == line, str(e)
    assert e.field == field, str(e)
    assert problem in e.problem, str(e)
    assert str(e).startswith(f"{tmp_path / 'p.txt'}:{line}: {field}: ")


def test_file_level_errors(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        read_bal(tmp_path / "missing.txt")
    with pytest.raises(InputError, match="is a directory"):
        read_bal(tmp_path)
    (tmp_path / "bad.bz2").write_bytes(b"BZh91AY&SYgarbage")
    with pytest.raises(InputError, match="corrupt bzip2"):
        read_bal(tmp_path / "bad.bz2")
    (tmp_path / "bad.gz").write_bytes(gzip.compress(GOOD.encode())[:-12])
    with pytest.raises(InputError, match="corrupt gzip"):
        read_bal(tmp_path / "bad.gz")
    (tmp_path / "bin.txt").write_bytes(b"1 1 1\n\xff\xfe\n")
    e = pytest.raises(InputError, read_bal, tmp_path / "bin.txt").value
    assert e.line == 2 and "UTF-8" in e.problem
    # line numbers in a compressed file are those of the decompressed text
    (tmp_path / "c.gz").write_bytes(gzip.compress(GOOD.replace("4 5 6", "4 5 x").encode()))
    e = pytest.raises(InputError, read_bal, tmp_path / "c.gz").value
    assert e.line == 11 and e.field == "point 1 Z"
