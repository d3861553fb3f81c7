"""Control-point files and merging image measurements into a project.

Two formats of control points are read (the format is recognised from the content, not the
file name):

* an ODM / OpenSfM ``gcp_list.txt`` (:func:`engine.io.odm.read_gcp_list`): a projection line,
  then ``geo_x geo_y geo_z im_x im_y image_name [gcp_name]`` rows — coordinates *and* image
  measurements;
* a point list ``id,X,Y,Z[,sigma]`` (:func:`engine.io.project_csv.read_point_list`).

:func:`read_control_file` returns the points in a metric object frame: the project's frame
when one is given (e.g. the local ENU frame of photos with GPS), else WGS84 is converted to
UTM.  :func:`merge_measurements` adds image measurements to a project with an explicit policy
for a measurement of an (image, point) pair that already exists, and says what it did; the
image measurements of a gcp list are :func:`engine.io.odm.gcp_observations`.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from ..errors import InputError
from . import limits

__all__ = ["ControlFile", "MergePolicy", "MergeReport", "is_gcp_list", "read_control_file",
           "merge_measurements"]


class MergePolicy(StrEnum):
    """What happens to a measurement of an (image, point) pair the project already has."""

    REPLACE = "replace"  #: the new measurement replaces the old one
    KEEP = "keep"        #: the old measurement is kept, the new one dropped


@dataclass
class ControlFile:
    """Control points read from one file.

    Attributes
    ----------
    path : str
        The file read.
    kind : str
        ``"gcp_list"`` (ODM/OpenSfM) or ``"point_list"`` (``id,X,Y,Z[,sigma]``).
    ids : list of str
        Point ids, in file order.
    XYZ : (N, 3) float64
        Coordinates in the metric object frame [m].
    sigma : (N, 3) float64 or None
        σ of the coordinates [m] (a one-value σ column or ``sigma_m`` on all axes); None = fixed.
    gcp_list : engine.io.odm.GcpList or None
        The parsed gcp list (with its image measurements) for ``kind == "gcp_list"``.
    """

    path: str
    kind: str
    ids: list
    XYZ: np.ndarray
    sigma: np.ndarray | None
    gcp_list: object = None


@dataclass
class MergeReport:
    """What :func:`merge_measurements` did (counts of (image, point) measurements)."""

    added: int = 0      #: pairs the project did not have
    replaced: int = 0   #: existing pairs replaced (policy replace)
    kept: int = 0       #: existing pairs kept, the new measurement dropped (policy keep)
    new_points: list = field(default_factory=list)  #: point ids added as unknown tie points

    def summary(self) -> str:
        """One line for a report area: ``"3 added, 1 replaced"``."""
        parts = [f"{self.added} added"]
        if self.replaced:
            parts.append(f"{self.replaced} replaced")
        if self.kept:
            parts.append(f"{self.kept} already measured (kept)")
        return ", ".join(parts)


#: bytes read to tell a gcp list from a point list
_SNIFF_BYTES = 1 << 16


def is_gcp_list(path) -> bool:
    """True when ``path`` looks like an ODM gcp list: a projection line without commas (UTM,
    EPSG, +proj, WGS84 — or any text when the next line has ≥ 6 whitespace-separated fields)."""
    from .odm import parse_projection

    try:  # a FIFO or device is not opened (it would block); the reader then reports it
        limits.check_regular_file(path, limits.MAX_BYTES["csv"])
        with open(path, "rb") as fh:
            head = fh.read(_SNIFF_BYTES).decode("utf-8-sig", errors="replace")
    except (OSError, InputError):
        return False
    lines = []
    for raw in head.splitlines():
        s = raw.strip()
        if s and not s.startswith("#"):
            lines.append(s)
        if len(lines) == 2:
            break
    if not lines or "," in lines[0]:
        return False
    try:
        crs = parse_projection(lines[0], path, 1)
    except InputError:
        return True  # a broken projection line: let the gcp reader report it
    if crs["type"] != "other":
        return True
    return len(lines) > 1 and "," not in lines[1] and len(lines[1].split()) >= 6


def read_control_file(path, sigma_m: float | None = None, frame: dict | None = None) -> ControlFile:
    """Control points of ``path`` (gcp list or point list, recognised from the content).

    Parameters
    ----------
    path : str
        The file.
    sigma_m : float or None
        σ [m] on all three axes when the file gives none (0 / None = fixed control).
    frame : dict or None
        The project's object frame (``{"type": "enu"|"utm", …}``, as written by
        :func:`engine.io.exif.images_from_exif`): GCPs of a gcp list are converted into it;
        without one, WGS84 GCPs are converted to UTM.

    Raises
    ------
    InputError
        ``file:line: field: problem`` for anything malformed.
    """
    path = os.fspath(path)
    if is_gcp_list(path):
        from .odm import convert_to_frame, metric_gcps, read_gcp_list

        gl = read_gcp_list(path)
        if frame and frame.get("type") in ("enu", "utm") and gl.gcps:
            ids = list(gl.gcps)
            raw = np.array([gl.gcps[k] for k in ids], float).reshape(-1, 3)
            xyz = convert_to_frame(raw, gl.crs, frame, path, gl.gcp_lines[ids[0]])
        else:
            gcps, _ = metric_gcps(gl)
            ids = list(gcps)
            xyz = np.array([gcps[k] for k in ids], float).reshape(-1, 3)
        sig, kind = None, "gcp_list"
    else:
        from .project_csv import read_point_list

        ids, xyz, s = read_point_list(path, 3)
        sig = None if s is None else np.repeat(np.asarray(s, float)[:, None], 3, axis=1)
        gl, kind = None, "point_list"
    if sigma_m:
        limits.check_sigma(path, None, "sigma_m", float(sigma_m), "m")
    if sig is None and sigma_m:
        sig = np.full((len(ids), 3), float(sigma_m))
    return ControlFile(path, kind, list(ids), np.asarray(xyz, float).reshape(-1, 3), sig, gl)


def merge_measurements(project, observations, policy: MergePolicy | str = MergePolicy.REPLACE) -> MergeReport:
    """Add ``observations`` to ``project`` (in place); points not in the project become tie points.

    Parameters
    ----------
    project : engine.project.Project
    observations : iterable of engine.project.Observation
        Within the iterable, a later measurement of the same (image, point) pair wins.
    policy : MergePolicy or str
        For a pair the project already has: ``"replace"`` it or ``"keep"`` the old one.

    Returns
    -------
    MergeReport
        Counts of added / replaced / kept measurements and the new point ids.
    """
    from ..project import ObjectPoint

    try:
        policy = MergePolicy(policy)
    except ValueError:
        raise InputError("<options>", None, "policy",
                         f"{policy!r}: expected one of {', '.join(m.value for m in MergePolicy)}") from None
    new = {}
    for o in observations:
        new[(o.image, o.point)] = o
    existing = {(o.image, o.point) for o in project.observations}
    rep = MergeReport()
    clash = existing & set(new)
    if policy is MergePolicy.REPLACE:
        project.observations = [o for o in project.observations if (o.image, o.point) not in clash]
        rep.replaced = len(clash)
        add = list(new.values())
    else:
        rep.kept = len(clash)
        add = [o for k, o in new.items() if k not in clash]
    rep.added = len(new) - len(clash)
    project.observations.extend(add)
    for o in add:
        if o.point not in project.points:
            project.points[o.point] = ObjectPoint(o.point)
            rep.new_points.append(o.point)
    return rep
