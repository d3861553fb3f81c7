"""Compare generated files with committed ones by their numbers, never by their float text.

The last digit of a float written by ``repr``/``json`` depends on the machine's maths library
(``arctan2``, BLAS) — the committed sample's ``truth.json`` differs in the 17th digit on another
machine — so a generator is reproducible when every number agrees within a stated tolerance
and every string, integer, key and row count agrees exactly.

A float pair agrees when ``|a − b| ≤ max(rel · max(|a|, |b|), abs_tol)`` (``math.isclose``);
the tolerances are in the files' own units (metres, pixels, degrees).
"""
from __future__ import annotations

import csv
import json
import math
import os

#: default tolerances: ~4500 ulp relative; absolute for values at or near zero
REL = 1e-12
ABS = 1e-12


def _number(text: str):
    """``int`` or ``float`` of a CSV cell, or None when the cell is not a number."""
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return None


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def value_differences(expected, actual, *, rel: float = REL, abs_tol: float = ABS, where: str = "") -> list[str]:
    """Differences between two JSON-like values (dicts, lists, numbers, strings, booleans, None).

    Integers compare exactly with integers; a pair with a float compares by the tolerances;
    anything else exactly.  Returns one line per difference, naming its path (``a.b[3]``).
    """
    here = where or "<root>"
    if isinstance(expected, dict) and isinstance(actual, dict):
        out = []
        for k in sorted(set(expected) | set(actual), key=str):
            if k not in actual:
                out.append(f"{here}: key {k!r} missing")
            elif k not in expected:
                out.append(f"{here}: unexpected key {k!r}")
            else:
                out += value_differences(expected[k], actual[k], rel=rel, abs_tol=abs_tol,
                                         where=f"{where}.{k}" if where else str(k))
        return out
    if isinstance(expected, list) and isinstance(actual, list):
        if len(expected) != len(actual):
            return [f"{here}: {len(actual)} items instead of {len(expected)}"]
        out = []
        for i, (e, a) in enumerate(zip(expected, actual)):
            out += value_differences(e, a, rel=rel, abs_tol=abs_tol, where=f"{where}[{i}]")
        return out
    if _is_number(expected) and _is_number(actual):
        if isinstance(expected, int) and isinstance(actual, int):
            ok = expected == actual
        else:
            ok = math.isclose(expected, actual, rel_tol=rel, abs_tol=abs_tol)
        return [] if ok else [f"{here}: {actual!r} instead of {expected!r}"]
    if type(expected) is not type(actual) or expected != actual:
        return [f"{here}: {actual!r} instead of {expected!r}"]
    return []


def csv_differences(expected_path, actual_path, *, rel: float = REL, abs_tol: float = ABS) -> list[str]:
    """Differences between two CSV files, cell by cell (numbers by the tolerances, text exactly)."""
    with open(expected_path, newline="", encoding="utf-8") as fh:
        exp = list(csv.reader(fh))
    with open(actual_path, newline="", encoding="utf-8") as fh:
        act = list(csv.reader(fh))
    name = os.path.basename(str(expected_path))
    if len(exp) != len(act):
        return [f"{name}: {len(act)} rows instead of {len(exp)}"]
    out = []
    for line, (re_, ra) in enumerate(zip(exp, act), 1):
        if len(re_) != len(ra):
            out.append(f"{name}:{line}: {len(ra)} cells instead of {len(re_)}")
            continue
        for col, (ce, ca) in enumerate(zip(re_, ra), 1):
            ne, na = _number(ce), _number(ca)
            if ne is not None and na is not None:
                out += value_differences(ne, na, rel=rel, abs_tol=abs_tol, where=f"{name}:{line}:{col}")
            elif ce != ca:
                out.append(f"{name}:{line}:{col}: {ca!r} instead of {ce!r}")
    return out


def folder_differences(expected_dir, actual_dir, *, rel: float = REL, abs_tol: float = ABS) -> list[str]:
    """Differences between two folders of generated files (not recursive).

    The same file names; ``*.json`` compared by :func:`value_differences`, ``*.csv`` by
    :func:`csv_differences`, any other file byte for byte.
    """
    names_e = sorted(n for n in os.listdir(expected_dir) if os.path.isfile(os.path.join(expected_dir, n)))
    names_a = sorted(n for n in os.listdir(actual_dir) if os.path.isfile(os.path.join(actual_dir, n)))
    out = [f"{n}: missing" for n in names_e if n not in names_a]
    out += [f"{n}: unexpected file" for n in names_a if n not in names_e]
    for n in (n for n in names_e if n in names_a):
        pe, pa = os.path.join(expected_dir, n), os.path.join(actual_dir, n)
        if n.endswith(".json"):
            with open(pe, encoding="utf-8") as fe, open(pa, encoding="utf-8") as fa:
                out += [f"{n}: {d}" for d in value_differences(json.load(fe), json.load(fa), rel=rel,
                                                                abs_tol=abs_tol)]
        elif n.endswith(".csv"):
            out += csv_differences(pe, pa, rel=rel, abs_tol=abs_tol)
        else:
            with open(pe, "rb") as fe, open(pa, "rb") as fa:
                if fe.read() != fa.read():
                    out.append(f"{n}: bytes differ")
    return out
