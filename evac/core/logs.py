"""Native libraries' stderr (pycolmap's glog lines, ...) routed through :mod:`logging`.

C++ libraries write straight to file descriptor 2, past Python's ``sys.stderr``: their lines would
interleave with the command's own output and escape the log configuration. Inside
:func:`native_stderr_to_logging` the descriptor points at a temporary file; at the end of the block
each captured line is logged with the level glog wrote in its first letter.
"""

from __future__ import annotations

import logging
import os
import re
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager

GLOG_LEVELS = {"I": logging.INFO, "W": logging.WARNING, "E": logging.ERROR, "F": logging.CRITICAL}
"""glog severity letter -> logging level."""
GLOG_LINE = re.compile(r"^([IWEF])\d{4}")
"""A glog line starts with its severity letter and the date, e.g. ``W1217 11:40:00.123 ...``."""


def level_of(line: str) -> int:
    """The logging level of one captured line (glog's severity; INFO for anything else)."""
    match = GLOG_LINE.match(line)
    return GLOG_LEVELS[match.group(1)] if match else logging.INFO


@contextmanager
def native_stderr_to_logging(logger: logging.Logger) -> Iterator[None]:
    """Capture file descriptor 2 inside the block and log its lines on ``logger`` afterwards.

    Not for blocks that run while other threads print (their stderr is captured as well).
    """
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as capture:
        os.dup2(capture.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            capture.seek(0)
            for line in capture.read().decode(errors="replace").splitlines():
                if line.strip():
                    logger.log(level_of(line), "%s", line.rstrip())
