"""Small helpers the benchmark scripts share (imported as a sibling module: ``import _common``)."""
from __future__ import annotations

import pathlib
import resource


def proc_status_mb(key: str) -> float:
    """A memory figure of this process from /proc/self/status (Linux), in MB.

    ``key`` is ``"VmRSS"`` (current resident set) or ``"VmHWM"`` (its high-water mark).  Where
    /proc is not readable the process's peak RSS from ``getrusage`` is returned instead.
    """
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return peak_rss_mb()


def peak_rss_mb() -> float:
    """Peak resident set size of this process (MB; getrusage reports KiB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def sceaux_images(data: str) -> pathlib.Path | None:
    """The Sceaux castle photo folder below the data folder, or None (printed) when absent."""
    images = pathlib.Path(data) / "sceaux_castle" / "images"
    if not images.is_dir():
        print(f"no data: {images}")
        return None
    return images
