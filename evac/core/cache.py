"""Where generated data (rendered footage, built maps) is kept between runs."""

from __future__ import annotations

import os
from pathlib import Path


def cache_root() -> Path:
    """The cache folder: ``$EVAC_CACHE``, else ``$XDG_CACHE_HOME/evac``, else ``~/.cache/evac``."""
    if os.environ.get("EVAC_CACHE"):
        return Path(os.environ["EVAC_CACHE"])
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "evac"


def cache_dir(*parts: str) -> Path:
    """A sub-folder of the cache, created on first use."""
    path = cache_root().joinpath(*parts)
    path.mkdir(parents=True, exist_ok=True)
    return path
