"""Safe file names from ids, and output paths that stay inside their folder (docs/data_safety.md).

Every writer that builds a file name from an id (an image id, a point id, a model name) calls
:func:`safe_name` (one id) or :func:`safe_names` (a set of ids, collisions checked), and every
output path is checked by :func:`inside` / :func:`output_path` against its output folder, so an
id such as ``../../x``, ``/abs/x`` or ``C:\\x`` can never make a command write outside ``--out``.

The escaping is reversible (:func:`id_from_name`):

* ASCII letters, digits, ``-``, ``_`` and ``.`` stay as they are, except a leading ``.`` (hidden
  files, ``.`` and ``..``) and a trailing ``.`` (dropped by Windows);
* every other character (``/ \\ : * ? " < > |``, ``%``, spaces, control and non-ASCII
  characters) becomes ``%XX`` per UTF-8 byte (upper-case hex), as in a URL;
* a reserved Windows device name (``CON``, ``PRN``, ``AUX``, ``NUL``, ``COM1``-``COM9``,
  ``LPT1``-``LPT9``, also with an extension: ``nul.txt``) gets its first letter escaped;
* a name longer than :data:`MAX_NAME_CHARS` is cut and ends in ``~`` + 16 hex digits of the
  SHA-256 of the id (then not reversible, still unique in practice).

Two ids whose names are equal ignoring case (``IMG_1`` and ``img_1``) would overwrite each other
on Windows and macOS: :func:`safe_names` raises an :class:`~engine.errors.InputError` for them.
"""
from __future__ import annotations

import hashlib
import os
import re

from ..errors import InputError

__all__ = ["safe_name", "safe_names", "id_from_name", "inside", "output_path", "MAX_NAME_CHARS"]

#: longest escaped id kept whole (file systems allow 255 bytes per name; the writers add suffixes)
MAX_NAME_CHARS = 120

_KEEP = frozenset("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789-_.")
_RESERVED = re.compile(r"^(con|prn|aux|nul|com[0-9]|lpt[0-9]|conin\$|conout\$)(\..*)?$", re.IGNORECASE)


def _escape(ch: str) -> str:
    return "".join(f"%{b:02X}" for b in ch.encode("utf-8"))


def safe_name(identifier, what: str = "id") -> str:
    """The file-name form of one id (module docstring); ``what`` names the id in errors.

    Raises
    ------
    InputError
        ``<names>: <what>: the id is empty``.
    """
    text = str(identifier)
    if text == "":
        raise InputError("<names>", None, what, "an empty id cannot name a file")
    out = [ch if ch in _KEEP else _escape(ch) for ch in text]
    if out[0] == ".":
        out[0] = "%2E"
    if out[-1] == ".":
        out[-1] = "%2E"
    name = "".join(out)
    if _RESERVED.match(name):
        name = _escape(name[0]) + name[1:]
    if len(name) > MAX_NAME_CHARS:
        digest = hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]
        name = name[:MAX_NAME_CHARS - 17].rstrip(".") + "~" + digest
    return name


def id_from_name(name: str) -> str:
    """The id of a name made by :func:`safe_name` (not for a shortened ``~hash`` name)."""
    raw = bytearray()
    i = 0
    while i < len(name):
        if name[i] == "%" and re.fullmatch(r"[0-9A-F]{2}", name[i + 1:i + 3]):
            raw.append(int(name[i + 1:i + 3], 16))
            i += 3
        else:
            raw += name[i].encode("utf-8")
            i += 1
    return raw.decode("utf-8")


def safe_names(identifiers, what: str = "id") -> dict:
    """``{id: safe_name(id)}`` for a set of ids, checked for collisions.

    Raises
    ------
    InputError
        ``<names>: <what>: ids 'a' and 'b' map to the same file name …`` when two names are equal
        ignoring case (case-insensitive file systems), or an id is empty.
    """
    names, seen = {}, {}
    for ident in identifiers:
        key = str(ident)
        if key in names:
            continue
        name = safe_name(key, what)
        folded = name.casefold()
        if folded in seen and seen[folded] != key:
            raise InputError("<names>", None, what, f"ids {seen[folded]!r} and {key!r} map to the same file name "
                                                    f"{name!r} (names are compared ignoring case); rename one")
        seen[folded] = key
        names[key] = name
    return names


def inside(folder, path) -> bool:
    """Whether ``path`` resolves (symbolic links followed) to ``folder`` itself or below it."""
    f = os.path.realpath(os.fspath(folder))
    p = os.path.realpath(os.fspath(path))
    return p == f or p.startswith(f.rstrip(os.sep) + os.sep)


def output_path(folder, *parts, option: str = "--out") -> str:
    """``os.path.join(folder, *parts)``, checked to stay inside ``folder``.

    Raises
    ------
    InputError
        ``<command line>: <option>: … would be written outside …``.
    """
    folder = os.fspath(folder)
    path = os.path.join(folder, *[os.fspath(p) for p in parts])
    if not inside(folder, path) or os.path.realpath(path) == os.path.realpath(folder):
        raise InputError("<command line>", None, option, f"{path!r} would be written outside the output folder "
                                                         f"{folder!r}")
    return path
