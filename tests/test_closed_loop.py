"""The closed loop: a simulated crowd as WebSocket pose clients of a real server over loopback."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evac.cli import main
from evac.server.config import ServerConfig
from evac.server.launch import BackgroundServer, build_service
from server_oracle import keys_path


@pytest.mark.slow
def test_a_small_crowd_walks_the_served_routes_and_gets_out(small_yaml, tmp_path, capsys):
    keys = keys_path()
    with BackgroundServer(build_service(ServerConfig(floorplan=small_yaml, keys_file=keys))) as url:
        assert main(["simulate", "--floorplan", str(small_yaml), "--server", url, "--strategy", "best",
                     "--trials", "1", "--agents", "20", "--out", str(tmp_path), "--json", "--keys", str(keys)]) == 0
        assert main(["simulate", "--floorplan", str(small_yaml), "--server", url, "--strategy", "paper",
                     "--trials", "1", "--agents", "20", "--out", str(tmp_path), "--keys", str(keys)]) == 2
    assert "serves 'reserve-paths', not 'paper'" in capsys.readouterr().err
    result = json.loads((tmp_path / "closed_loop.json").read_text())
    assert result["not_evacuated"] == 0 and result["agents"] == 20
    assert result["route_changes"]["median"] == 0 and result["route_changes"]["p95"] <= 2
    assert abs(result["difference_pct"]) <= 25  # a few people: real-time pacing and round trips dominate
    assert np.isfinite(result["served_egress_s"]) and 0 <= result["behind_real_time_s"] < 5

