"""Small helpers the benchmark scripts share (imported as a sibling module: ``import _common``).

Memory and time of a stage: :class:`engine.progress.StageMeter`, ``engine.progress.rss_mb`` and
``engine.progress.peak_rss_mb`` (the engine's own helpers, also behind the stages' JSON)."""
from __future__ import annotations

import pathlib


def sceaux_images(data: str) -> pathlib.Path | None:
    """The Sceaux castle photo folder below the data folder, or None (printed) when absent."""
    images = pathlib.Path(data) / "sceaux_castle" / "images"
    if not images.is_dir():
        print(f"no data: {images}")
        return None
    return images
