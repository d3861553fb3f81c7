"""PLY (Stanford polygon file) reader and writer for point clouds and triangle meshes.

Formats: ``ascii 1.0``, ``binary_little_endian 1.0`` (written by default) and, for reading,
``binary_big_endian 1.0``.  The ``vertex`` element carries ``x y z`` and optionally
``nx ny nz``, ``red green blue`` (uchar; float colours in 0..1 are scaled on reading) and the
extra properties of :class:`engine.pointcloud.PointCloud`: ``n_views``, ``sigma`` (metres) and
``confidence`` (0..1), all written as float because COLMAP's reader accepts only float, double and uchar properties.  A ``face`` element with a ``vertex_indices`` (or ``vertex_index``) list makes
the file a mesh; polygons with more than three corners are triangulated as fans on reading.

Compatibility: files written by COLMAP / pycolmap (``fused.ply``: float ``x y z nx ny nz``,
uchar ``red green blue``; ``Reconstruction.export_PLY``; Poisson meshes with face lists) are
read, and what we write is read by pycolmap (``Reconstruction.import_PLY``, ``poisson_meshing``),
trimesh, Blender and CloudCompare.  Coordinates are written as ``double`` (float64, survey
coordinates keep 0.1 mm); pass ``coord_dtype="float32"`` for tools that only accept floats.

Malformed input raises :class:`engine.errors.InputError` with the file, the header line or the
element/record, the field and the problem.  Writers are atomic (temporary file + rename).
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..pointcloud import PointCloud
from . import limits
from .atomic import write_files_atomically

__all__ = ["write_ply", "read_ply", "write_mesh_ply", "read_mesh_ply", "PlyMesh", "read_ply_elements", "offset_ply_ascii"]

# PLY scalar type names (both the classic and the sized spellings) → numpy type codes
_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


@dataclass
class _Property:
    name: str
    dtype: str                 # numpy code of the value ("f4", "u1", …)
    count_dtype: str | None = None   # list properties: type of the length prefix
    line: int = 0              # header line number (1-based) where it was declared

    @property
    def is_list(self) -> bool:
        return self.count_dtype is not None


@dataclass
class _Element:
    name: str
    count: int
    line: int
    props: list


@dataclass
class PlyMesh:
    """A triangle mesh read from PLY: ``vertices`` (V, 3) float64, ``faces`` (F, 3) int64,
    ``colors`` (V, 3) uint8 or None, ``normals`` (V, 3) float64 or None."""

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray | None = None
    normals: np.ndarray | None = None


# ----------------------------------------------------------------------------- reading
#: longest header line [bytes] and most header lines of a PLY file
_MAX_HEADER_LINE = 4096
_MAX_HEADER_LINES = 10_000


def _parse_header(path: str, fh):
    magic = fh.readline(_MAX_HEADER_LINE)
    if magic.strip() != b"ply":
        raise InputError(path, 1, "magic", "not a PLY file (the first line must be 'ply')")
    fmt = None
    elements: list[_Element] = []
    lineno = 1
    while True:
        raw = fh.readline(_MAX_HEADER_LINE + 1)
        lineno += 1
        if not raw:
            raise InputError(path, lineno, "header", "file ends before 'end_header'")
        if len(raw) > _MAX_HEADER_LINE or lineno > _MAX_HEADER_LINES:
            raise InputError(path, lineno, "header", f"header line longer than {_MAX_HEADER_LINE} bytes "
                             f"or more than {_MAX_HEADER_LINES} header lines")
        try:
            line = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            raise InputError(path, lineno, "header", "non-ASCII bytes in the header") from None
        if not line or line.startswith(("comment", "obj_info")):
            continue
        tok = line.split()
        key = tok[0]
        if key == "end_header":
            break
        if key == "format":
            if len(tok) != 3 or tok[1] not in _FORMATS:
                raise InputError(path, lineno, "format", f"unsupported format line '{line}' "
                                 "(ascii, binary_little_endian or binary_big_endian)")
            if tok[2] != "1.0":
                raise InputError(path, lineno, "format", f"unsupported PLY version '{tok[2]}'")
            fmt = tok[1]
        elif key == "element":
            if len(tok) != 3:
                raise InputError(path, lineno, "element", f"expected 'element NAME COUNT', got '{line}'")
            if len(tok[2]) > limits.MAX_NUMBER_CHARS or not tok[2].isascii():
                raise InputError(path, lineno, "element", f"count '{tok[2][:20]}' is not an integer")
            try:
                count = int(tok[2])
            except ValueError:
                raise InputError(path, lineno, "element", f"count '{tok[2]}' is not an integer") from None
            if count < 0:
                raise InputError(path, lineno, "element", f"negative count {count}")
            if count > limits.MAX_COUNT:
                raise InputError(path, lineno, "element", f"count {count} is more than the limit of {limits.MAX_COUNT}")
            elements.append(_Element(tok[1], count, lineno, []))
        elif key == "property":
            if not elements:
                raise InputError(path, lineno, "property", "property before any element")
            if len(tok) >= 2 and tok[1] == "list":
                if len(tok) != 5:
                    raise InputError(path, lineno, "property", f"expected 'property list CTYPE TYPE NAME', got '{line}'")
                ct, vt, name = tok[2], tok[3], tok[4]
                for t in (ct, vt):
                    if t not in _TYPES:
                        raise InputError(path, lineno, name, f"unknown PLY type '{t}'")
                if _TYPES[ct][0] == "f":
                    raise InputError(path, lineno, name, "list length type must be an integer type")
                elements[-1].props.append(_Property(name, _TYPES[vt], _TYPES[ct], lineno))
            else:
                if len(tok) != 3:
                    raise InputError(path, lineno, "property", f"expected 'property TYPE NAME', got '{line}'")
                if tok[1] not in _TYPES:
                    raise InputError(path, lineno, tok[2], f"unknown PLY type '{tok[1]}'")
                elements[-1].props.append(_Property(tok[2], _TYPES[tok[1]], None, lineno))
        else:
            raise InputError(path, lineno, "header", f"unknown header keyword '{key}'")
    if fmt is None:
        raise InputError(path, 2, "format", "missing 'format' line")
    return fmt, elements, lineno


def _read_ascii(path, fh, elements, header_lines):
    body = fh.read()
    _check_counts(path, elements, len(body), True)
    if max(map(len, body.split()), default=0) > limits.MAX_NUMBER_CHARS:
        tok = next(t for t in body.split() if len(t) > limits.MAX_NUMBER_CHARS)
        line = header_lines + 1 + body[:body.find(tok)].count(b"\n")
        raise InputError(path, line, "value", limits.number_problem(tok.decode("ascii", "replace")))
    lines = body.decode("ascii", errors="replace").splitlines()
    # drop blank lines but keep the original line numbers for messages
    numbered = [(header_lines + 1 + i, ln) for i, ln in enumerate(lines) if ln.strip()]
    pos = 0
    out = {}
    for el in elements:
        rows = numbered[pos:pos + el.count]
        if len(rows) < el.count:
            last = numbered[-1][0] if numbered else header_lines
            raise InputError(path, last + 1, el.name, f"file ends after {len(rows)} of {el.count} records")
        pos += el.count
        data = {}
        if not any(p.is_list for p in el.props):
            n = len(el.props)
            toks = [r[1].split() for r in rows]
            for (lineno, _), t in zip(rows, toks):
                if len(t) != n:
                    raise InputError(path, lineno, el.name, f"expected {n} values, found {len(t)}")
            try:
                arr = np.array(toks, dtype=float).reshape(el.count, n)
            except ValueError:
                for (lineno, _), t in zip(rows, toks):
                    for p, v in zip(el.props, t):
                        try:
                            float(v)
                        except ValueError:
                            raise InputError(path, lineno, p.name, f"'{v}' is not a number") from None
                raise
            for k, p in enumerate(el.props):
                if p.dtype[0] != "f":
                    _check_integers(path, rows, el.name, p, arr[:, k])
                data[p.name] = arr[:, k].astype(p.dtype) if p.dtype[0] != "f" else arr[:, k]
        else:
            cols = {p.name: [] for p in el.props}
            for lineno, ln in rows:
                t = ln.split()
                j = 0
                for p in el.props:
                    try:
                        if p.is_list:
                            m = int(t[j])
                            if m < 0 or j + 1 + m > len(t):
                                raise InputError(path, lineno, p.name, f"list of {m} values does not fit the line")
                            cols[p.name].append(np.array(t[j + 1:j + 1 + m], dtype=float))
                            j += 1 + m
                        else:
                            cols[p.name].append(float(t[j]))
                            j += 1
                    except IndexError:
                        raise InputError(path, lineno, p.name, "missing value") from None
                    except ValueError:
                        raise InputError(path, lineno, p.name, "value is not a number") from None
                if j != len(t):
                    raise InputError(path, lineno, el.name, f"{len(t) - j} extra values at the end of the line")
            for p in el.props:
                data[p.name] = cols[p.name] if p.is_list else np.array(cols[p.name])
        out[el.name] = data
    return out


def _check_counts(path, elements, body_bytes: int, ascii_: bool) -> None:
    """Every declared record needs at least one byte (ascii: two, a value and a line end) and a
    binary record its scalar properties and list counts: refuse counts the body cannot hold."""
    need = 0
    for el in elements:
        size = 2 if ascii_ else max(1, sum(np.dtype(p.count_dtype if p.is_list else p.dtype).itemsize
                                           for p in el.props))
        need += el.count * size
        if need > body_bytes:
            raise InputError(path, el.line, el.name, f"data truncated: {el.count} records declared, but the "
                             f"file holds only {body_bytes} bytes after the header")


def _read_binary(path, fh, elements, endian):
    buf = fh.read()
    _check_counts(path, elements, len(buf), False)
    off = 0
    out = {}
    for el in elements:
        if not any(p.is_list for p in el.props):
            dt = np.dtype([(f"p{k}", endian + p.dtype) for k, p in enumerate(el.props)])
            need = dt.itemsize * el.count
            if off + need > len(buf):
                got = (len(buf) - off) // max(dt.itemsize, 1)
                raise InputError(path, None, el.name, f"binary data truncated: {got} of {el.count} records present")
            arr = np.frombuffer(buf, dtype=dt, count=el.count, offset=off)
            off += need
            out[el.name] = {p.name: arr[f"p{k}"].astype(p.dtype) for k, p in enumerate(el.props)}
            continue
        # fast path: exactly one list property, every list has the same length as the first one
        lists = [p for p in el.props if p.is_list]
        data = None
        if len(lists) == 1 and el.count > 0:
            data = _try_fixed_lists(buf, off, el, endian)
        if data is not None:
            data, off = data
            out[el.name] = data
            continue
        # general (slow) path: record by record
        cols = {p.name: [] for p in el.props}
        for rec in range(el.count):
            for p in el.props:
                if p.is_list:
                    cdt = np.dtype(endian + p.count_dtype)
                    if off + cdt.itemsize > len(buf):
                        raise InputError(path, None, f"{el.name}[{rec}].{p.name}", "binary data truncated")
                    m = int(np.frombuffer(buf, cdt, 1, off)[0])
                    off += cdt.itemsize
                    vdt = np.dtype(endian + p.dtype)
                    if m < 0:
                        raise InputError(path, None, f"{el.name}[{rec}].{p.name}", f"negative list length {m}")
                    if off + m * vdt.itemsize > len(buf):
                        raise InputError(path, None, f"{el.name}[{rec}].{p.name}", "binary data truncated")
                    cols[p.name].append(np.frombuffer(buf, vdt, m, off).astype(float))
                    off += m * vdt.itemsize
                else:
                    vdt = np.dtype(endian + p.dtype)
                    if off + vdt.itemsize > len(buf):
                        raise InputError(path, None, f"{el.name}[{rec}].{p.name}", "binary data truncated")
                    cols[p.name].append(np.frombuffer(buf, vdt, 1, off)[0])
                    off += vdt.itemsize
        out[el.name] = {p.name: (cols[p.name] if p.is_list else np.array(cols[p.name])) for p in el.props}
    return out


def _try_fixed_lists(buf, off, el, endian):
    """Structured read of an element whose single list property has a constant length."""
    # length of the first list: skip the scalar properties before it
    pre = 0
    for p in el.props:
        if p.is_list:
            cdt = np.dtype(endian + p.count_dtype)
            if off + pre + cdt.itemsize > len(buf):
                return None
            m = int(np.frombuffer(buf, cdt, 1, off + pre)[0])
            if m < 0 or m > len(buf):
                return None
            break
        pre += np.dtype(p.dtype).itemsize
    fields = []
    for k, p in enumerate(el.props):
        if p.is_list:
            fields.append((f"n{k}", endian + p.count_dtype))
            if m:
                fields.append((f"p{k}", endian + p.dtype, (m,)))
        else:
            fields.append((f"p{k}", endian + p.dtype))
    dt = np.dtype(fields)
    need = dt.itemsize * el.count
    if off + need > len(buf):
        return None
    arr = np.frombuffer(buf, dtype=dt, count=el.count, offset=off)
    data = {}
    for k, p in enumerate(el.props):
        if p.is_list:
            if not np.all(arr[f"n{k}"] == m):
                return None
            ldt = np.int64 if np.issubdtype(np.dtype(p.dtype), np.integer) else np.float64
            if ldt is np.int64 and p.dtype == "u8":  # pragma: no cover - no 64-bit PLY type
                return None
            data[p.name] = (arr[f"p{k}"].astype(ldt) if m else np.zeros((el.count, 0), ldt))
        else:
            data[p.name] = arr[f"p{k}"].astype(p.dtype)
    return data, off + need


def _check_integers(path, rows, element, prop, values) -> None:
    """ASCII values of an integer-typed property: integers within the type's range."""
    info = np.iinfo(prop.dtype)
    bad = ~(np.isfinite(values) & (values == np.round(values)) & (values >= info.min) & (values <= info.max))
    if bad.any():
        k = int(np.argmax(bad))
        raise InputError(path, rows[k][0], prop.name, f"{values[k]!r} is not an integer of type {prop.dtype} "
                         f"({info.min}..{info.max})")


def read_ply_elements(path) -> dict:
    """All elements of a PLY file: ``{element: {property: array or list of arrays}}``.

    Scalar properties are 1-D arrays of their declared type (ascii values of integer types are
    cast); list properties are an ``(N, m)`` int64 array when every list has the same length
    ``m`` (binary files), otherwise a list of 1-D arrays.
    """
    path = os.fspath(path)
    limits.check_regular_file(path, limits.MAX_BYTES["ply"], "file not found")
    try:
        with open(path, "rb") as fh:
            fmt, elements, header_lines = _parse_header(path, fh)
            if fmt == "ascii":
                return _read_ascii(path, fh, elements, header_lines)
            return _read_binary(path, fh, elements, _FORMATS[fmt])
    except OSError as exc:
        raise InputError(path, None, "file", f"cannot be read ({exc.strerror or exc})") from None


def _vertex_arrays(path, els):
    if "vertex" not in els:
        raise InputError(path, None, "vertex", "no 'vertex' element")
    v = els["vertex"]
    for k in ("x", "y", "z"):
        if k not in v:
            raise InputError(path, None, f"vertex.{k}", "missing coordinate property")
        if isinstance(v[k], list):
            raise InputError(path, None, f"vertex.{k}", "coordinate must be a scalar property, not a list")
    for k in v:
        if isinstance(v[k], list) or np.asarray(v[k]).ndim != 1:
            if k in _VERTEX_SCALARS:
                raise InputError(path, None, f"vertex.{k}", "must be a scalar property, not a list")
    xyz = np.column_stack([np.asarray(v[k], np.float64) for k in ("x", "y", "z")])
    if not np.all(np.isfinite(xyz)):
        bad = int(np.nonzero(~np.all(np.isfinite(xyz), axis=1))[0][0])
        raise InputError(path, None, f"vertex[{bad}]", "non-finite coordinate")
    if xyz.size and np.abs(xyz).max() > limits.MAX_COORDINATE:
        bad = int(np.nonzero(np.abs(xyz).max(axis=1) > limits.MAX_COORDINATE)[0][0])
        raise InputError(path, None, f"vertex[{bad}]", f"coordinate beyond ±{limits.MAX_COORDINATE:g}")
    normals = None
    if all(k in v for k in ("nx", "ny", "nz")):
        normals = np.column_stack([np.asarray(v[k], np.float64) for k in ("nx", "ny", "nz")])
        _finite(path, "vertex.nx", normals)
    rgb = None
    for names in (("red", "green", "blue"), ("r", "g", "b"), ("diffuse_red", "diffuse_green", "diffuse_blue")):
        if all(k in v for k in names):
            cols = [np.asarray(v[k]) for k in names]
            c = np.column_stack(cols).astype(np.float64)
            _finite(path, f"vertex.{names[0]}", c)
            if cols[0].dtype.kind == "f" and c.size and c.max() <= 1.0:
                c = c * 255.0
            rgb = np.clip(np.round(c), 0, 255).astype(np.uint8)
            break
    n_views = None
    if "n_views" in v:
        nv = np.asarray(v["n_views"], np.float64)
        _finite(path, "vertex.n_views", nv)
        if nv.size and not (nv.min() >= 0 and nv.max() <= np.iinfo(np.int32).max):
            raise InputError(path, None, "vertex.n_views", "view counts must lie in 0..2**31-1")
        n_views = np.round(nv).astype(np.int32)
    sigma = np.asarray(v["sigma"], np.float64) if "sigma" in v else None
    if sigma is not None:
        _finite(path, "vertex.sigma", sigma)
    confidence = np.asarray(v["confidence"], np.float64) if "confidence" in v else None
    if confidence is not None:
        _finite(path, "vertex.confidence", confidence)
        if confidence.size and not (confidence.min() >= 0 and confidence.max() <= 1):
            raise InputError(path, None, "vertex.confidence", "confidences must lie in 0..1")
    return xyz, normals, rgb, n_views, sigma, confidence


_VERTEX_SCALARS = ("x", "y", "z", "nx", "ny", "nz", "red", "green", "blue", "r", "g", "b",
                   "diffuse_red", "diffuse_green", "diffuse_blue", "n_views", "sigma", "confidence")


def _finite(path, field, a) -> None:
    """Raise naming the first record whose values are not finite."""
    ok = np.isfinite(a)
    if not ok.all():
        bad = int(np.nonzero(~ok.reshape(len(a), -1).all(axis=1))[0][0])
        raise InputError(path, None, f"{field}[{bad}]", "non-finite value")


def read_ply(path) -> PointCloud:
    """Read the ``vertex`` element of a PLY file as a :class:`PointCloud` (faces are ignored)."""
    path = os.fspath(path)
    xyz, normals, rgb, n_views, sigma, confidence = _vertex_arrays(path, read_ply_elements(path))
    return PointCloud(xyz, rgb, normals, n_views, sigma, confidence)


def _check_indices(path, key, idx, V) -> None:
    """Face index array ``(F, m)``: integers in ``0..V-1`` (checked before any integer cast)."""
    bad = ~((idx == np.round(idx)) & (idx >= 0) & (idx < V)) if idx.dtype.kind == "f" else (idx < 0) | (idx >= V)
    if bad.any():
        i = int(np.nonzero(bad.any(axis=1))[0][0])
        raise InputError(path, None, f"face[{i}].{key}", f"vertex index out of range 0..{V - 1} (or not an integer)")


def read_mesh_ply(path) -> PlyMesh:
    """Read a triangle mesh (polygons are fan-triangulated); raises if there is no face element."""
    path = os.fspath(path)
    els = read_ply_elements(path)
    xyz, normals, rgb = _vertex_arrays(path, els)[:3]
    if "face" not in els:
        raise InputError(path, None, "face", "no 'face' element (a point cloud, not a mesh)")
    fe = els["face"]
    key = "vertex_indices" if "vertex_indices" in fe else ("vertex_index" if "vertex_index" in fe else None)
    if key is None:
        raise InputError(path, None, "face.vertex_indices", "missing face index list")
    lists = fe[key]
    V = len(xyz)
    if isinstance(lists, np.ndarray) and lists.ndim == 2:
        if lists.shape[1] < 3 and len(lists):
            raise InputError(path, None, f"face.{key}", f"faces with {lists.shape[1]} corners")
        idx = lists
        _check_indices(path, key, idx, V)
        faces = np.concatenate([idx[:, [0, k, k + 1]] for k in range(1, idx.shape[1] - 1)]) if len(idx) else \
            np.zeros((0, 3), np.int64)
    else:
        tris = []
        for i, poly in enumerate(lists):
            poly = np.asarray(poly)
            if len(poly) < 3:
                raise InputError(path, None, f"face[{i}].{key}", f"face with {len(poly)} corners")
            if np.any(poly != np.round(poly)):
                raise InputError(path, None, f"face[{i}].{key}", "non-integer vertex index")
            if np.any((poly < 0) | (poly >= V)):
                raise InputError(path, None, f"face[{i}].{key}", f"vertex index out of range 0..{V - 1}")
            for k in range(1, len(poly) - 1):
                tris.append((poly[0], poly[k], poly[k + 1]))
        faces = np.array(tris, dtype=np.int64).reshape(-1, 3)
    faces = faces.astype(np.int64)
    if faces.size and (faces.min() < 0 or faces.max() >= len(xyz)):
        bad = int(np.nonzero((faces < 0).any(1) | (faces >= len(xyz)).any(1))[0][0])
        raise InputError(path, None, f"face[{bad}].{key}", f"vertex index out of range 0..{len(xyz) - 1}")
    return PlyMesh(xyz, faces, rgb, normals)


# ----------------------------------------------------------------------------- writing
def _header(fmt, comments, elements):
    lines = ["ply", f"format {fmt} 1.0"]
    lines += [f"comment {c}" for c in comments]
    for name, count, props in elements:
        lines.append(f"element {name} {count}")
        lines += [f"property {p}" for p in props]
    lines.append("end_header")
    return ("\n".join(lines) + "\n").encode("ascii")


_PLY_NAME = {"f8": "double", "f4": "float", "u1": "uchar", "i4": "int", "u4": "uint", "i1": "char",
             "i2": "short", "u2": "ushort"}


def _vertex_columns(xyz, normals, rgb, n_views, sigma, coord_dtype, confidence=None):
    cd = np.dtype(coord_dtype).str[1:]
    cols = [("x", cd, xyz[:, 0]), ("y", cd, xyz[:, 1]), ("z", cd, xyz[:, 2])]
    if normals is not None:
        cols += [(n, "f4", normals[:, k]) for k, n in enumerate(("nx", "ny", "nz"))]
    if rgb is not None:
        cols += [(n, "u1", rgb[:, k]) for k, n in enumerate(("red", "green", "blue"))]
    if n_views is not None:
        cols.append(("n_views", "f4", n_views))   # float: COLMAP's reader accepts only float/double/uchar
    if sigma is not None:
        cols.append(("sigma", "f4", sigma))
    if confidence is not None:
        cols.append(("confidence", "f4", confidence))
    return cols


def _encode(cols, n, binary, faces=None):
    """Body bytes of a vertex element (+ optional triangle faces)."""
    if binary:
        dt = np.dtype([(name, "<" + t) for name, t, _ in cols])
        arr = np.empty(n, dt)
        for name, _, v in cols:
            arr[name] = v
        body = arr.tobytes()
        if faces is not None and len(faces):
            fdt = np.dtype([("n", "u1"), ("i", "<i4", (3,))])
            fa = np.empty(len(faces), fdt)
            fa["n"] = 3
            fa["i"] = faces
            body += fa.tobytes()
        return body
    parts = []
    fmts = []
    for _, t, v in cols:
        parts.append(np.asarray(v))
        fmts.append("%.17g" if t == "f8" else ("%.9g" if t == "f4" else "%d"))
    lines = []
    if n:
        mat = np.column_stack([p.astype(np.float64) for p in parts])
        fmt = " ".join(fmts)
        lines = [fmt % tuple(row) for row in mat]
    if faces is not None:
        lines += ["3 %d %d %d" % tuple(f) for f in np.asarray(faces, np.int64)]
    return ("\n".join(lines) + ("\n" if lines else "")).encode("ascii")


def write_ply(path, cloud: PointCloud, binary: bool = True, coord_dtype="float64", comments=()) -> str:
    """Write a :class:`PointCloud` as PLY (binary little endian by default; atomic).

    Properties: ``x y z`` (``coord_dtype``, double by default), ``nx ny nz`` (float),
    ``red green blue`` (uchar), ``n_views`` (float, exact for counts < 2²⁴: COLMAP's PLY reader
    accepts only float, double and uchar properties), ``sigma`` (float), ``confidence`` (float) — each
    only when present.
    """
    path = os.fspath(path)
    n = len(cloud)
    cols = _vertex_columns(cloud.xyz, cloud.normals, cloud.rgb, cloud.n_views, cloud.sigma, coord_dtype,
                           cloud.confidence)
    head = _header("binary_little_endian" if binary else "ascii",
                   ["written by Photogrammetry Lab (engine.io.ply)", *comments],
                   [("vertex", n, [f"{_PLY_NAME[t]} {name}" for name, t, _ in cols])])
    write_files_atomically({path: head + _encode(cols, n, binary)})
    return path


def write_mesh_ply(path, vertices, faces, colors=None, normals=None, binary: bool = True,
                   coord_dtype="float64", comments=()) -> str:
    """Write a triangle mesh: ``vertices`` (V, 3), ``faces`` (F, 3) int, ``colors`` (V, 3) uint8,
    ``normals`` (V, 3) optional.  Faces as ``property list uchar int vertex_indices``."""
    path = os.fspath(path)
    V = np.asarray(vertices, np.float64).reshape(-1, 3)
    F = np.asarray(faces, np.int64).reshape(-1, 3)
    if F.size and (F.min() < 0 or F.max() >= len(V)):
        raise InputError("<input>", None, "faces", f"vertex index out of range 0..{len(V) - 1}")
    C = None if colors is None else np.asarray(colors).reshape(len(V), -1)[:, :3].astype(np.uint8)
    N = None if normals is None else np.asarray(normals, np.float64).reshape(len(V), 3)
    cols = _vertex_columns(V, N, C, None, None, coord_dtype)
    head = _header("binary_little_endian" if binary else "ascii",
                   ["written by Photogrammetry Lab (engine.io.ply)", *comments],
                   [("vertex", len(V), [f"{_PLY_NAME[t]} {name}" for name, t, _ in cols]),
                    ("face", len(F), ["list uchar int vertex_indices"])])
    write_files_atomically({path: head + _encode(cols, len(V), binary, F)})
    return path


# ----------------------------------------------------------------------------- ASCII rewriting
def offset_ply_ascii(text: str, origin, source: str = "<ply>") -> str:
    """Add ``origin (3,)`` to ``x, y, z`` of the vertex element of an ASCII PLY (float64 text).

    The header is checked by the reader's parser (malformed headers raise the same
    :class:`InputError`); the three coordinate properties become ``double``, their values are
    written with 6 decimals; every other line (comments, other properties, other elements
    before or after the vertices) is kept.  Line endings become ``\\n``.

    Parameters
    ----------
    text : str
        Content of an ``ascii 1.0`` PLY file.
    origin : (3,)
        Added to every vertex (e.g. the Blender scene origin: world = scene + origin).
    source : str
        File name for error messages.
    """
    import io

    from .sidecar import finite_origin
    o = finite_origin(origin)
    try:
        raw = text.encode("utf-8", "surrogateescape")
    except UnicodeEncodeError:
        raise InputError(source, None, "text", "not encodable text") from None
    fmt, elements, n_header = _parse_header(source, io.BytesIO(raw))
    if fmt != "ascii":
        raise InputError(source, 2, "format", f"'{fmt}': only ASCII PLY text can be offset")
    lines = [ln[:-1] if ln.endswith("\r") else ln for ln in text.split("\n")]
    if lines and lines[-1] == "":
        lines.pop()
    vertex = next((el for el in elements if el.name == "vertex"), None)
    if vertex is None:
        raise InputError(source, None, "vertex", "no vertex element in the header")
    names = [p.name for p in vertex.props]
    for axis in ("x", "y", "z"):
        if names.count(axis) != 1:
            raise InputError(source, vertex.line, axis, f"the vertex element declares '{axis}' "
                             f"{names.count(axis)} times (expected once)")
    if any(p.is_list for p in vertex.props):
        raise InputError(source, vertex.line, "vertex", "list properties in the vertex element are not supported")
    cols = [names.index(a) for a in ("x", "y", "z")]
    for p in vertex.props:
        if p.name in ("x", "y", "z"):
            lines[p.line - 1] = f"property double {p.name}"
    # records: one non-blank line each (as the reader), elements in header order
    skip = sum(el.count for el in elements[:elements.index(vertex)])
    k, seen = n_header, 0
    while seen < skip + vertex.count:
        if k >= len(lines):
            done = max(0, seen - skip)
            raise InputError(source, k + 1, "vertex", f"file ends after {done} of {vertex.count} vertex records")
        if lines[k].strip():
            if seen >= skip:
                vals = lines[k].split()
                if len(vals) != len(names):
                    raise InputError(source, k + 1, "vertex", f"expected {len(names)} values, found {len(vals)}")
                for axis, col in enumerate(cols):
                    try:
                        v = float(vals[col]) + o[axis]
                    except ValueError:
                        raise InputError(source, k + 1, names[col], f"'{vals[col][:40]}' is not a number") from None
                    if not np.isfinite(v):
                        raise InputError(source, k + 1, names[col], f"'{vals[col][:40]}' is not finite")
                    vals[col] = f"{v:.6f}"
                lines[k] = " ".join(vals)
            seen += 1
        k += 1
    return "\n".join(lines) + "\n"
