"""grasp-failures: a run's greedy grasps by the object they went for, the bin's walls and the network's p."""

import json
import math

import pytest

from tossingbot.analysis.grasp_failures import across_wall_clearance, aim_class, grasp_failure_report, wall_distance
from tossingbot.cell.config import load_cell
from tossingbot.cli import main

X, Y = (-0.45, 0.45), (-0.85, -0.15)  # configs/sim.toml's bin


def step(k, obj, xy, held, p=0.5, explored=False, error=None):
    return {"step": k, "method": "residual", "grasp": {"explored": explored, "position": [*xy, -0.18],
                                                       "probability": p, "object": obj},
            "grasp_success": held, "throw": None, "throw_success": False, "error": error}


def test_a_grasps_aim_is_classed_by_its_offset_from_the_centre_of_mass_and_its_closing_angle():
    flat = {"in_object": [0.15, 0.02, 0.0], "angle": 0.2, "x_axis_z": 0.02}
    assert aim_class(flat, 0.118) == ("+3..+6 cm", "along")  # 3.2 cm towards the hammer's head
    assert aim_class({**flat, "angle": math.pi - 0.2}, 0.118) == ("+3..+6 cm", "along")  # fingers swapped
    assert aim_class({**flat, "angle": math.radians(45)}, 0.118)[1] == "diagonal"
    assert aim_class({**flat, "in_object": [0.04, 0, 0], "angle": math.pi / 2}, 0.118) == ("< -6 cm", "across")
    assert aim_class({**flat, "in_object": [0.0, 0, 0]}, 0.0)[0] == "-3..+3 cm"
    assert aim_class({**flat, "x_axis_z": -0.9}, 0.118) == ("any", "standing")


def test_grasps_that_say_where_they_went_are_counted_by_place_and_angle():
    across = {"in_object": [0.08, 0.0, 0.0], "angle": math.pi / 2, "x_axis_z": 0.0}  # the hammer's handle
    head = {"in_object": [0.185, 0.03, 0.0], "angle": math.radians(140), "x_axis_z": 0.0}  # past the head's end
    recs = [step(0, "hammer", (0.0, -0.5), True), step(1, "hammer", (0.0, -0.5), False),
            step(2, "hammer", (0.1, -0.5), False), step(3, "ball", (0.0, -0.4), True)]
    recs[0]["grasp"]["aim"], recs[1]["grasp"]["aim"], recs[2]["grasp"]["aim"] = across, across, head
    rep = grasp_failure_report(recs, X, Y, wall_near=0.06)
    assert rep["by_aim"]["hammer"]["-6..-3 cm"]["across"]["grasps"] == 2
    assert rep["by_aim"]["hammer"]["-6..-3 cm"]["across"]["held"] == 1
    assert rep["by_aim"]["hammer"]["> +6 cm"]["diagonal"]["held"] == 0
    assert "ball" not in rep["by_aim"]  # its grasp did not say
    json.dumps(rep)


def test_the_distance_from_the_walls_is_the_nearest_inner_face():
    assert wall_distance((0.0, -0.5), X, Y) == pytest.approx(0.35)
    assert wall_distance((0.42, -0.5), X, Y) == pytest.approx(0.03)
    assert wall_distance((0.0, -0.17), X, Y) == pytest.approx(0.02)
    assert wall_distance((0.5, -0.5), X, Y) == pytest.approx(-0.05)  # outside


def test_the_default_wall_band_is_where_a_grasp_across_the_wall_no_longer_fits():
    # RG2: 11 cm open span, 5 mm fingers; the loop's 2 cm wall margin: 5.5 + 0.5 + 2 cm
    assert across_wall_clearance(load_cell("configs/sim.toml")) == pytest.approx(0.083)


def test_failures_are_split_by_object_wall_and_the_networks_confidence():
    recs = [step(0, "rod", (0.42, -0.5), False, p=0.2),      # a rod along the +x wall, the network unsure
            step(1, "rod", (0.42, -0.52), False, p=0.25),    # again, 2 cm away: a repeat
            step(2, "rod", (0.0, -0.5), True, p=0.8),
            step(3, None, (0.1, -0.4), False, p=0.05),       # no object near
            step(4, "hammer", (-0.1, -0.5), True, p=0.95),
            step(5, "hammer", (-0.1, -0.5), False, p=0.6, error="protective stop during the grasp: ..."),
            step(6, "cube", (0.0, -0.3), False, explored=True),  # explored: left out
            step(7, "ball", (0.0, -0.4), True, error="protective stop during the throw: ...")]  # the grasp held
    rep = grasp_failure_report(recs, X, Y, wall_near=0.06)
    assert rep["greedy_grasps"] == 7 and rep["failed"] == 4 and rep["steps"] == 8
    assert rep["by_object"]["ball"]["away"]["held"] == 1
    assert rep["by_object"]["rod"]["at_wall"]["grasps"] == 2 and rep["by_object"]["rod"]["at_wall"]["held"] == 0
    assert rep["by_object"]["rod"]["away"]["success"] == 1.0
    assert rep["by_object"]["hammer"]["away"] == {"grasps": 2, "held": 1, "success": 0.5,
                                                  "success_se": pytest.approx(0.3536, abs=1e-4)}
    assert "cube" not in rep["by_object"]
    assert rep["failures"]["rod"] == {"total": 2, "at_wall": 2, "away": 0, "low_probability": 2}
    assert rep["failures"]["none"] == {"total": 1, "at_wall": 0, "away": 1, "low_probability": 1}
    assert rep["failures"]["hammer"]["total"] == 1  # the protective stop counts as a failed grasp
    assert next(iter(rep["failures"])) == "rod"  # most failures first
    assert rep["repeats"] == 1 and rep["longest_failure_run"] == 2 and rep["failure_runs_of_10"] == 0
    bins = {(b["from"], b["to"]): b["grasps"] for b in rep["by_probability"]}
    assert bins[(0.0, 0.1)] == 1 and bins[(0.1, 0.3)] == 2 and bins[(0.5, 0.7)] == 2 and bins[(0.9, 1.0)] == 1
    assert sum(bins.values()) == 7
    json.dumps(rep)
    # a wider wall band moves the grasp 10 cm from the wall in with them
    assert grasp_failure_report(recs, X, Y, wall_near=0.2)["failures"]["hammer"]["at_wall"] == 0
    assert grasp_failure_report(recs, X, Y, wall_near=0.4)["failures"]["hammer"]["at_wall"] == 1


def test_runs_of_failures_and_the_step_window():
    recs = [step(k, "rod", (0.0, -0.5), k >= 12) for k in range(15)]
    rep = grasp_failure_report(recs, X, Y, wall_near=0.06)
    assert rep["longest_failure_run"] == 12 and rep["failure_runs_of_10"] == 1 and rep["repeats"] == 11
    cut = grasp_failure_report(recs, X, Y, wall_near=0.06, since=10, until=13)
    assert cut["greedy_grasps"] == 3 and cut["failed"] == 2 and cut["longest_failure_run"] == 2


def test_the_cells_of_a_many_actor_log_are_followed_apart():
    # two cells' records interleaved: actor 0 fails four times in a row at one spot, actor 1 holds every grasp
    recs = [dict(step(k, "rod", (0.0, -0.5), k % 2 == 1), actor=k % 2) for k in range(8)]
    rep = grasp_failure_report(recs, X, Y, wall_near=0.06)
    assert rep["longest_failure_run"] == 4 and rep["repeats"] == 3 and rep["failed"] == 4


def test_bad_input_is_named():
    recs = [step(0, "rod", (0.0, -0.5), True)]
    with pytest.raises(ValueError, match="wall_near must be a finite distance > 0 m, got nan"):
        grasp_failure_report(recs, X, Y, wall_near=float("nan"))
    with pytest.raises(ValueError, match="repeat_radius must be a finite distance > 0 m, got -1"):
        grasp_failure_report(recs, X, Y, wall_near=0.06, repeat_radius=-1)
    with pytest.raises(ValueError, match="no greedy grasp in the steps asked for \\(from 5, before None\\)"):
        grasp_failure_report(recs, X, Y, wall_near=0.06, since=5)
    old = [dict(recs[0], grasp={k: v for k, v in recs[0]["grasp"].items() if k != "object"})]
    with pytest.raises(ValueError, match="do not name the object they went for"):
        grasp_failure_report(old, X, Y, wall_near=0.06)


def test_the_command_reads_the_runs_cell_and_refuses_bad_values(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    recs = [step(0, "rod", (0.42, -0.5), False, p=0.1), step(1, "ball", (0.0, -0.5), True, p=0.9)]
    (run / "steps.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    (run / "run.json").write_text(json.dumps({"format_version": 3, "cell": "configs/sim.toml"}))
    out = tmp_path / "f.json"
    assert main(["grasp-failures", str(run), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "2 greedy grasps of 2 steps, 1 failed" in text and "at a wall (< 8.3 cm)" in text
    rep = json.loads(out.read_text())[str(run)]
    assert rep["wall_near"] == pytest.approx(0.083) and rep["failures"]["rod"]["at_wall"] == 1
    for argv, expected in ((["--wall-distance", "nan"], "argument --wall-distance: nan is not a finite number > 0"),
                           (["--repeat-radius", "0"], "argument --repeat-radius: 0.0 is not a finite number > 0")):
        with pytest.raises(SystemExit) as e:
            main(["grasp-failures", str(run), *argv])
        assert e.value.code == 2 and expected in capsys.readouterr().err
    (run / "steps.jsonl").write_text(json.dumps({**recs[0], "grasp": {"explored": False}}) + "\n")
    assert main(["grasp-failures", str(run)]) == 2
    assert "do not name the object they went for" in capsys.readouterr().err
