"""Cell files checked before anything moves (tossingbot/cell/validation.py), random valid cells
(tossingbot/cell/generate.py) and the loop on them, and run/eval/bench landing refusing an unusable cell."""

import json
import re

import numpy as np
import pytest
import torch

from tossingbot.cell.config import CONFIG_DIR, DEFAULT_CELL, ConfigError, load_cell
from tossingbot.cell.generate import make_cell
from tossingbot.cell.validation import MIN_SPEED_MARGIN, CellError, check_cell, validate_cell
from tossingbot.cell.view_geometry import polygon_gap, rays_blocked, wall_slabs
from tossingbot.cli import main


def edited(tmp_path, text: str, name: str = "cell.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def with_target(text: str, k: int, xyz) -> str:
    """The cell text with box ``k``'s target replaced (the shipped file's targets are one per line)."""
    lines = text.splitlines(keepends=True)
    rows = [i for i, line in enumerate(lines) if re.match(r"\s*\[-?\d+\.\d+, -?\d+\.\d+, -?\d+\.\d+\],", line)]
    lines[rows[k]] = f"  [{xyz[0]}, {xyz[1]}, {xyz[2]}],\n"
    return "".join(lines)


def with_overhead(text: str, position, look_at, up) -> str:
    head, sep, tail = text.partition("[cameras.overhead]")
    for key, v in (("position", position), ("look_at", look_at), ("up", up)):
        tail = re.sub(rf"^{key} = \[[^\]]*\]", f"{key} = {list(v)}", tail, count=1, flags=re.M)
    return head + sep + tail


@pytest.mark.parametrize("name", ["sim.toml", "sim_unseen_boxes.toml"])
def test_the_shipped_cells_pass_and_report_every_figure(name, arm):
    rep = check_cell(load_cell(CONFIG_DIR / name), arm=arm)
    assert rep.ok and rep.n_boxes == 12 and rep.max_release_speed == pytest.approx(2.965, abs=1e-3)
    for r in rep.boxes:
        assert r["speed_margin"] >= MIN_SPEED_MARGIN and r["throw_clearance"] >= 0.05
        assert r["gap_to_nearest_box"] >= 0.01 - 1e-4 and r["gap_to_bin"] > 0.3 and r["gap_to_table_edge"] >= 0.10
        o = r["overhead"]
        assert o["pixel_margin"] >= 20 and o["footprint_px"] > 4000 and o["hidden_by"] == []
        assert 0.45 < o["floor_visible"] <= 1.0 and o["floor_depth"] < 1.94
    if name == "sim.toml":  # the figures the file's header states
        margins = sorted({round(r["speed_margin"], 3) for r in rep.boxes})
        assert margins == [0.285, 0.84]
    assert rep.side["pixel_margin"] > 10 and rep.side["workspace_in_view"] > 0.99
    assert rep.side["floor_visible"] > 0.9 and min(rep.side["px_per_cell"]) > 0.9


def test_a_real_cell_without_cameras_is_checked_for_reach_and_layout_only(arm):
    rep = validate_cell(load_cell(CONFIG_DIR / "ur5.toml"), simulated=False, arm=arm)
    assert rep.ok and len(rep.notes) == 2 and "gap_to_table_edge" not in rep.boxes[0]
    with pytest.raises(CellError, match=r"camera overhead: the cell file has no \[cameras.overhead\]"):
        check_cell(load_cell(CONFIG_DIR / "ur5.toml"), simulated=True, arm=arm)


def test_a_box_out_of_reach_is_refused_naming_it_its_speed_and_the_margin(tmp_path, arm):
    cell = load_cell(edited(tmp_path, with_target(DEFAULT_CELL.read_text(), 7, (1.62, -0.067, 0.0))))
    with pytest.raises(CellError) as e:
        check_cell(cell, arm=arm)
    msg = str(e.value)
    assert re.search(r"box 7 at \(1\.620, -0\.067, 0\.000\) m, 1\.621 m from the base axis: out of reach with a speed "
                     r"margin: its throw needs 2\.\d{3} m/s of the 2\.965 m/s the release configuration reaches, "
                     r"margin \d\.\d% < 10%", msg), msg
    assert set(re.findall(r"\n  box (\d+) at", msg)) == {"7"}  # only that box


def test_overlapping_boxes_are_refused_naming_both_and_the_overlap(tmp_path, arm):
    cell = load_cell(edited(tmp_path, with_target(DEFAULT_CELL.read_text(), 1, (0.9659, -0.2000, 0.0))))
    with pytest.raises(CellError, match=r"box 0 at \(0\.966, -0\.259, 0\.000\) m overlaps box 1 at \(0\.966, -0\.200, "
                                        r"0\.000\) m: the gap between their walls is -\d+\.\d cm \(minimum 0\.5 cm\)"):
        check_cell(cell, arm=arm)


def test_a_box_on_the_bin_or_off_the_table_is_refused(tmp_path, arm):
    cell = load_cell(edited(tmp_path, with_target(DEFAULT_CELL.read_text(), 0, (0.62, -0.40, 0.0))))
    rep = validate_cell(cell, arm=arm)
    assert any(re.match(r"box 0 .* (overlaps|is too close to) the picking workspace's bin", e) for e in rep.errors)
    cell = load_cell(edited(tmp_path, with_target(DEFAULT_CELL.read_text(), 5, (-0.30, 1.45, 0.0)), "t.toml"))
    rep = validate_cell(cell, arm=arm)
    assert any(re.match(r"box 5 .*: its walls are -?\d+\.\d cm inside the simulated table's edge", e)
               for e in rep.errors)


def test_an_opening_outside_the_overhead_image_is_refused_naming_the_box(tmp_path, arm):
    """The unseen-boxes layout under the shipped cell's overhead camera: most openings lie off its image."""
    text = with_overhead((CONFIG_DIR / "sim_unseen_boxes.toml").read_text(), (1.0, 0.3, 1.6), (1.0, 0.3, -0.2),
                         (1.0, 0.0, 0.0))
    with pytest.raises(CellError) as e:
        check_cell(load_cell(edited(tmp_path, text)), arm=arm)
    msg = str(e.value)
    assert re.search(r"box 5 at \(0\.159, 1\.129, 0\.000\) m: its opening is outside the overhead camera's image: it "
                     r"spans u -?\d+\.\.\d+, v \d+\.\.\d+ px of 640 x 480 \(margin -\d+ px, minimum 10 px", msg), msg


def test_a_box_in_front_of_the_side_camera_is_refused(tmp_path, arm):
    cell = load_cell(edited(tmp_path, with_target(DEFAULT_CELL.read_text(), 3, (0.0, -1.05, 0.0))))
    rep = validate_cell(cell, arm=arm)
    assert any(re.match(r"box 3 at .*: its walls hide \d+ of the \d+ sampled points of the picking workspace .* from "
                        r"the side camera", e) for e in rep.errors), rep.errors


def with_side(text: str, **keys) -> str:
    head, sep, tail = text.partition("[cameras.side]")
    for key, v in keys.items():
        tail = re.sub(rf"^{key} = \[[^\]]*\]", f"{key} = {list(v)}", tail, count=1, flags=re.M)
    return head + sep + tail


@pytest.mark.parametrize("keys, message", [
    ({"look_at": [0.0, -1.45, 0.45]}, r"'cameras.side.look_at' = \[0.0, -1.45, 0.45\] is 0.0000 m from "
                                      r"'cameras.side.position' .* at least 0.001 m away"),
    ({"up": [0.0, 0.0, 0.0]}, r"'cameras.side.up' = \[0.0, 0.0, 0.0\] must be a non-zero direction"),
    ({"position": [0.0, -0.5, 1.2], "look_at": [0.0, -0.5, -0.2]},
     r"'cameras.side.up' = \[0.0, 0.0, 1.0\] is parallel to the viewing direction \[0.0, 0.0, -1.0\]"),
])
def test_a_camera_without_a_viewing_frame_is_refused_at_load_naming_the_key(tmp_path, keys, message):
    with pytest.raises(ConfigError, match=message):
        load_cell(edited(tmp_path, with_side(DEFAULT_CELL.read_text(), **keys)))


@pytest.mark.parametrize("keys, message", [
    # under the table, looking up at its underside
    ({"position": [0.0, -0.5, -1.3], "look_at": [0.0, -0.5, -0.2], "up": [0.0, 1.0, 0.0]},
     r"camera side at \(0.000, -0.500, -1.300\) m: it must be above the bin's floor \(z -0.2 m\)"),
    # grazing the bin from afar: its near wall hides most of the floor, and the floor shrinks to a few image rows
    ({"position": [0.0, -2.0, 0.0]}, r"the bin's walls \(0.06 m high\) hide \d+% of the picking workspace .* at "
                                     r"least 75% must be seen past them"),
    ({"position": [0.0, -2.0, 0.0]}, r"a heightmap cell \(5.0 mm\) .* spans as little as [\d.]+ px along x and "
                                     r"0.[0-4]\d px along y of its image \(minimum 0.5 px each\)"),
])
def test_a_side_camera_that_cannot_see_the_bin_floor_well_is_refused(tmp_path, arm, keys, message):
    rep = validate_cell(load_cell(edited(tmp_path, with_side(DEFAULT_CELL.read_text(), **keys))), arm=arm)
    assert any(re.search(message, e) for e in rep.errors), rep.errors


def test_an_overhead_camera_under_the_table_is_refused(tmp_path, arm):
    text = with_overhead(DEFAULT_CELL.read_text(), (1.0, 0.2, -1.9), (1.0, 0.2, -0.05), (1.0, 0.0, 0.0))
    rep = validate_cell(load_cell(edited(tmp_path, text)), arm=arm)
    assert rep.errors == ["camera overhead at (1.000, 0.200, -1.900) m: it must be above the table (z -0.2 m) to "
                          "see the boxes' floors"]


def test_a_bin_over_the_robot_base_or_off_the_table_top_is_refused(tmp_path, arm):
    text = DEFAULT_CELL.read_text().replace("y = [-0.85, -0.15]", "y = [-0.60, 0.05]")
    rep = validate_cell(load_cell(edited(tmp_path, text)), arm=arm)
    assert any(re.match(r"workspace \(x .*\): the bin with its walls comes 0.000 m from the base axis, over the "
                        r"robot's base \(radius 0.085 m\)", e) for e in rep.errors), rep.errors
    text = DEFAULT_CELL.read_text().replace("z_bottom = -0.20 ", "z_bottom = -0.12 ")
    cell = load_cell(edited(tmp_path, text))
    assert cell.workspace.z_bottom == -0.12
    assert any(e.startswith("workspace: z_bottom = -0.12 m is not the table's height -0.2 m")
               for e in validate_cell(cell, arm=arm).errors)
    assert not any("z_bottom" in e for e in validate_cell(cell, simulated=False, arm=arm).errors)  # a real bin's own


def test_rays_through_a_wall_are_blocked_and_rays_over_it_are_not(cell):
    slabs = wall_slabs(cell, 0)  # box 0's walls, 0.2 m tall, its top at z = 0
    t = cell.boxes.targets[0]
    inside = np.array([[t[0], t[1], -0.19]])
    assert not rays_blocked(np.array([t[0], t[1], 1.5]), inside, slabs).any()  # straight down into it
    assert rays_blocked(np.array([t[0] + 3.0, t[1], -0.1]), inside, slabs).all()  # from the side, at wall height
    assert not rays_blocked(np.array([t[0] + 3.0, t[1], 0.5]), np.array([[t[0] - 1.0, t[1], 0.0]]), slabs).any()


def test_polygon_gap_is_the_distance_or_minus_the_overlap():
    sq = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    assert polygon_gap(sq, sq + np.array([1.5, 0.0])) == pytest.approx(0.5)
    assert polygon_gap(sq, sq + np.array([2.0, 2.0])) == pytest.approx(np.sqrt(2.0))  # corner to corner
    assert polygon_gap(sq, sq + np.array([0.8, 0.0])) == pytest.approx(-0.2)


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    d = tmp_path_factory.mktemp("cells")
    return {n: make_cell(seed, n, d / f"cell-{n}.toml") for n, seed in ((1, 0), (4, 2), (6, 1), (12, 0))}


@pytest.mark.parametrize("n", [1, 4, 6, 12])
def test_generated_cells_of_1_to_12_boxes_pass_validation(generated, n, arm):
    cell, rep, text = generated[n]
    assert len(cell.boxes.targets) == n and rep.ok
    assert check_cell(load_cell(cell.path), arm=arm).ok  # the written file, loaded again
    assert all(r["overhead"]["pixel_margin"] >= 20 and r["overhead"]["floor_visible"] >= 0.5 for r in rep.boxes)
    # everything but the name, the boxes and the overhead camera's pose is the shipped cell's
    base = load_cell(DEFAULT_CELL)
    assert cell.workspace.x == base.workspace.x and cell.release.c_d == base.release.c_d
    assert cell.cameras["side"].position.tolist() == base.cameras["side"].position.tolist()
    assert 'name = "generated-s' in text and text.count("[cameras.overhead]") == 1


def test_one_seed_is_one_cell(tmp_path):
    _, _, a = make_cell(5, 6, tmp_path / "a.toml")
    _, _, b = make_cell(5, 6, tmp_path / "b.toml")
    _, _, c = make_cell(6, 6, tmp_path / "c.toml")
    assert a == b and a != c


def test_make_cell_and_check_cell_on_the_command_line(tmp_path, capsys):
    out, js = tmp_path / "c.toml", tmp_path / "c.json"
    assert main(["make-cell", "--seed", "3", "--boxes", "4", "--out", str(out)]) == 0
    assert main(["check-cell", str(out), "--json", str(js)]) == 0
    rep = json.loads(js.read_text())
    assert rep["ok"] and rep["n_boxes"] == 4 and all(r["speed_margin"] > 0.1 for r in rep["boxes"])
    printed = capsys.readouterr().out
    assert "OK: the cell is usable" in printed and "margin%" in printed
    bad = edited(tmp_path, with_target(out.read_text(), 2, (1.70, 0.0, 0.0)), "bad.toml")
    assert main(["check-cell", str(bad)]) == 2
    cap = capsys.readouterr()
    assert "INVALID" in cap.out
    assert re.search(r"check-cell: error: cell .*bad\.toml is not usable:\n  box 2 at", cap.err), cap.err
    for n in ("0", "15", "500"):
        assert main(["make-cell", "--seed", "3", "--boxes", n, "--out", str(tmp_path / "n.toml")]) == 2
        assert f"a generated cell has 1 to 14 boxes (two rings of at most 7), got {n}" in capsys.readouterr().err
    assert not (tmp_path / "n.toml").exists()


@pytest.fixture
def nothing_may_be_built(monkeypatch):
    """Building the simulator (or any cell IO) fails the test: the cell check must come first."""
    import drivers.pybullet.cell
    import tossingbot.cell.sim_io

    def built(*args, **kwargs):
        raise AssertionError("the simulator was built before the cell was checked")

    monkeypatch.setattr(drivers.pybullet.cell.SimCell, "__init__", built)
    monkeypatch.setattr(tossingbot.cell.sim_io.SimCellIO, "__init__", built)


@pytest.mark.parametrize("command", [["run", "--steps", "1"], ["eval", "--steps", "1"],
                                     ["bench", "landing", "--throws", "1"]])
def test_run_eval_and_bench_landing_refuse_an_opening_outside_the_overhead_image(tmp_path, capsys, command,
                                                                                 nothing_may_be_built):
    text = with_overhead(DEFAULT_CELL.read_text(), (0.2, 0.9, 1.6), (0.2, 0.9, -0.2), (1.0, 0.0, 0.0))
    bad = edited(tmp_path, text)
    extra = ["--out", str(tmp_path / "run")] if command[0] in ("run", "eval") else []
    assert main([*command, "--cell", str(bad), *extra]) == 2
    err = capsys.readouterr().err
    assert re.search(r"error: cell .* is not usable .*\n  box \d+ at \(.*\) m: its opening is outside the overhead "
                     r"camera's image", err), err
    assert not (tmp_path / "run" / "run.json").exists()  # nothing written either


def test_target_selection_stows_every_box_evenly_for_any_box_count():
    from tossingbot.learning.exploration import choose_target

    rng = np.random.default_rng(0)
    for n in (1, 2, 4, 6, 7, 12, 13):
        counts = [0] * n
        for _ in range(3 * n):  # every throw lands where it was aimed
            counts[choose_target(counts, rng)] += 1
        assert counts == [3] * n


@pytest.mark.parametrize("n", [1, 4, 6, 12])
def test_a_short_loop_runs_on_generated_cells(generated, n, tmp_path):
    """Two steps of the loop (a 0.0625-width network, physics throws, a grasp steered to the ball) in a generated
    cell: the throws are aimed at its boxes, a hit moves the next target to another box, and the tracker's box
    is the simulator's truth."""
    from tests.test_app_throw import make_loop
    from tossingbot.cell.sim_io import SimCellIO
    from tossingbot.loop.log import read_log
    from tossingbot.loop.run_loop import run_loop

    torch.set_num_threads(1)
    cell = generated[n][0]
    io = SimCellIO(cell, seed=3, objects=["ball"], n_objects=1)
    io.sim_cell.clear_objects()
    io.sim_cell.place_object("ball", (0.05, -0.5))
    loop, owner = make_loop(cell, io, method="physics")
    try:
        assert len(loop.box_counts) == n
        run_loop(loop, 2, 0, tmp_path, checkpoint_every=2)
    finally:
        owner.close()
        io.close()
    records = read_log(tmp_path)
    assert len(records) == 2 and all(0 <= r["target_box"] < n for r in records)
    thrown = [r for r in records if r["landing"] is not None]
    assert thrown, [r["error"] for r in records]
    for r in thrown:
        assert r["landing"]["box"] == r["truth"]["box"]
    assert any(r["truth"]["box"] == r["target_box"] for r in thrown)  # the steered ball thrown by physics hits
    if n > 1 and records[0]["throw_success"]:
        assert records[1]["target_box"] != records[0]["target_box"]  # stowing evenly: a box not yet filled
