"""`evac replay` against a server on loopback: counts, latency, localized fraction, route changes."""

from __future__ import annotations

import json

import pytest

from evac.cli import main
from evac.server.config import ServerConfig
from evac.harness.crowd import pose_walks
from evac.server.launch import BackgroundServer, build_service, free_port
from evac.harness.replay import ReplayConfig, replay
from server_oracle import TEST_KEYS, keys_path, oracle_server


@pytest.fixture(scope="module")
def walks(small_yaml):
    return pose_walks(small_yaml, count=3, seed=5)


@pytest.fixture(scope="module")
def pose_server(small_yaml):
    with BackgroundServer(build_service(ServerConfig(floorplan=small_yaml, keys_file=keys_path()))) as url:
        yield url


@pytest.mark.parametrize("transport, clients", [("ws", 30), ("http", 5)])
def test_pose_replay_is_answered_in_full(pose_server, walks, transport, clients):
    config = ReplayConfig(server=pose_server, footage=walks, clients=clients, rate_hz=5, mode="poses",
                          transport=transport, seconds=2.0, enrolment_key=TEST_KEYS.enrolment)
    report = replay(config)
    assert report["sent"] == clients * 10
    assert report["replies"] == report["sent"] and report["unanswered"] == 0
    assert report["errors_total"] == 0 and report["throttled"] == 0
    assert report["localized_fraction"] == 1.0  # pose replies always carry the pose
    assert 0 < report["latency_ms"]["p50"] <= report["latency_ms"]["p95"] <= report["latency_ms"]["p99"]
    assert 0 < report["throughput_per_s"] <= clients * 5 * 1.1  # replies per second, at most the offered rate
    assert report["route_changes_per_client"]["max"] >= 0 and report["server_rss_mb"]["end"] > 0
    cpu = report["cpu_ms_per_message"]  # this test's server runs in the replay's own process
    assert 0 < cpu["replay"] and 0 < cpu["server_master"] < 1000.0 / 5
    assert 0 <= report["replay_loop_lag_ms"]["p99"] <= report["replay_loop_lag_ms"]["max"]


def test_frame_replay_localizes_every_known_frame(small_yaml, query_footage):
    with oracle_server(small_yaml, query_footage, delay_s=0.02, workers=1) as url:
        report = replay(ReplayConfig(server=url, footage=[query_footage], clients=2, rate_hz=4, mode="frames",
                                     transport="ws", seconds=2.0, enrolment_key=TEST_KEYS.enrolment))
        http_report = replay(ReplayConfig(server=url, footage=[query_footage], clients=1, rate_hz=4, mode="frames",
                                          transport="http", seconds=1.0, enrolment_key=TEST_KEYS.enrolment))
    assert report["sent"] == 16 and report["errors_total"] == 0
    assert report["replies"] + report["dropped"] == report["sent"]
    assert report["localized_fraction"] == 1.0
    assert http_report["replies"] == 4 and http_report["localized_fraction"] == 1.0


def test_replay_cli_writes_its_json_and_refuses_an_unreachable_server(pose_server, walks, tmp_path, capsys):
    out = tmp_path / "report.json"
    command = ["replay", "--server", pose_server, "--footage", *map(str, walks), "--clients", "3", "--rate", "5",
               "--mode", "poses", "--seconds", "1", "--report", str(out), "--json", "--keys", str(keys_path())]
    assert main(command) == 0
    report = json.loads(out.read_text())
    assert json.loads(capsys.readouterr().out) == report
    for key in ("latency_ms", "throughput_per_s", "localized_fraction", "errors", "route_changes_per_client"):
        assert key in report
    command[command.index("--server") + 1] = f"http://127.0.0.1:{free_port()}"
    assert main(command) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "cannot reach" in error


def test_serve_cli_refuses_a_missing_floorplan(tmp_path, capsys):
    assert main(["serve", "--floorplan", str(tmp_path / "none.yaml")]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "none.yaml" in error


def test_serve_cli_refuses_a_map_that_is_not_a_bundle(small_yaml, tmp_path, capsys):
    (tmp_path / "manifest.json").write_text("{}")
    assert main(["serve", "--floorplan", str(small_yaml), "--map", str(tmp_path)]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and str(tmp_path) in error


def test_crowd_walks_stay_on_the_walkable_floor(walks, small_yaml):
    from evac.core.trajectory import read_tum
    from evac.floorplan.io import load

    plan = load(small_yaml)
    for folder in walks:
        truth = read_tum(folder / "groundtruth.txt")
        assert len(truth) > 10 and plan.is_free(truth.positions[:, :2]).all()


def test_replay_cli_refuses_a_keys_file_without_an_enrolment_key(pose_server, walks, tmp_path, capsys):
    keys = tmp_path / "keys.json"
    keys.write_text('{"operator": "x"}')
    command = ["replay", "--server", pose_server, "--footage", str(walks[0]), "--mode", "poses", "--seconds", "1",
               "--keys", str(keys)]
    assert main(command) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "'enrolment' must be" in error
