"""Route-level advice (``reserve-paths``): CCRP's paths handed out as gates, followed in both engines."""

from __future__ import annotations

import numpy as np
import pytest

from evac.floorplan.model import Floorplan, Region
from evac.routing.grid import build_graph
from evac.routing.network import build_network
from evac.routing.paths import Gates
from evac.routing.policy import LiveState, make_policy
from evac.sim.crowd import CrowdConfig, CrowdSim
from evac.sim.spawn import candidate_positions

RES = 0.25


def two_door_plan() -> Floorplan:
    """A 10 m x 10 m room (x 0-10, y 0-10) with a 1 m door north (x 4.5-5.5) into a corridor (y 10-16)
    that leads west to the only exit (x = 0, y 10-16), and a 1 m door east (y 4.5-5.5) into a hall
    (x 10-20) open to that corridor: the east door is a ~10 m detour to the same exit."""
    rows, cols = int(16 / RES), int(20 / RES)
    blank = Floorplan(free=np.ones((rows, cols), dtype=bool), resolution=RES, exits=[], name="two-door")
    rc = np.indices((rows, cols)).reshape(2, -1)
    x, y = blank.cell_to_world(rc[0], rc[1]).T.reshape(2, rows, cols)
    wall = (x > 19.75) | (y < RES) | (y > 16 - RES)
    wall |= (np.abs(y - 10.125) < 0.2) & (x < 10.25) & ~((x > 4.5) & (x < 5.5))  # the room's north wall, its door
    wall |= (np.abs(x - 10.125) < 0.2) & (y < 10.25) & ~((y > 4.5) & (y < 5.5))  # its east wall, its door
    wall |= (x < RES) & (y < 10.25)  # its west wall
    free = ~wall
    exit_ = Region("W", np.array([[0, 10 + RES], [RES, 10 + RES], [RES, 16 - RES], [0, 16 - RES]]))
    return Floorplan(free=free, resolution=RES, exits=[exit_], name="two-door")


@pytest.fixture(scope="module")
def room():
    plan = two_door_plan()
    graph = build_graph(plan)
    spots = candidate_positions(plan)
    spots = spots[(spots[:, 0] > 1.0) & (spots[:, 0] < 9.0) & (spots[:, 1] > 1.0) & (spots[:, 1] < 9.0)]
    crowd = spots[np.random.default_rng(0).choice(len(spots), 70, replace=False)]
    return plan, graph, build_network(plan), crowd


def through_east_door(xy_track: list[np.ndarray]) -> np.ndarray:
    """(N,) True for people seen in the hall east of the room (x > 10.5, y < 10)."""
    seen = np.zeros(len(xy_track[0]), dtype=bool)
    for xy in xy_track:
        seen |= (xy[:, 0] > 10.5) & (xy[:, 1] < 10.0)
    return seen


def test_a_path_off_the_shortest_way_is_served_as_a_gate(room):
    plan, graph, net, crowd = room
    advice = make_policy("reserve-paths", graph, network=net).plan(LiveState(xy=crowd))
    gated = [g for g in advice.gates if g]
    assert len(gated) >= 5  # a share of the room is sent by the east door
    hall = net.region_of(np.array([[15.0, 5.0]]))[0]
    assert all(hall in net.dst[list(p)] for p, g in zip(advice.paths, advice.gates) if g)  # the way by the hall
    assert all(len(g) <= 2 for g in gated)  # the rest of the way is the shortest one
    direct = Gates(net).of(int(net.region_of(np.array([[5.0, 9.0]]))[0]), 0, ())
    assert direct == ()


def test_own_simulator_follows_the_gates(room):
    plan, graph, net, crowd = room
    sim = CrowdSim(graph, CrowdConfig(max_time_s=300))
    runs = {}
    for name in ("nearest", "reserve", "reserve-paths"):
        track = []
        record = sim.run(crowd, make_policy(name, graph, network=net), observer=lambda t, xy, a: track.append(xy.copy()))
        runs[name] = (record, through_east_door(track))
    assert not runs["nearest"][1].any() and not runs["reserve"][1].any()  # one exit: exit advice changes nothing
    record, east = runs["reserve-paths"]
    assert east.sum() >= 5
    assert np.isfinite(record.exit_time_s).all()
    assert record.egress_s <= 0.9 * runs["nearest"][0].egress_s


def test_jupedsim_follows_the_gates(room):
    pytest.importorskip("jupedsim")
    from evac.sim.jps import run_jupedsim

    plan, graph, net, crowd = room
    track = []
    near = run_jupedsim(plan, crowd, make_policy("nearest", graph, network=net))
    record = run_jupedsim(plan, crowd, make_policy("reserve-paths", graph, network=net),
                          observer=lambda t, xy, a: track.append(xy.copy()))
    assert np.isfinite(record.exit_time_s).all()
    assert through_east_door(track).sum() >= 5
    assert record.egress_s <= 0.9 * near.egress_s


def test_the_server_serves_each_client_its_gates(room):
    import asyncio

    from evac.server.navigator import Navigator

    plan, _, _, crowd = room
    nav = Navigator(plan, policy="reserve-paths")
    positions = {f"c{i}": xy for i, xy in enumerate(crowd)}
    asyncio.run(nav.replan(positions))
    gated = [c for c, g in nav.gates.items() if g]
    assert gated and len(gated) < len(crowd)
    for client in gated[:3]:
        route = nav.route_json(positions[client], heading_deg=None, client_id=client)[0]
        points = np.array(route["waypoints"])
        assert ((points[:, 0] > 10.2) & (points[:, 1] < 10.0)).any()  # through the east door
        assert route["exit"] == "W" and route["eta_s"] > 0
        assert np.allclose(points[0], positions[client], atol=1e-3)
    plain = next(c for c in positions if not nav.gates.get(c))
    points = np.array(nav.route_json(positions[plain], heading_deg=None, client_id=plain)[0]["waypoints"])
    assert not ((points[:, 0] > 10.2) & (points[:, 1] < 10.0)).any()
    again = asyncio.run(nav.replan(positions))  # nobody moved: everyone keeps their route
    assert [c for c, g in nav.gates.items() if g] == gated and again.gates is not None


def test_the_closed_loop_walks_the_gates_the_server_served(room):
    import asyncio

    from evac.client.answers import reply_from
    from evac.server.navigator import Navigator
    from evac.sim.served import ServedAdviser

    plan, graph, net, crowd = room
    nav = Navigator(plan, policy="reserve-paths")
    positions = {f"c{i}": xy for i, xy in enumerate(crowd)}
    asyncio.run(nav.replan(positions))
    gated = next(c for c, g in nav.gates.items() if g)
    plain = next(c for c in positions if not nav.gates.get(c))
    adviser = ServedAdviser(make_policy("reserve-paths", graph, network=net), 2)
    for person, client in enumerate((gated, plain)):
        route = nav.route_json(positions[client], heading_deg=None, client_id=client)[0]
        served = reply_from({"success": True, "pose": None, "frame_ts": 0.0, "route": route, "density_version": 0},
                            seq=None, latency_s=None).route
        assert served.gates == (tuple(nav.gates[client]) if person == 0 else ())
        adviser.served(person, served.exit, served.gates)
    starts = np.array([positions[gated], positions[plain]])
    nodes = graph.node_at(starts)
    assert adviser.aims(np.array([1]), nodes[1:])[0] == adviser.fields.target[0, nodes[1]]  # no gates: the exit's way
    track = []
    record = CrowdSim(graph, CrowdConfig(max_time_s=300)).evacuate(
        starts, adviser, observer=lambda t, xy, a: track.append(xy.copy()))
    assert np.isfinite(record.exit_time_s).all()
    hall = net.region_of(np.array([[15.0, 5.0]]))[0]
    in_hall = np.array([net.region_of(xy) == hall for xy in track]).any(axis=0)
    assert in_hall.tolist() == [True, False]  # the gated person by the east door into the hall, the other not
    assert adviser.gates == [(), ()] and record.switches == 0


def corridor_room_plan() -> Floorplan:
    """A corridor (y 0-3) from exit W (x = 0) to exit E (x = 20) and north of it a 12 m x 10 m room
    (x 2-14, y 3.5-13.5) whose one 2 m door (x 7-9) opens on the corridor."""
    res = 0.5
    rows, cols = int(14 / res), int(20 / res)
    blank = Floorplan(free=np.ones((rows, cols), dtype=bool), resolution=res, exits=[], name="corridor-room")
    rc = np.indices((rows, cols)).reshape(2, -1)
    x, y = blank.cell_to_world(rc[0], rc[1]).T.reshape(2, rows, cols)
    corridor = (y > 0.4) & (y < 3.0)
    room = (x > 2.0) & (x < 14.0) & (y > 3.5) & (y < 13.5)
    door = (x > 7.0) & (x < 9.0) & (y >= 2.9) & (y <= 3.6)
    exits = [Region("W", np.array([[0, 0.5], [res, 0.5], [res, 3.0], [0, 3.0]])),
             Region("E", np.array([[20 - res, 0.5], [20, 0.5], [20, 3.0], [20 - res, 3.0]]))]
    return Floorplan(free=corridor | room | door, resolution=res, exits=exits, name="corridor-room")


@pytest.mark.parametrize("in_room", [200, 10])
def test_nobody_is_sent_past_a_busy_door_off_their_way(in_room):
    from evac.routing.paths import _clear_of_busy_doors

    plan = corridor_room_plan()
    graph, net = build_graph(plan), build_network(plan)
    rng = np.random.default_rng(0)
    room = np.column_stack([rng.uniform(3, 13, in_room), rng.uniform(4.5, 13, in_room)])
    passer = np.array([[16.0, 1.5]])  # nearest exit E; the way to W passes the room's door
    xy = np.vstack([room, passer])
    exit_cost = make_policy("nearest", graph).distance(None).cost[:, graph.node_at(xy)]
    region = net.region_of(xy)
    assert exit_cost[:, -1].argmin() == 1 and (exit_cost[:, :in_room].argmin(axis=0) == 0).all()
    sent = np.zeros(len(xy), dtype=int)  # everyone to W: the passer off their way, past the door
    sent[:in_room // 2] = 1  # half the room to E: their own door, not someone else's
    cleared = _clear_of_busy_doors(net, Gates(net), region, sent, [()] * len(xy), exit_cost)
    busy = in_room / (2.0 * 1.3) > 30  # a 2 m door at the plan's specific flow
    assert cleared[-1] == (1 if busy else 0)
    assert (cleared[:in_room] == sent[:in_room]).all()
