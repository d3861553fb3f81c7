"""Progress and cancellation: the one protocol of every long operation.

A *progress callback* is any callable ``progress(fraction, message)`` with ``fraction`` in
[0, 1] (of the whole operation) and a short human-readable ``message``.  It returns ``False``
to ask the operation to stop; any other return value (``True``, ``None``) lets it go on.  The
operation then raises :class:`engine.errors.Cancelled` at its next report, before writing
anything.

:class:`StageMeter` measures what a stage cost: wall time, CPU time and peak resident memory
(``{"seconds", "cpu_seconds", "peak_rss_mb", "peak_is_stage_peak", "peak_source"}``), written
into the JSON of the surface stages.

Engine functions take ``progress=None`` (no reporting) and report through :func:`report`;
a chain of stages hands each stage a :func:`scaled` view of its own callback so that the
fractions of the whole chain stay monotone.  Front ends build callbacks: the command line a
:class:`Printer` (stderr lines), the add-on a job whose ``progress`` method records the state
for the UI and returns ``False`` once the user pressed Esc.
"""
from __future__ import annotations

import math
import sys
import time
from typing import Callable, Optional

from .errors import Cancelled

__all__ = ["ProgressCallback", "report", "scaled", "Printer", "Cancelled", "StageMeter", "rss_mb", "peak_rss_mb"]

#: the protocol: ``progress(fraction, message) -> bool | None`` (False = stop)
ProgressCallback = Callable[[float, str], Optional[bool]]


def report(progress: ProgressCallback | None, fraction: float, message: str) -> None:
    """Report ``fraction`` / ``message`` to ``progress``; raise ``Cancelled`` if it returns False.

    Parameters
    ----------
    progress : callable or None
        The callback (None: nothing is reported and nothing can cancel).
    fraction : float
        Fraction of the whole operation done, clipped to [0, 1].
    message : str
        What is being done now; also the text of the ``Cancelled`` error.
    """
    if progress is None:
        return
    f = min(max(float(fraction), 0.0), 1.0) if fraction == fraction else 0.0
    if progress(f, message) is False:
        raise Cancelled(f"cancelled: {message}")


def scaled(progress: ProgressCallback | None, lo: float, hi: float,
           prefix: str = "") -> ProgressCallback | None:
    """The callback of a stage that covers ``[lo, hi]`` of ``progress``'s range (None stays None).

    The stage reports its own fractions in [0, 1]; they reach ``progress`` as
    ``lo + fraction·(hi − lo)``, with ``prefix`` put before the message.  The stage's return
    value is ``progress``'s, so cancelling works through any depth of stages.
    """
    if progress is None:
        return None
    lo, hi = float(lo), float(hi)

    def stage(fraction, message):
        f = min(max(float(fraction), 0.0), 1.0) if fraction == fraction else 0.0
        return progress(lo + f * (hi - lo), f"{prefix}{message}")

    return stage


class Printer:
    """A command-line progress callback: ``[ 42.0 %] message`` lines on a stream.

    Parameters
    ----------
    tag : str
        Written before every line (e.g. the command name); empty for none.
    stream : file-like, optional
        Where the lines go (default ``sys.stderr``).
    interval_s : float
        Lines closer in time than this are skipped, except the first, the last (fraction 1) and
        any whose message starts a new stage (0 s prints every report).
    """

    def __init__(self, tag: str = "", stream=None, interval_s: float = 0.0):
        self.tag = f"[{tag}] " if tag else ""
        self.stream = stream
        self.interval_s = float(interval_s)
        self._last = None

    def __call__(self, fraction, message):
        now = time.monotonic()
        if (self._last is None or fraction >= 1.0 or self.interval_s <= 0.0
                or now - self._last >= self.interval_s):
            self._last = now
            print(f"{self.tag}[{100.0 * float(fraction):5.1f} %] {message}", file=self.stream or sys.stderr,
                  flush=True)
        return True


# ============================================================================ stage resources
def _status_mb(key: str) -> float | None:
    """``VmRSS`` / ``VmHWM`` of /proc/self/status [MB], None where /proc is not readable."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return None


def _maxrss_mb() -> float:
    """The process's peak resident set from ``getrusage`` [MB] (KiB on Linux, bytes on macOS)."""
    import resource
    m = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return m / 2 ** 20 if sys.platform == "darwin" else m / 1024.0


def rss_mb() -> float:
    """Current resident set size of this process [MB] (``VmRSS``; NaN where /proc is absent)."""
    v = _status_mb("VmRSS")
    return math.nan if v is None else v


def peak_rss_mb() -> float:
    """Peak resident set size of this process [MB]: ``VmHWM`` (since the last reset by a
    :class:`StageMeter`), else ``getrusage``'s ``ru_maxrss`` (since the start)."""
    v = _status_mb("VmHWM")
    return _maxrss_mb() if v is None else v


def _reset_peak() -> bool:
    """Reset the kernel's high-water mark VmHWM to the current RSS (``5`` into
    /proc/self/clear_refs, Linux ≥ 4.0); False where that is not possible."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


#: the meters now running, outermost first (a reset by an inner one is carried to the outer ones)
_ACTIVE: list = []


class StageMeter:
    """Wall time, CPU time and peak resident memory of a stage: ``with StageMeter() as m: ...``,
    then :meth:`to_dict` (or ``StageMeter(usage)``: the dict ``usage`` is filled at the end).

    Peak memory: on Linux the high-water mark ``VmHWM`` of /proc/self/status is reset at the
    start (``/proc/self/clear_refs``) and read at the end, so it is the stage's own peak
    (``peak_source = "VmHWM reset"``, ``peak_is_stage_peak`` True).  Where the reset is refused
    the process peak (``"VmHWM"``, or ``"ru_maxrss"`` without /proc) is reported and
    ``peak_is_stage_peak`` is True only if that peak grew during the stage (then it was reached
    in the stage).  Nested meters stay right: an inner reset is carried to the outer meters.
    CPU time is ``time.process_time`` (user + system of every thread of the process).  One
    thread of control (the stages' caller) is assumed.

    Parameters
    ----------
    usage : dict, optional
        Filled with :meth:`to_dict` when the ``with`` block ends (also on an error).
    """

    def __init__(self, usage: dict | None = None):
        self.usage = usage
        self.seconds = self.cpu_seconds = self.peak_rss_mb = math.nan
        self.peak_is_stage_peak = False
        self.peak_source = ""

    def __enter__(self) -> "StageMeter":
        before = _status_mb("VmHWM")
        for m in _ACTIVE:  # the outer meters keep the peak an inner reset would lose
            if before is not None:
                m._seen = max(m._seen, before)
        self._reset = before is not None and _reset_peak()
        self._start_peak = before if before is not None else _maxrss_mb()
        self._seen = 0.0
        _ACTIVE.append(self)
        self._t0, self._c0 = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc) -> bool:
        self.seconds = time.perf_counter() - self._t0
        self.cpu_seconds = time.process_time() - self._c0
        hwm = _status_mb("VmHWM")
        if hwm is None:
            peak, self.peak_source = _maxrss_mb(), "ru_maxrss"
        else:
            peak, self.peak_source = max(hwm, self._seen), ("VmHWM reset" if self._reset else "VmHWM")
        self.peak_rss_mb = peak
        self.peak_is_stage_peak = bool(self._reset or peak > self._start_peak)
        if self in _ACTIVE:
            _ACTIVE.remove(self)
        for m in _ACTIVE:
            m._seen = max(m._seen, peak)
        if self.usage is not None:
            self.usage.update(self.to_dict())
        return False

    def to_dict(self) -> dict:
        """``{"seconds", "cpu_seconds", "peak_rss_mb", "peak_is_stage_peak", "peak_source"}``
        (s, s, MB = 2²⁰ bytes, bool, str)."""
        return {"seconds": float(self.seconds), "cpu_seconds": float(self.cpu_seconds),
                "peak_rss_mb": float(self.peak_rss_mb), "peak_is_stage_peak": bool(self.peak_is_stage_peak),
                "peak_source": self.peak_source}
