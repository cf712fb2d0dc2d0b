"""Native stderr (glog lines of pycolmap) goes through logging, not onto the terminal."""

from __future__ import annotations

import logging
import os

from evac.core.logs import native_stderr_to_logging
from evac.mapping.triangulation import PYCOLMAP_LOG, quiet_pycolmap


def test_native_stderr_lines_are_logged_with_their_glog_level(caplog, capfd):
    with caplog.at_level(logging.INFO, logger="evac.test"):
        with native_stderr_to_logging(logging.getLogger("evac.test")):
            os.write(2, b"W1217 11:40:00.123456 42 reconstruction.cc:10] few points\n"
                        b"E1217 11:40:00.200000 42 mapper.cc:20] no model\nplain line\n")
    assert capfd.readouterr().err == ""
    assert [(r.levelno, r.getMessage().split("] ")[-1]) for r in caplog.records] == [
        (logging.WARNING, "few points"), (logging.ERROR, "no model"), (logging.INFO, "plain line")]
    os.write(2, b"after\n")  # the descriptor is back
    assert capfd.readouterr().err == "after\n"


def test_quiet_pycolmap_routes_to_its_logger(caplog, capfd):
    with caplog.at_level(logging.WARNING, logger=PYCOLMAP_LOG.name), quiet_pycolmap():
        os.write(2, b"E1217 11:40:00.200000 42 bundle_adjustment.cc:1] diverged\n")
    assert capfd.readouterr().err == "" and caplog.records[0].name == PYCOLMAP_LOG.name
