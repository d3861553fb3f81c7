"""Control-point files and measurement merging (engine.io.control, engine.io.odm.gcp_observations)."""
from __future__ import annotations

import os
import random

import numpy as np
import pytest

from engine.errors import InputError, PglabError
from engine.geometry.camera import Camera
from engine.io.control import MergePolicy, is_gcp_list, merge_measurements, read_control_file
from engine.io.odm import gcp_observations, read_gcp_list
from engine.project import Image, ObjectPoint, Observation, Project

GCP = """WGS84 UTM 33N
430000.000 5550000.000 200.0 100.5 200.5 IMG_1.JPG G1
430010.000 5550000.000 201.0 900.0 210.0 IMG_1.JPG G2
430010.000 5550000.000 201.0 800.0 220.0 IMG_2.JPG G2
"""


def _project():
    p = Project()
    p.cameras["c"] = Camera("c", 1000.0, 500.0, 375.0, 1000, 750)
    p.images["IMG_1"] = Image("IMG_1", "c", "photos/IMG_1.JPG")
    p.images["IMG_2"] = Image("IMG_2", "c", "/abs/IMG_2.JPG")
    return p


def test_point_list_with_sigma_and_default_sigma(tmp_path):
    f = tmp_path / "ctrl.csv"
    f.write_text("id,X,Y,Z,sigma\nA,1,2,3,0.02\nB,4,5,6,0.03\n")
    assert not is_gcp_list(f)
    cf = read_control_file(f, sigma_m=0.5)
    assert cf.kind == "point_list" and cf.ids == ["A", "B"]
    np.testing.assert_array_equal(cf.XYZ, [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_allclose(cf.sigma, [[0.02] * 3, [0.03] * 3], rtol=0, atol=0)
    g = tmp_path / "ctrl2.csv"
    g.write_text("A,1,2,3\n")
    assert read_control_file(g, sigma_m=0.01).sigma.tolist() == [[0.01, 0.01, 0.01]]
    assert read_control_file(g).sigma is None


def test_gcp_list_detected_and_converted(tmp_path):
    f = tmp_path / "gcp_list.txt"
    f.write_text(GCP)
    assert is_gcp_list(f)
    cf = read_control_file(f)
    assert cf.kind == "gcp_list" and cf.ids == ["G1", "G2"] and cf.gcp_list is not None
    # UTM stays UTM: the coordinates are the file's (metres)
    np.testing.assert_allclose(cf.XYZ[1], [430010.0, 5550000.0, 201.0], rtol=0, atol=1e-9)


def test_gcp_observations_match_by_file_and_base_name(tmp_path):
    f = tmp_path / "gcp_list.txt"
    f.write_text(GCP)
    obs = gcp_observations(_project(), read_gcp_list(f))
    assert [(o.image, o.point) for o in obs] == [("IMG_1", "G1"), ("IMG_1", "G2"), ("IMG_2", "G2")]
    np.testing.assert_allclose(obs[0].uv, [101.0, 201.0], atol=1e-12)  # ODM pixel centres + 0.5


def test_gcp_observation_outside_the_photo_names_the_line(tmp_path):
    f = tmp_path / "gcp_list.txt"
    f.write_text(GCP.replace("900.0 210.0", "1900.0 210.0"))
    with pytest.raises(InputError) as e:
        gcp_observations(_project(), read_gcp_list(f))
    assert e.value.line == 3 and e.value.field == "im_x" and str(f) in str(e.value)


def test_merge_policies_count_what_they_did():
    p = _project()
    p.points["A"] = ObjectPoint("A", np.zeros(3))
    p.observations = [Observation("IMG_1", "A", np.array([10.0, 10.0]))]
    new = [Observation("IMG_1", "A", np.array([11.0, 12.0])), Observation("IMG_2", "B", np.array([5.0, 6.0]))]
    q = _project()
    q.points = dict(p.points)
    q.observations = list(p.observations)
    rep = merge_measurements(p, new, "replace")
    assert (rep.added, rep.replaced, rep.kept, rep.new_points) == (1, 1, 0, ["B"])
    assert {(o.image, o.point): tuple(o.uv) for o in p.observations} == {("IMG_1", "A"): (11.0, 12.0),
                                                                        ("IMG_2", "B"): (5.0, 6.0)}
    rep = merge_measurements(q, new, MergePolicy.KEEP)
    assert (rep.added, rep.replaced, rep.kept) == (1, 0, 1)
    assert {(o.image, o.point): tuple(o.uv) for o in q.observations}[("IMG_1", "A")] == (10.0, 10.0)
    assert "1 already measured (kept)" in rep.summary()
    with pytest.raises(InputError) as e:
        merge_measurements(q, new, "overwrite")
    assert e.value.field == "policy"


@pytest.mark.parametrize("seed", [0, 1])
def test_fuzz_control_files_give_named_errors_only(tmp_path, seed):
    """Mutated gcp lists and point lists: InputError (or a result), never another exception."""
    rng = random.Random(seed)
    bases = [GCP, "id,X,Y,Z,sigma\nA,1,2,3,0.02\nB,4,5,6,0.03\n"]
    alphabet = "0123456789.,-+eE \t\n#xyzNaNinf\x00é"
    n = int(os.environ.get("PGLAB_FUZZ_N", "150"))
    for k in range(n):
        text = list(rng.choice(bases))
        for _ in range(rng.randint(1, 6)):
            op = rng.random()
            pos = rng.randrange(len(text) + 1)
            if op < 0.4 and text:
                del text[min(pos, len(text) - 1)]
            elif op < 0.8:
                text.insert(pos, rng.choice(alphabet))
            else:
                text[pos:pos] = list(rng.choice(bases))[:rng.randint(0, 40)]
        f = tmp_path / f"f{k}.txt"
        f.write_text("".join(text), encoding="utf-8")
        try:
            cf = read_control_file(f, sigma_m=0.01)
        except PglabError:
            continue
        assert cf.XYZ.shape == (len(cf.ids), 3)
        assert np.all(np.isfinite(cf.XYZ)), (f.read_text(), cf.XYZ)
