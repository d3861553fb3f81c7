"""engine.io.jsonio: the one numpy JSON converter and the atomic JSON writer."""
from __future__ import annotations

import json
import math
import pathlib

import numpy as np
import pytest

from engine.io.jsonio import dumps, finite_json, json_default, write_json


class _WithDict:
    def to_dict(self):
        return {"a": np.float32(0.5), "b": np.arange(3)}


def test_json_default_converts_numpy_results_and_paths():
    assert json_default(np.array([[1.5, 2.0], [3.0, 4.25]])) == [[1.5, 2.0], [3.0, 4.25]]
    v = json_default(np.float32(0.25))
    assert v == 0.25 and type(v) is float
    assert json_default(np.int64(7)) == 7 and type(json_default(np.int64(7))) is int
    assert json_default(np.bool_(True)) is True
    assert json_default(pathlib.Path("a") / "b.json") == str(pathlib.Path("a") / "b.json")
    assert json.loads(dumps({"r": _WithDict()})) == {"r": {"a": 0.5, "b": [0, 1, 2]}}
    with pytest.raises(TypeError, match="not JSON serialisable: object"):
        json_default(object())


def test_strict_dumps_writes_null_for_non_finite_floats():
    data = {"x": [1.0, math.nan, np.inf], "y": np.array([-np.inf, 2.0]), 3: {"z": float("nan")}}
    assert json.loads(dumps(data, strict=True)) == {"x": [1.0, None, None], "y": [None, 2.0], "3": {"z": None}}
    assert "NaN" in dumps(data) and "Infinity" in dumps(data)  # not strict: json's own non-finite tokens
    assert finite_json((1.0, [math.inf], {"a": -math.inf})) == [1.0, [None], {"a": None}]


def test_write_json_is_atomic_and_ends_with_a_newline(tmp_path):
    path = tmp_path / "sub" / "r.json"
    assert write_json(path, {"v": np.array([0.1, 0.2])}) == str(path)
    text = path.read_text(encoding="utf-8")
    assert text.endswith("}\n") and json.loads(text) == {"v": [0.1, 0.2]}
    with pytest.raises(TypeError):
        write_json(path, {"v": object()})
    assert json.loads(path.read_text(encoding="utf-8")) == {"v": [0.1, 0.2]}  # unchanged
    assert sorted(p.name for p in path.parent.iterdir()) == ["r.json"]  # no temporary file left
