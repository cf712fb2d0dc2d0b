"""Hazards: validation, closures on fields and network, policies and the server's /v1/hazards."""

from __future__ import annotations

import time

import httpx
import numpy as np
import pytest

from evac.routing.grid import build_graph
from evac.routing.hazards import HazardBook, HazardError, NoExitLeft
from evac.routing.policy import LiveState, make_policy
from evac.server.config import ServerConfig
from evac.server.launch import BackgroundServer, build_service
from server_oracle import OPERATOR, keys_path, register

SQUARE = [[10.0, 5.0], [14.0, 5.0], [14.0, 9.0], [10.0, 9.0]]
"""A closed area across the middle of the small floor."""


@pytest.fixture()
def book(small_plan):
    return HazardBook(build_graph(small_plan))


@pytest.mark.parametrize("body, message", [
    ({"exit": "Z"}, "unknown exit 'Z'"),
    ({"polygon": [[1, 1], [5, 5], [5, 1], [1, 5]]}, "self-intersecting"),
    ({"polygon": [[1, 1], [50, 1], [50, 5]]}, "outside the map"),
    ({"polygon": [[1, 1], [2, 2]]}, "3 to 64"),
    ({"polygon": [[1, 1], [2, 2], [3, 3]]}, "no area"),
    ({"polygon": [[1, 1], [2, float("nan")], [3, 1]]}, "finite"),
    ({}, "either"),
])
def test_bad_hazards_are_refused_by_name(book, body, message):
    with pytest.raises(HazardError, match=message):
        book.add(**body)
    assert book.hazards == {}


def test_closing_every_exit_is_refused(book):
    book.add(exit="W")
    with pytest.raises(NoExitLeft, match="no exit would remain"):
        book.add(exit="E")
    with pytest.raises(NoExitLeft):
        book.add(polygon=[[20.0, 0.5], [23.9, 0.5], [23.9, 13.5], [20.0, 13.5]])  # an area over exit E
    assert [h.exit for h in book.in_force()] == ["W"]


def test_hazards_in_force_follow_their_start_times(book):
    early, late = book.add(exit="W"), book.add(polygon=SQUARE, start_s=20.0)
    assert [h.id for h in book.in_force(0.0)] == [early.id]
    assert [h.id for h in book.in_force(20.0)] == [early.id, late.id]
    book.remove(early.id)
    assert [h.id for h in book.in_force()] == [late.id]
    with pytest.raises(HazardError, match="no hazard"):
        book.remove(early.id)


@pytest.mark.parametrize("name", ["nearest", "paper", "best"])
def test_policies_avoid_a_closed_exit(small_plan, book, name):
    graph = build_graph(small_plan)
    xy = np.array([[2.0, 7.0], [3.0, 3.0], [21.0, 7.0]])
    book.add(exit="W")
    advice = make_policy(name, graph).plan(LiveState(xy=xy, closure=book.closure()))
    assert (advice.exits == 1).all()


def test_routes_leave_a_closed_area_by_the_shortest_way_and_never_enter_one(small_plan, book):
    graph = build_graph(small_plan)
    book.add(polygon=SQUARE)
    closure = book.closure()
    policy = make_policy("nearest", graph)
    fields = policy.distance(closure)
    inside = graph.node_at(np.array([[12.0, 7.0]]))[0]
    outside = graph.node_at(np.array([[6.0, 7.0]]))[0]
    for exit_index in range(fields.exits):
        walk, length = fields.field(exit_index).follow(np.array([inside]))
        in_area = closure.blocked[walk[0, : length[0]]]
        assert in_area[: in_area.argmin()].all() and not in_area[in_area.argmin():].any()  # out once, never back
    walk, length = fields.field(fields.best_exit(np.array([outside]))[0]).follow(np.array([outside]))
    assert not closure.blocked[walk[0, : length[0]]].any()
    # leaving by the shortest way: the cells walked inside the area are as few as to the nearest edge (2 m)
    walk, length = fields.field(fields.best_exit(np.array([inside]))[0]).follow(np.array([inside]))
    assert closure.blocked[walk[0, : length[0]]].sum() * small_plan.resolution <= 2.0 + 2 * small_plan.resolution


def test_the_server_takes_lists_and_lifts_hazards(small_yaml):
    service = build_service(ServerConfig(floorplan=small_yaml, replan_hz=0.2, keys_file=keys_path()))
    with BackgroundServer(service) as url, httpx.Client(base_url=url) as http:
        headers = register(http)
        pose = {"timestamp": 0, "position": [3.0, 7.0, 1.6], "orientation": [0.5, -0.5, 0.5, -0.5]}
        assert http.post("/v1/poses", headers=headers, json=pose).json()["route"]["exit"] == "W"
        assert http.post("/v1/hazards", json={"exit": "W"}).status_code == 401  # operator actions only
        assert http.post("/v1/hazards", headers=headers, json={"exit": "W"}).status_code == 403
        created = http.post("/v1/hazards", headers=OPERATOR, json={"exit": "W"})
        assert created.status_code == 201 and created.json()["exit"] == "W"
        hazard_id = created.json()["id"]
        assert [h["id"] for h in http.get("/v1/hazards", headers=OPERATOR).json()["hazards"]] == [hazard_id]
        for _ in range(50):  # the re-plan starts at once, not at the 5 s cadence
            route = http.post("/v1/poses", headers=headers, json=pose).json()["route"]
            if route["exit"] == "E":
                break
            time.sleep(0.1)  # within the per-client request rate
        assert route["exit"] == "E"
        state = http.get("/v1/state", headers=OPERATOR).json()
        assert state["route_changes"]["total"] == 1 and state["clients"][0]["route_changes"] == 1
        assert "evac_route_changes_total 1" in http.get("/metrics").text
        assert http.post("/v1/hazards", headers=OPERATOR, json={"exit": "E"}).status_code == 409
        assert "no exit would remain" in http.post("/v1/hazards", headers=OPERATOR, json={"exit": "E"}).json()["detail"]
        assert http.post("/v1/hazards", headers=OPERATOR, json={"exit": "Q"}).status_code == 422
        bad = http.post("/v1/hazards", headers=OPERATOR, json={"polygon": [[1, 1], [5, 5], [5, 1], [1, 5]]})
        assert bad.status_code == 422 and "self-intersecting" in bad.json()["detail"]
        assert http.post("/v1/hazards", headers=OPERATOR, json={"polygon": "square"}).status_code == 422
        assert http.delete(f"/v1/hazards/{hazard_id}", headers=OPERATOR).status_code == 200
        assert http.delete(f"/v1/hazards/{hazard_id}", headers=OPERATOR).status_code == 404
        assert http.get("/v1/hazards", headers=OPERATOR).json()["hazards"] == []


def test_a_client_arriving_between_replans_is_placed_by_the_policy_within_seconds(small_yaml):
    service = build_service(ServerConfig(floorplan=small_yaml, replan_hz=0.01, keys_file=keys_path()))
    with BackgroundServer(service) as url, httpx.Client(base_url=url) as http:
        headers = register(http)
        deadline = time.monotonic() + 5.0
        while service.navigator.replans < 2 and time.monotonic() < deadline:
            time.sleep(0.05)  # the plan at start and the loop's first; the next is 100 s away
        replans = service.navigator.replans
        pose = {"timestamp": 0, "position": [3.0, 7.0, 1.6], "orientation": [0.5, -0.5, 0.5, -0.5]}
        assert http.post("/v1/poses", headers=headers, json=pose).status_code == 200
        deadline = time.monotonic() + 5.0
        while not service.navigator.planned and time.monotonic() < deadline:
            time.sleep(0.1)
        state = http.get("/v1/state", headers=OPERATOR).json()
        assert len(service.navigator.planned) == 1 and state["newcomer_plans"] == 1
        assert state["replans"] == replans  # placed without a re-plan
        assert "evac_newcomer_plans_total 1" in http.get("/metrics").text
