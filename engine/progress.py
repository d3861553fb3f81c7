"""Progress and cancellation: the one protocol of every long operation.

A *progress callback* is any callable ``progress(fraction, message)`` with ``fraction`` in
[0, 1] (of the whole operation) and a short human-readable ``message``.  It returns ``False``
to ask the operation to stop; any other return value (``True``, ``None``) lets it go on.  The
operation then raises :class:`engine.errors.Cancelled` at its next report, before writing
anything.

Engine functions take ``progress=None`` (no reporting) and report through :func:`report`;
a chain of stages hands each stage a :func:`scaled` view of its own callback so that the
fractions of the whole chain stay monotone.  Front ends build callbacks: the command line a
:class:`Printer` (stderr lines), the add-on a job whose ``progress`` method records the state
for the UI and returns ``False`` once the user pressed Esc.
"""
from __future__ import annotations

import sys
import time
from typing import Callable, Optional

from .errors import Cancelled

__all__ = ["ProgressCallback", "report", "scaled", "Printer", "Cancelled"]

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
