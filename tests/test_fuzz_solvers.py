"""Seeded fuzz test of degenerate and out-of-range geometry in the solvers (issue 13, R2).

A valid small synthetic block (engine.synthetic.blocks.close_range: a ring of 5 photos around a
2 m object, 10 control points with σ 1 mm, 3 check points, tie points, a scale bar) is mutated
many times with a fixed seed — interior orientation (f, cx, cy, distortion), image coordinates,
σ of observations / control / distances, control coordinates, approximate exterior
orientation set to extreme values (0, ±1e-300, ±1e26, ±1e308, 5e-324, NaN, ±inf), duplicated
observations and points, collinear or coplanar control, a single photo, too few points — and
space resection, DLT, intersection and the bundle adjustment are run on every mutant.

Asserted: only :class:`engine.errors.PglabError` escapes (in practice InputError or a
DegenerateGeometryError subclass), every number of a successful result is finite, and the JSON
of the result with ``strict=True`` (what ``--json`` writes) succeeds.

``PGLAB_FUZZ_N`` sets the number of mutants (default 600: about 20 s on the 2-core machine),
``PGLAB_FUZZ_SEED`` the seed.
"""
from __future__ import annotations

import copy
import dataclasses
import os

import numpy as np
import pytest

from engine.adjustment.bundle import BundleOptions, bundle_adjust
from engine.errors import DegenerateGeometryError, InputError, PglabError
from engine.geometry.guards import nonfinite_path
from engine.geometry.intersection import intersect_project
from engine.io.jsonio import dumps
from engine.orientation.dlt import dlt
from engine.orientation.resection import resect_image

from _guard_block import control_block

pytestmark = pytest.mark.fuzz

N_MUTANTS = int(os.environ.get("PGLAB_FUZZ_N", "600"))
SEED = int(os.environ.get("PGLAB_FUZZ_SEED", "20261225"))
EXTREMES = (0.0, 1e-300, -1e-300, 1e26, -1e26, 1e308, -1e308, 5e-324, np.nan, np.inf, -np.inf)
IO_NAMES = ("f", "cx", "cy", "k1", "k2", "k3", "p1", "p2", "b1", "b2")


BASE = control_block(seed=5, n_img=5, n_pts=30, tie_xyz=True)


# ============================================================================ mutations
def _value(rng):
    return EXTREMES[rng.integers(len(EXTREMES))]


def _m_camera(p, rng):
    cid = next(iter(p.cameras))
    name = IO_NAMES[rng.integers(len(IO_NAMES))]
    p.cameras[cid] = dataclasses.replace(p.cameras[cid], **{name: float(_value(rng))})


def _m_pixel(p, rng):
    o = p.observations[rng.integers(len(p.observations))]
    uv = np.array(o.uv, float)
    if rng.random() < 0.5:
        uv[rng.integers(2)] = _value(rng)
    else:  # far outside the frame
        uv[rng.integers(2)] += float(rng.choice([-1, 1])) * 10 ** rng.uniform(3, 9)
    o.uv = uv


def _m_obs_sigma(p, rng):
    o = p.observations[rng.integers(len(p.observations))]
    o.sigma = np.full(2, abs(_value(rng)))


def _m_control_sigma(p, rng):
    pt = p.points[f"P{rng.integers(10):03d}"]
    s = np.full(3, 0.001)
    s[rng.integers(3)] = abs(_value(rng))
    pt.sigma = s


def _m_distance(p, rng):
    d = p.distances[0]
    if rng.random() < 0.5:
        d.sigma = abs(_value(rng))
    else:
        d.distance = _value(rng)


def _m_control_xyz(p, rng):
    pt = p.points[f"P{rng.integers(10):03d}"]
    X = np.array(pt.XYZ, float)
    X[rng.integers(3)] = _value(rng)
    pt.XYZ = X


def _m_eo(p, rng):
    img = p.images[list(p.images)[rng.integers(len(p.images))]]
    if rng.random() < 0.5:
        X = np.array(img.X0, float)
        X[rng.integers(3)] = _value(rng)
        img.X0 = X
    else:
        a = np.array(img.opk, float)
        a[rng.integers(3)] = _value(rng)
        img.opk = a


def _m_duplicates(p, rng):
    if rng.random() < 0.5:  # every observation twice
        p.observations.extend(copy.deepcopy(p.observations))
    else:  # all control points at one place
        X = np.array(p.points["P000"].XYZ, float)
        for k in range(10):
            p.points[f"P{k:03d}"].XYZ = X.copy()


def _m_collinear(p, rng):
    d = rng.normal(size=3)
    for k in range(10):
        p.points[f"P{k:03d}"].XYZ = d * (k - 4.5) * 0.1 * (1.0 if rng.random() < 0.5 else 1e-300)


def _m_coplanar(p, rng):
    for k in range(10):
        X = np.array(p.points[f"P{k:03d}"].XYZ, float)
        X[2] = 0.0
        p.points[f"P{k:03d}"].XYZ = X


def _m_single_photo(p, rng):
    keep = list(p.images)[rng.integers(len(p.images))]
    p.images = {keep: p.images[keep]}
    p.observations = [o for o in p.observations if o.image == keep]


def _m_few_points(p, rng):
    keep = {f"P{k:03d}" for k in rng.choice(30, size=int(rng.integers(1, 6)), replace=False)}
    p.observations = [o for o in p.observations if o.point in keep]


def _m_same_centre(p, rng):
    X0 = np.array(next(iter(p.images.values())).X0, float)
    for img in p.images.values():
        img.X0 = X0.copy()


MUTATIONS = (_m_camera, _m_pixel, _m_obs_sigma, _m_control_sigma, _m_distance, _m_control_xyz, _m_eo,
             _m_duplicates, _m_collinear, _m_coplanar, _m_single_photo, _m_few_points, _m_same_centre)
# the value mutations are drawn more often than the structural ones
WEIGHTS = np.array([4, 3, 2, 2, 2, 2, 3, 1, 1, 1, 1, 1, 1], float)


def _mutant(rng):
    p = copy.deepcopy(BASE)
    names = []
    for _ in range(int(rng.integers(1, 3))):
        m = MUTATIONS[rng.choice(len(MUTATIONS), p=WEIGHTS / WEIGHTS.sum())]
        m(p, rng)
        names.append(m.__name__[3:])
    return p, names


# ============================================================================ solvers
def _resection(p, iid):
    return resect_image(p, iid, use_initial=False)


def _dlt(p, iid):
    ids, uv, XYZ = p.image_points(iid, ("control",))
    ok = np.all(np.isfinite(XYZ), axis=1) if len(XYZ) else np.zeros(0, bool)
    cam = p.camera_of(iid)
    xy = np.column_stack([uv[ok, 0] - cam.width / 2.0, cam.height / 2.0 - uv[ok, 1]])
    return dlt(xy, XYZ[ok], ids=[i for i, m in zip(ids, ok) if m])


def _intersection(p, iid):
    return intersect_project(p)


def _bundle(p, iid):
    return bundle_adjust(p, BundleOptions(max_iterations=15))


SOLVERS = {"resection": _resection, "dlt": _dlt, "intersection": _intersection, "bundle": _bundle}


def _check(result, what):
    where = nonfinite_path(result)
    assert where is None, f"{what}: non-finite number at {where}"
    data = {k: v.to_dict() for k, v in result.items()} if isinstance(result, dict) else result.to_dict()
    dumps(data, strict=True)


def test_fuzz_solvers_only_raise_named_errors():
    rng = np.random.default_rng(SEED)
    outcomes = {name: {"ok": 0, "error": 0} for name in SOLVERS}
    for n in range(N_MUTANTS):
        p, names = _mutant(rng)
        iid = list(p.images)[rng.integers(len(p.images))]
        for solver, run in SOLVERS.items():
            what = f"mutant {n} ({', '.join(names)}), {solver} ({iid})"
            q = copy.deepcopy(p) if solver != "bundle" else p
            try:
                result = run(q, iid)
            except (InputError, DegenerateGeometryError) as err:
                assert str(err), what
                outcomes[solver]["error"] += 1
                continue
            except PglabError as err:  # Cancelled is never asked for here
                pytest.fail(f"{what}: unexpected {type(err).__name__}: {err}")
            except Exception as err:  # noqa: BLE001 - the point of the test
                raise AssertionError(f"{what}: {type(err).__name__} escaped: {err}") from err
            _check(result, what)
            outcomes[solver]["ok"] += 1
    # the mutants exercise both outcomes of every solver
    for solver, c in outcomes.items():
        assert c["ok"] > 0 and c["error"] > 0, (solver, c)


def test_unmutated_block_solves():
    """The base block itself is valid: every solver succeeds with finite numbers."""
    for iid in BASE.images:
        for solver, run in SOLVERS.items():
            _check(run(copy.deepcopy(BASE), iid), solver)
