"""engine.io.opk_csv: orthority's exterior orientation list (filename,x,y,z,omega,phi,kappa)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from engine.errors import InputError
from engine.io.opk_csv import read_opk_csv

DATA_IO = "orthority_ngi_odm_testdata/io"


def _write(tmp_path, text, name="ext.csv"):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def test_comma_file_in_any_column_order(tmp_path):
    p = _write(tmp_path, "# frames\nKAPPA,phi,omega,z,y,x,Filename\n-179.087,0.298,-0.349,5258.308,-3727407.037,"
                         "-55094.504,f0182\n\n")
    (row,) = read_opk_csv(p)
    assert row.name == "f0182" and row.camera is None and row.line == 3
    np.testing.assert_allclose(row.X0, [-55094.504, -3727407.037, 5258.308], rtol=0, atol=1e-9)
    np.testing.assert_allclose(row.opk, np.radians([-0.349, 0.298, -179.087]), rtol=0, atol=1e-15)


def test_space_separated_with_single_quotes(tmp_path):
    p = _write(tmp_path, "'filename' 'x' 'y' 'z' 'omega' 'phi' 'kappa' 'camera'\n"
                         "'100_0142' 292710.217 2731048.771 186.446 28.831 0.94 1.782 'dji fc6310r 5472 3648'\n")
    (row,) = read_opk_csv(p)
    assert row.name == "100_0142" and row.camera == "dji fc6310r 5472 3648"
    assert row.opk[0] == pytest.approx(math.radians(28.831), abs=1e-15)


@pytest.mark.parametrize("text, line, field", [
    ("filename,x,y,z,omega,phi\n", 1, "kappa"),                                  # a missing column
    ("filename,x,y,z,omega,phi,kappa\na,1,2,3,0,0\n", 2, "row"),                 # a missing cell
    ("filename,x,y,z,omega,phi,kappa\na,1,2,nan,0,0,0\n", 2, "z"),
    ("filename,x,y,z,omega,phi,kappa\na,1e9,2,3,0,0,0\n", 2, "x"),              # |X| ≤ 1e8 m
    ("filename,x,y,z,omega,phi,kappa\na,1,2,3,0,0,2e4\n", 2, "kappa"),          # |angle| ≤ 1e4°
    ("filename,x,y,z,omega,phi,kappa\na,1,2,3,0,1e-100000000,0\n", 2, "phi"),   # bounded parsing
    ("filename,x,y,z,omega,phi,kappa\n,1,2,3,0,0,0\n", 2, "filename"),
    ("filename,x,y,z,omega,phi,kappa\na,1,2,3,0,0,0\na,1,2,3,0,0,0\n", 3, "filename"),
    ("# only a comment\n", None, "header"),
])
def test_errors_name_line_and_field(tmp_path, text, line, field):
    with pytest.raises(InputError) as e:
        read_opk_csv(_write(tmp_path, text))
    assert (e.value.line, e.value.field) == (line, field)


def test_only_regular_files(tmp_path):
    import os
    os.mkfifo(tmp_path / "fifo.csv")
    with pytest.raises(InputError) as e:
        read_opk_csv(tmp_path / "fifo.csv")
    assert e.value.field == "file"


@pytest.mark.data
def test_orthority_files(data_dir):
    from helpers import required_dir
    io = required_dir(data_dir / DATA_IO)
    ngi = read_opk_csv(io / "ngi_xyz_opk.csv")
    odm = read_opk_csv(io / "odm_xyz_opk.csv")
    assert len(ngi) == 4 and ngi[0].name == "3324c_2015_1004_05_0182_RGB"
    assert ngi[0].X0[2] == pytest.approx(5258.308, abs=1e-9)
    assert len(odm) >= 2 and all(r.camera for r in odm)
