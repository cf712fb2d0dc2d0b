"""CLI contracts of `evac route`, `evac bench routing` and `evac demo`; the worker pool."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from evac.cli import main
from evac.core.arguments import subcommand_group
from evac.floorplan.bundled import path as bundled_path
from evac.routing import build_graph
from evac.routing.planners import Algorithm
from evac.routing.workers import Mode, WorkerPool

SMALL = str(bundled_path("small"))


def write_agents(tmp_path, rows: list[tuple]) -> str:
    path = tmp_path / "agents.csv"
    path.write_text("x,y\n" + "".join(f"{x},{y}\n" for x, y in rows))
    return str(path)


def test_route_json_switch_prints_the_routes(tmp_path, capsys):
    agents = write_agents(tmp_path, [(12.0, 7.0), (3.0, 3.0)])
    assert main(["route", "--floorplan", SMALL, "--agents", agents, "--json"]) == 0
    routes = json.loads(capsys.readouterr().out)["routes"]
    assert [r["agent"] for r in routes] == [0, 1] and all("exit" in r for r in routes)
    assert main(["route", "--floorplan", SMALL, "--agents", agents]) == 2  # neither --out nor --json
    assert "--out" in capsys.readouterr().err


def test_route_positional_floorplan_still_works_and_warns_once(tmp_path, capsys):
    agents = write_agents(tmp_path, [(12.0, 7.0)])
    out = tmp_path / "routes.json"
    assert main(["route", SMALL, "--agents", agents, "--out", str(out)]) == 0
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("evac: warning:")]
    assert err == [f"evac: warning: 'evac route {SMALL}' is deprecated; use 'evac route --floorplan {SMALL}'"]
    assert json.loads(out.read_text())["routes"][0]["exit"]


def test_route_good_run_and_agent_in_wall(tmp_path, small_plan):
    wall_xy = small_plan.cell_to_world(*np.argwhere(~small_plan.free)[0])
    agents = write_agents(tmp_path, [(12.0, 7.0), tuple(wall_xy), (-5.0, 3.0), (3.0, 3.0)])
    out = tmp_path / "routes.json"
    assert main(["route", "--floorplan", SMALL, "--agents", agents, "--out", str(out)]) == 0
    routes = json.loads(out.read_text())["routes"]
    assert [r["agent"] for r in routes] == [0, 1, 2, 3]
    for good in (routes[0], routes[3]):
        assert set(good) == {"agent", "exit", "cost", "eta_s", "path"}
        assert good["exit"] in small_plan.exit_names() and good["cost"] > 0 and good["eta_s"] > 0
        assert small_plan.is_free(np.array(good["path"])).all()
    assert set(routes[1]) == {"agent", "error"} and "wall" in routes[1]["error"]
    assert set(routes[2]) == {"agent", "error"} and "outside" in routes[2]["error"]


@pytest.mark.parametrize("algorithm", [a.value for a in Algorithm])
def test_route_algorithms_agree(tmp_path, algorithm):
    agents = write_agents(tmp_path, [(12.0, 7.0), (3.0, 3.0), (20.0, 11.0)])
    out = tmp_path / f"{algorithm}.json"
    assert main(["route", "--floorplan", SMALL, "--agents", agents, "--algorithm", algorithm,
                 "--out", str(out)]) == 0
    reference = tmp_path / "reference.json"
    main(["route", "--floorplan", SMALL, "--agents", agents, "--out", str(reference)])
    got = [r["cost"] for r in json.loads(out.read_text())["routes"]]
    want = [r["cost"] for r in json.loads(reference.read_text())["routes"]]
    assert got == pytest.approx(want, rel=1e-9)


def test_no_density_routes_by_distance(tmp_path):
    agents = write_agents(tmp_path, [(12.0, 7.0)] * 30)
    crowded, calm = tmp_path / "crowded.json", tmp_path / "calm.json"
    main(["route", "--floorplan", SMALL, "--agents", agents, "--out", str(crowded)])
    main(["route", "--floorplan", SMALL, "--agents", agents, "--no-density", "--out", str(calm)])
    assert json.loads(crowded.read_text())["routes"][0]["cost"] > json.loads(calm.read_text())["routes"][0]["cost"]


@pytest.mark.parametrize("content, message", [
    ("a,b\n1,2\n", "header must name columns 'x' and 'y'"),
    ("x,y\n1,2\n3,abc\n", "line 3"),
    ("x,y\n1\n", "line 2"),
])
def test_malformed_csv_is_one_line_and_exit_2(tmp_path, capsys, content, message):
    agents = tmp_path / "bad.csv"
    agents.write_text(content)
    assert main(["route", "--floorplan", SMALL, "--agents", str(agents), "--out", str(tmp_path / "r.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and err[0].startswith("evac: error:")


def test_malformed_floorplan_is_one_line_and_exit_2(tmp_path, capsys):
    bad_plan = tmp_path / "map.yaml"
    bad_plan.write_text("image: nowhere.png\nresolution: 1\norigin: [0, 0, 0]\nexits: []\n")
    agents = write_agents(tmp_path, [(1, 1)])
    assert main(["route", "--floorplan", str(bad_plan), "--agents", agents, "--out", str(tmp_path / "r.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("evac: error:") and "Traceback" not in err[0]


def test_missing_agents_file(tmp_path, capsys):
    assert main(["route", "--floorplan", SMALL, "--agents", str(tmp_path / "missing.csv"),
                 "--out", str(tmp_path / "r.json")]) == 2
    assert "cannot read agents file" in capsys.readouterr().err


def test_bench_routing_json_and_plot(tmp_path):
    out, plot = tmp_path / "bench.json", tmp_path / "bench.png"
    assert main(["bench", "routing", "--floorplan", SMALL, "--agents", "5,20", "--workers", "1", "--repeats", "2",
                 "--report", str(out), "--plot", str(plot)]) == 0
    results = json.loads(out.read_text())["results"]
    assert len(results) == 4 * 2 * 2  # algorithms x densities x agent counts
    keys = {"algorithm", "agents", "workers", "density", "seconds_median", "seconds_min", "seconds_max"}
    for r in results:
        assert set(r) == keys and r["seconds_min"] <= r["seconds_median"] <= r["seconds_max"]
    assert {r["algorithm"] for r in results} == {a.value for a in Algorithm}
    assert plot.stat().st_size > 10_000


def test_bench_group_is_shared():
    parser = argparse.ArgumentParser()
    subparsers = parser.add_subparsers()
    first = subcommand_group(subparsers, "bench", help="benchmarks")
    assert subcommand_group(subparsers, "bench", help="benchmarks") is first
    first.add_parser("other").set_defaults(func=lambda a: 0)
    assert parser.parse_args(["bench", "other"]).func(None) == 0


@pytest.mark.slow
def test_worker_modes_give_the_same_routes(small_plan):
    graph = build_graph(small_plan)
    starts = np.arange(0, graph.nodes, 50)
    density = np.random.default_rng(0).exponential(1.0, graph.nodes)
    with WorkerPool(small_plan, workers=1) as local, WorkerPool(small_plan, workers=2) as pool:
        local.push_density(density)
        pool.push_density(density)
        reference = local.plan(starts, mode=Mode.FIELD)
        for mode in Mode:
            plans = pool.plan(starts, mode=mode, algorithm=Algorithm.MDASTAR)
            np.testing.assert_allclose(plans.cost, reference.cost, rtol=1e-9)
            assert np.all(graph.exit_of_node[plans.walk[:, -1]] == plans.exit_index)


def test_demo_writes_its_picture(tmp_path, capsys):
    assert main(["demo", "--routing-only", "--floor", "small", "--people", "40", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "demo.png").stat().st_size > 20_000
    routes = json.loads((tmp_path / "routes.json").read_text())["routes"]
    assert len(routes) == 40 and all("exit" in r for r in routes)
    assert str((tmp_path / "demo.png").resolve()) in capsys.readouterr().out


def test_bench_cpu_clock_needs_one_worker(tmp_path, capsys):
    args = ["bench", "routing", "--floorplan", SMALL, "--agents", "5", "--algorithms", "field", "--repeats", "1",
            "--clock", "cpu", "--report", str(tmp_path / "b.json")]
    assert main([*args, "--workers", "1,2"]) == 2
    assert "--workers 1" in capsys.readouterr().err
    assert main([*args, "--workers", "1"]) == 0
    assert len(json.loads((tmp_path / "b.json").read_text())["results"]) == 2


def test_bench_json_switch_prints_the_results_and_old_spellings_warn(tmp_path, capsys):
    args = ["bench", "routing", "--agents", "5", "--algorithms", "field", "--repeats", "1", "--workers", "1",
            "--density", "off"]
    assert main([*args, "--floorplan", SMALL, "--json"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["results"][0]["algorithm"] == "field" and "warning" not in captured.err
    # the old spelling: positional floorplan, --json OUT for the results file
    assert main([*args, SMALL, "--json", str(tmp_path / "old.json")]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("evac: warning:") and "is deprecated; use" in line for line in err)
    assert "--report" in err[1] and len(json.loads((tmp_path / "old.json").read_text())["results"]) == 1


def test_bench_advice_times_stable_replans(tmp_path, capsys):
    report = tmp_path / "advice.json"
    assert main(["bench", "advice", "--floorplan", str(bundled_path("small")), "--policies", "best,nearest",
                 "--agents", "30", "--repeats", "2", "--report", str(report), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(report.read_text())
    assert [(r["policy"], r["agents"]) for r in printed["results"]] == [("best", 30), ("nearest", 30)]
    assert all(r["changed"] == 0 and 0 <= r["seconds_median"] <= r["seconds_max"] for r in printed["results"])
    assert main(["bench", "advice", "--floorplan", str(bundled_path("small")), "--policies", "fastest"]) == 2
    assert "unknown policy 'fastest'" in capsys.readouterr().err
