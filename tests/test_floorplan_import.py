"""``evac floorplan import``: SLAM maps into floorplans whose routes stay inside the building."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import yaml
from scipy import ndimage

from evac import floorplan
from evac.cli import main
from evac.floorplan.importer import ImportConfig, UnknownAs, import_slam_map
from evac.floorplan.model import Floorplan, Region
from evac.routing.field import compute_field
from evac.routing.grid import build_graph

AUTHORS_EXITS = {"north": [-5.0, 11.3, -3.4, 11.9], "west": [-13.0, 9.5, -12.6, 11.0]}
UNKNOWN_GREY = (213, 218)
"""The authors' map paints unknown space 215/216."""


def rect(name: str, bounds: list[float]) -> Region:
    x0, y0, x1, y1 = bounds
    return Region(name, np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]))


def outside_of(real_map) -> np.ndarray:
    """The authors' map's outside, from its pixels alone: the unknown grey connected to the image border,
    grown by one cell (the anti-aliased fringe of the outer walls)."""
    raw, _ = floorplan.read(real_map)
    image = cv2.imread(str(real_map.parent / "bh_9f_real.pgm"), cv2.IMREAD_UNCHANGED).mean(axis=2)
    grey = (image > UNKNOWN_GREY[0]) & (image < UNKNOWN_GREY[1])
    labels, _ = ndimage.label(grey)
    border = np.unique(np.concatenate([labels[[0, -1], :].ravel(), labels[:, [0, -1]].ravel()]))
    return ndimage.binary_dilation(np.isin(labels, border[border > 0]), structure=np.ones((3, 3)))


def route_cells(plan: Floorplan, starts: int = 400) -> np.ndarray:
    """(rows, cols) mask of every cell on a route: all cells from which an exit is reached (each starts its
    own route), plus the walked cells of routes from ``starts`` spread-out cells (followed to the exit)."""
    graph = build_graph(plan)
    field = compute_field(graph)
    reachable = np.flatnonzero(np.isfinite(field.cost))
    chosen = reachable[np.linspace(0, len(reachable) - 1, starts).astype(int)]
    walk, length = field.follow(chosen)
    nodes = np.concatenate([reachable] + [walk[i, : length[i]] for i in range(len(chosen))])
    mask = np.zeros(plan.shape, dtype=bool)
    rc = graph.cell_rc[nodes]
    mask[rc[:, 0], rc[:, 1]] = True
    return mask


def outside_route_cells(plan: Floorplan, outside: np.ndarray) -> np.ndarray:
    cells = route_cells(plan) & outside & (plan.exit_mask() < 0)
    return np.argwhere(cells)


def test_routes_on_the_imported_authors_map_stay_inside(real_map, tmp_path, capsys):
    exits = [f"{name}:{','.join(map(str, bounds))}" for name, bounds in AUTHORS_EXITS.items()]
    argv = ["floorplan", "import", str(real_map), "--out", str(tmp_path / "bh"), "--json"]
    assert main(argv + sum((["--exit", e] for e in exits), [])) == 0
    result = json.loads(capsys.readouterr().out)
    assert not any(p["blocking"] for p in result["problems"])
    plan = floorplan.load(tmp_path / "bh" / "map.yaml")
    outside = outside_of(real_map)
    assert plan.shape == outside.shape and plan.free.sum() > 0.5 * (~outside).sum()
    assert len(outside_route_cells(plan, outside)) == 0
    assert set(np.unique(compute_field(build_graph(plan)).exit_index)) == {0, 1}  # both exits serve, all floor reaches one


def test_routes_on_the_raw_authors_map_with_exits_run_outside(real_map):
    raw, _ = floorplan.read(real_map)
    raw.exits = [rect(name, bounds) for name, bounds in AUTHORS_EXITS.items()]
    outside = outside_route_cells(raw, outside_of(real_map))
    assert len(outside) > 30000  # what the import fixes: routes through the unknown grey (measured 39,674 cells)


def test_the_openings_proposed_without_exits_are_the_authors_doors(real_map):
    imported = import_slam_map(real_map)
    assert imported.proposed
    known = [rect(name, bounds) for name, bounds in AUTHORS_EXITS.items()]
    for region in known:
        assert any(_overlap(region, found) for found in imported.plan.exits), region.name
    assert len(imported.plan.exits) <= 3


def _overlap(a: Region, b: Region) -> bool:
    ax0, ay0, ax1, ay1 = a.bounds
    bx0, by0, bx1, by1 = b.bounds
    return ax0 < bx1 and bx0 < ax1 and ay0 < by1 and by0 < ay1


def slam_like(tmp_path) -> str:
    """A 10 m x 8 m room at 0.1 m in unknown grey 216 (classified free by free_thresh 0.196), its wall with
    a 0.5 m gap (closed by the import) and a 1.2 m door on the right (the exit)."""
    image = np.full((100, 120), 216, dtype=np.uint8)
    image[10:90, 10:110] = 0
    image[12:88, 12:108] = 255
    image[40:45, 10:12] = 255  # 0.5 m gap in the left wall
    image[30:42, 108:110] = 255  # 1.2 m door in the right wall, rows 30..41
    image[60:64, 50:54] = 216  # a small grey patch inside: no unknown area (too small)
    cv2.imwrite(str(tmp_path / "slam.pgm"), image)
    (tmp_path / "slam.yaml").write_text(yaml.safe_dump(
        {"image": "slam.pgm", "resolution": 0.1, "origin": [0.0, 0.0, 0.0], "negate": 0,
         "occupied_thresh": 0.65, "free_thresh": 0.196}))
    return str(tmp_path / "slam.yaml")


def test_a_slam_like_map_imports_closed_with_its_door_found(tmp_path):
    source = slam_like(tmp_path)
    raw, _ = floorplan.read(source)
    assert raw.free[0, 0] and raw.free[42, 10]  # the raw map leaks: grey outside and the gap are free
    imported = import_slam_map(source)
    plan = imported.plan
    assert imported.proposed and len(plan.exits) == 1
    x0, y0, x1, y1 = plan.exits[0].bounds
    assert x0 <= 10.8 and x1 >= 10.9 and y0 <= 5.8 and y1 >= 7.0  # over the door: x 10.8..11.0, y 5.8..7.0
    assert not plan.free[:, :11].any() and not plan.free[:11].any()  # outside and the left gap: wall
    assert plan.free[12:88, 12:108].all()  # the room is intact (the grey patch inside included)
    assert imported.bridged_m == pytest.approx(ImportConfig().door_width_m)
    free_mode = import_slam_map(source, config=ImportConfig(unknown_as=UnknownAs.FREE)).plan
    assert np.array_equal(free_mode.free, plan.free)  # no unknown inside the room


def test_import_errors_are_one_line(tmp_path, capsys):
    source = slam_like(tmp_path)
    assert main(["floorplan", "import", source.replace(".yaml", ".pgm"), "--out", str(tmp_path / "o")]) == 2
    assert "map_server YAML" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:
        main(["floorplan", "import", source, "--out", str(tmp_path / "o"), "--exit", "a:1,2,0,3"])
    assert stop.value.code == 2
    assert main(["floorplan", "import", str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "o")]) == 2


def drawn_plan(tmp_path) -> str:
    """A 20 m x 15 m plan at 0.05 m per pixel: outer walls, an inner wall with a 1 m door, a grey room, a label,
    and a 1 m door in the right outer wall at y 6.0..7.0 m."""
    image = np.full((300, 400, 3), 255, dtype=np.uint8)
    image[24:150, 24:196] = (200, 200, 200)  # a room coloured grey, as plans do
    cv2.rectangle(image, (20, 20), (380, 280), (0, 0, 0), 4)
    cv2.line(image, (200, 20), (200, 280), (0, 0, 0), 3)
    image[140:160, 198:203] = 255  # inner door
    image[160:180, 376:384] = 255  # outer door, rows 160..179
    cv2.putText(image, "OFFICE", (240, 100), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (40, 40, 40), 2)
    cv2.imwrite(str(tmp_path / "plan.png"), image)
    return str(tmp_path / "plan.png")


def test_an_image_of_a_plan_imports_with_its_door_proposed(tmp_path, capsys):
    source = drawn_plan(tmp_path)
    assert main(["floorplan", "import", source, "--out", str(tmp_path / "o")]) == 2
    assert "--scale" in capsys.readouterr().err
    assert main(["floorplan", "import", source, "--scale", "0.05", "--out", str(tmp_path / "o"), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["exits_proposed"] and len(result["exits"]) == 1
    x0, y0, x1, y1 = result["exits"][0]["rect"]
    assert x0 <= 19.0 <= x1 and y0 <= 6.0 and y1 >= 7.0  # the door: x 18.8..19.2, y 6.0..7.0
    plan = floorplan.load(tmp_path / "o" / "map.yaml")
    assert plan.free[30:140, 30:190].all()  # the grey room is floor
    assert not plan.free[:18].any() and not plan.free[:, :18].any()  # outside the walls: wall
    assert 215 < plan.free_area_m2 < 226  # 17.8 m x 12.8 m inside (227.8 m2), less the inner wall (1.9 m2) and label (measured 221.8)
    assert set(np.unique(compute_field(build_graph(plan)).exit_index)) == {0}
    by_points = ["floorplan", "import", source, "--scale-by", "20,20,380,20,18", "--out", str(tmp_path / "p")]
    assert main(by_points) == 0  # the outer wall's 360 px are 18 m: 0.05 m per pixel
    assert np.array_equal(floorplan.load(tmp_path / "p" / "map.yaml").free, plan.free)


@pytest.mark.parametrize("up", ["z", "y"])
def test_a_3d_model_sliced_at_a_height_imports_with_its_door(tmp_path, capsys, up):
    import trimesh

    def wall(x0, y0, x1, y1):  # a 2.5 m high wall box
        box = trimesh.creation.box(extents=[x1 - x0, y1 - y0, 2.5])
        return box.apply_translation([(x0 + x1) / 2, (y0 + y1) / 2, 1.25])

    room = trimesh.util.concatenate([wall(0, 0, 10, 0.2), wall(0, 7.8, 10, 8), wall(0, 0, 0.2, 8),
                                     wall(9.8, 0, 10, 3), wall(9.8, 4, 10, 8)])  # a 1 m door at x 10, y 3..4
    if up == "y":
        room.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))  # z up -> y up
    room.export(tmp_path / "room.ply")
    argv = ["floorplan", "import", str(tmp_path / "room.ply"), "--out", str(tmp_path / "o"), "--json", "--up", up]
    assert main(argv) == 2 and "--slice-height" in capsys.readouterr().err
    assert main(argv + ["--slice-height", "1.0", "--scale", "0.1"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["exits_proposed"] and len(result["exits"]) == 1
    x0, y0, x1, y1 = result["exits"][0]["rect"]
    assert x0 <= 9.8 <= x1 and y0 <= 3.0 and y1 >= 4.0, result["exits"]
    plan = floorplan.load(tmp_path / "o" / "map.yaml")
    assert 68 < plan.free_area_m2 < 73  # 9.6 m x 7.6 m inside (73.0 m2), less the cells the faces cross
    assert set(np.unique(compute_field(build_graph(plan)).exit_index)) == {0}


def test_a_dxf_drawing_imports_from_its_wall_layer(tmp_path, capsys):
    import ezdxf

    document = ezdxf.new()
    document.header["$INSUNITS"] = 4  # millimetres
    space = document.modelspace()
    walls = {"layer": "A-WALL"}
    space.add_lwpolyline([(6000, 3000), (6000, 0), (0, 0), (0, 5000), (6000, 5000), (6000, 4000)], dxfattribs=walls)
    space.add_line((3000, 0), (3000, 2000), dxfattribs=walls)  # a partition
    space.add_arc((1500, 2500), 300, 0, 360, dxfattribs=walls)  # a round column, 0.6 m across
    space.add_line((-5000, -5000), (20000, 20000), dxfattribs={"layer": "DIMENSIONS"})  # not a wall
    document.saveas(tmp_path / "plan.dxf")
    argv = ["floorplan", "import", str(tmp_path / "plan.dxf"), "--out", str(tmp_path / "o"), "--json"]
    assert main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["exits_proposed"] and len(result["exits"]) == 1  # the 1 m gap at x 6 m, y 3..4 m
    x0, y0, x1, y1 = result["exits"][0]["rect"]
    assert x0 <= 6.0 <= x1 and y0 <= 3.0 and y1 >= 4.0, result["exits"]
    plan = floorplan.load(tmp_path / "o" / "map.yaml")
    assert 26 < plan.free_area_m2 < 30  # 6 m x 5 m, less the column (0.3 m2) and the cells the lines cross
    assert not plan.is_free(np.array([[1.5, 2.5]]))[0] and plan.is_free(np.array([[4.5, 2.5]]))[0]
    assert main(argv + ["--layers", "nothing"]) == 2 and "A-WALL" in capsys.readouterr().err
    document.header["$INSUNITS"] = 6  # the same numbers read as metres: a 20 km drawing
    document.saveas(tmp_path / "metres.dxf")
    assert main(["floorplan", "import", str(tmp_path / "metres.dxf"), "--out", str(tmp_path / "m")]) == 2
    assert "check the drawing's units" in capsys.readouterr().err
