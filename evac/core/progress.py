"""Progress bars: drawn on stderr only when someone watches.

Every long job (map build, localize, simulate, synth, benchmarks) takes its bars from
:func:`progress_bar`, so they follow one rule: no bar when the caller asks for none (``--quiet``,
``progress=False``), when stderr is not a terminal (logs, pipes, CI), or when ``TQDM_DISABLE`` is set
to anything but ``0``/``false``/``no``.
"""

from __future__ import annotations

import os
from collections.abc import Iterable

from tqdm import tqdm


def bars_disabled_by_environment() -> bool:
    """Whether ``TQDM_DISABLE`` asks for no bars."""
    value = os.environ.get("TQDM_DISABLE", "").strip().lower()
    return value not in ("", "0", "false", "no")


def progress_bar(iterable: Iterable | None = None, *, show: bool = True, **kwargs) -> tqdm:
    """A tqdm bar on stderr, shown only if ``show`` and stderr is a terminal and ``TQDM_DISABLE`` is unset.

    Arguments:
        iterable: what to iterate over (or None with ``total=`` and ``update()``).
        show: False hides the bar whatever the terminal (``--quiet``).
        kwargs: passed to :class:`tqdm.tqdm` (``desc``, ``total``, ``unit``, ``leave``...).
    """
    disable = True if not show or bars_disabled_by_environment() else None  # None: tqdm checks for a tty
    return tqdm(iterable, disable=disable, **kwargs)
