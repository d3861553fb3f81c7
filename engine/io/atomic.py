"""All-or-nothing file writes: every file goes to a temporary file first, then ``os.replace``; a
folder of files (a project) is replaced as one unit by :func:`write_folder_transaction`.

Used by every writer of the engine so that a failure never leaves half-written results.
"""
from __future__ import annotations

import bz2
import gzip
import lzma
import os
import secrets

__all__ = ["write_files_atomically", "write_folder_transaction", "recover_folder", "JOURNAL", "TX_PREFIX", "KILL_ENV"]


def write_files_atomically(files: dict, compress_by_suffix: bool = False) -> list[str]:
    """Write ``{path: str | bytes}``; returns the paths written.

    All temporary files are written (and fsync'ed) before any target is replaced; if one cannot
    be written, nothing is replaced and the temporary files are removed.  With
    ``compress_by_suffix`` a ``.bz2`` / ``.gz`` / ``.xz`` target is compressed.
    """
    temps: dict[str, str] = {}
    try:
        for target, content in files.items():
            target = os.fspath(target)
            data = content.encode("utf-8") if isinstance(content, str) else content
            if compress_by_suffix:
                low = target.lower()
                if low.endswith(".bz2"):
                    data = bz2.compress(data)
                elif low.endswith(".gz"):
                    data = gzip.compress(data)
                elif low.endswith(".xz"):
                    data = lzma.compress(data)
            folder, name = os.path.split(os.path.abspath(target))
            os.makedirs(folder, exist_ok=True)
            tmp = os.path.join(folder, f".{name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
            temps[target] = tmp
            _write_synced(tmp, data)
        written = []
        for target in list(temps):
            os.replace(temps[target], target)
            del temps[target]
            written.append(target)
        return written
    finally:
        for tmp in temps.values():
            try:
                os.remove(tmp)
            except OSError:
                pass


# ================================================================ folder transactions (projects)
#: the journal of an unfinished :func:`write_folder_transaction` (folder-relative renames)
JOURNAL = ".pglab-transaction.json"
#: prefix of the temporary files of a transaction (``.pglab-tx.<pid>.<token>.<name>.tmp``)
TX_PREFIX = ".pglab-tx."
#: test hook: ``PGLAB_TX_KILL_AT=N`` kills the writing process (SIGKILL) at its N-th step
#: (1 = after the first temporary file; the steps are: each temporary file, the journal, each
#: rename, the journal's removal) — the kill-during-write test of tests/test_data_safety.py
KILL_ENV = "PGLAB_TX_KILL_AT"
#: a journal whose writer still runs is left alone for this long [s] (the renames take ms)
_JOURNAL_GRACE_S = 60.0
#: a temporary file of a writer that may still run is stale after this long [s]
_TEMP_STALE_S = 3600.0

_steps = [0]


def _step() -> None:
    """Count one step of a transaction; the test hook :data:`KILL_ENV` kills the process at its step."""
    _steps[0] += 1
    at = os.environ.get(KILL_ENV)
    if at and at.strip().isdigit() and _steps[0] == int(at):
        import signal
        os.kill(os.getpid(), signal.SIGKILL)


def _fsync_dir(folder: str) -> None:
    if os.name == "nt":  # pragma: no cover - directories cannot be opened on Windows
        return
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _write_synced(path: str, data: bytes) -> None:
    """Create ``path`` (it must not exist), write ``data`` and fsync it."""
    with open(path, "xb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())


def _pid_alive(pid: int) -> bool | None:
    """Whether process ``pid`` runs (None: cannot tell, e.g. on Windows)."""
    if os.name == "nt":  # pragma: no cover - os.kill(pid, 0) would terminate it there
        return None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True
    return True


def _age_s(path: str) -> float:
    import time
    try:
        return time.time() - os.path.getmtime(path)
    except OSError:
        return 0.0


def _plain_name(name) -> bool:
    return isinstance(name, str) and name not in ("", ".", "..") and "/" not in name and "\\" not in name \
        and os.sep not in name and not name.startswith(JOURNAL)


def write_folder_transaction(folder, files: dict) -> list[str]:
    """Replace the files ``{name: str | bytes}`` of ``folder`` as one unit (docs/data_safety.md).

    1. Every new file is written (and fsync'ed) as a temporary file
       ``.pglab-tx.<pid>.<token>.<name>.tmp`` in ``folder``; a failure here removes them and leaves
       the folder as it was.
    2. The journal :data:`JOURNAL` listing the renames is written atomically.
    3. The temporary files are renamed onto their targets, then the journal is removed.

    A crash after step 2 is completed by :func:`recover_folder` (which :func:`read_project` and
    the next transaction call): it finishes the renames, so a reader sees exactly the old or
    exactly the new files, never a mix.  Other files of the folder (photos, results) are never
    touched or removed.  ``name`` must be a plain file name (no folder part).

    Returns
    -------
    list of str
        The paths written, in the order of ``files``.
    """
    import json

    folder = os.path.abspath(os.fspath(folder))
    for name in files:
        if not _plain_name(name):
            raise ValueError(f"not a plain file name: {name!r}")
    os.makedirs(folder, exist_ok=True)
    recover_folder(folder)
    token = f"{os.getpid()}.{secrets.token_hex(4)}"
    temps: list[tuple[str, str]] = []
    journal = os.path.join(folder, JOURNAL)
    committed = False
    try:
        for name, content in files.items():
            data = content.encode("utf-8") if isinstance(content, str) else bytes(content)
            tmp = f"{TX_PREFIX}{token}.{name}.tmp"
            temps.append((tmp, name))
            _write_synced(os.path.join(folder, tmp), data)
            _step()
        jtmp = os.path.join(folder, f"{TX_PREFIX}{token}.journal.tmp")
        _write_synced(jtmp, json.dumps({"version": 1, "pid": os.getpid(), "token": token,
                                        "renames": [list(t) for t in temps]}).encode("utf-8"))
        os.replace(jtmp, journal)
        _fsync_dir(folder)
        committed = True
        _step()
        for tmp, name in temps:
            os.replace(os.path.join(folder, tmp), os.path.join(folder, name))
            _step()
        _fsync_dir(folder)
        os.remove(journal)
        _fsync_dir(folder)
        _step()
    except BaseException:
        if committed:  # the journal is complete: finish (roll forward) what can be finished
            try:
                recover_folder(folder, force=True)
            except OSError:
                pass
        else:
            for tmp, _ in temps + [(f"{TX_PREFIX}{token}.journal.tmp", "")]:
                try:
                    os.remove(os.path.join(folder, tmp))
                except OSError:
                    pass
        raise
    return [os.path.join(folder, name) for _, name in temps]


def recover_folder(folder, force: bool = False) -> bool:
    """Complete an interrupted :func:`write_folder_transaction` in ``folder`` and remove stale
    temporary files of that scheme; returns whether a transaction was completed.

    A journal whose writing process still runs (and is younger than a minute) is left alone
    unless ``force``.  Temporary files are removed when their process has ended (or, where that
    cannot be told, after an hour).  Nothing else in the folder is touched.

    Raises
    ------
    OSError
        A rename of the journal failed (the journal stays: the next call retries).
    ValueError
        The journal is not a transaction journal of this scheme (it is left in place).
    """
    import json

    folder = os.fspath(folder)
    journal = os.path.join(folder, JOURNAL)
    done = False
    if os.path.isfile(journal):
        try:
            with open(journal, encoding="utf-8") as fh:
                j = json.load(fh)
            renames = [(str(t), str(n)) for t, n in j["renames"]]
            pid = int(j.get("pid", -1))
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise ValueError(f"{journal}: not a transaction journal ({e})") from None
        if not all(_plain_name(n) and t.startswith(TX_PREFIX) and _plain_name(t) for t, n in renames):
            raise ValueError(f"{journal}: a rename names a file outside the folder")
        busy = pid != os.getpid() and _pid_alive(pid) is not False and _age_s(journal) < _JOURNAL_GRACE_S
        if force or not busy:
            for tmp, name in renames:
                src = os.path.join(folder, tmp)
                if os.path.exists(src):
                    os.replace(src, os.path.join(folder, name))
            _fsync_dir(folder)
            os.remove(journal)
            _fsync_dir(folder)
            done = True
    try:
        entries = os.listdir(folder)
    except OSError:
        return done
    for entry in entries:
        if not (entry.startswith(TX_PREFIX) and entry.endswith(".tmp")):
            continue
        try:
            pid = int(entry[len(TX_PREFIX):].split(".", 1)[0])
        except ValueError:
            pid = -1
        if pid == os.getpid() and not force:
            continue
        alive = _pid_alive(pid) if pid > 0 else False
        path = os.path.join(folder, entry)
        if alive is False or (alive is None and _age_s(path) > _TEMP_STALE_S):
            try:
                os.remove(path)
            except OSError:
                pass
    return done
