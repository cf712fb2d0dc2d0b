"""The server part of `evac demo`, on the path where no map can be had: poses only, frames skipped and said so."""

from __future__ import annotations

import pytest

from evac.harness import samplemap
from evac.core.errors import EvacError
from evac.harness.live import ServerDemoConfig, run_server_demo


@pytest.mark.slow
def test_demo_without_a_map_runs_the_pose_only_part_and_says_why(tmp_path, monkeypatch, capsys):
    def no_map(*args, **kwargs):
        raise EvacError("mapping is not available here")

    monkeypatch.setattr(samplemap, "sample_map", no_map)
    results = run_server_demo(ServerDemoConfig(out=tmp_path, crowd=20, seconds=4.0, headsets=2))
    printed = capsys.readouterr().out
    assert "frames skipped: no sample map (EvacError: mapping is not available here)" in printed
    crowd = next(line for line in printed.splitlines() if "crowd of 20:" in line)
    assert sum(int(part.split(":")[1]) for part in crowd.split(": ", 1)[1].split(", ")) == 20
    assert "crowd poses: 400 replies" in printed
    assert "frames" not in results and results["poses"]["errors_total"] == 0
    assert (tmp_path / "density.png").read_bytes().startswith(b"\x89PNG")
    assert (tmp_path / "dashboard.png").is_file() or "skipped" in results["dashboard"]
