"""`tossingbot throw-labels`: the residual labels a run's throws carried, hits and misses apart."""

import json

import numpy as np
import pytest

from planning.ballistics import landing_point, plan_release
from tossingbot.analysis.throw_labels import (
    format_throw_labels,
    labels_by_grasp,
    labels_by_target,
    throw_label_report,
    throw_labels,
)
from tossingbot.cell.config import DEFAULT_CELL, load_cell
from tossingbot.cli import main


@pytest.fixture(scope="module")
def cell_():
    return load_cell()


def throw(cell, k: int, box: int, offset: float, lack: float, hit: bool, explored: bool = False) -> dict:
    """Step ``k``: a throw at v_hat + ``offset`` into ``box`` that lands where a point mass thrown ``lack`` m/s
    slower than executed lands (its residual label is ``lack``)."""
    rel = plan_release(cell.boxes.targets[box], cell.release.c_d, cell.release.c_h, cell.release.gravity)
    v = rel.horizontal_speed + offset
    u = rel.velocity[:2] / np.linalg.norm(rel.velocity[:2])
    vh = v - lack
    p = landing_point(rel.position, [vh * u[0], vh * u[1], vh], float(cell.boxes.targets[box][2]),
                      cell.release.gravity)
    return {"step": k, "method": "residual", "target_box": box, "grasp": {"explored": False}, "grasp_success": True,
            "throw": {"speed_xy": v, "physics_speed_xy": rel.horizontal_speed, "explored": explored},
            "landing": {"p_hat": p.tolist()}, "throw_success": hit}


def log(cell) -> list[dict]:
    return [throw(cell, 0, 0, 0.1, -0.05, True), throw(cell, 1, 3, 0.1, -0.07, True),
            throw(cell, 2, 5, 0.1, 0.6, False), throw(cell, 3, 1, 0.9, 0.9, False, explored=True),
            {"step": 4, "method": "residual", "target_box": 2, "grasp": {"explored": False}, "grasp_success": False,
             "throw": None, "landing": None, "throw_success": False},
            throw(cell, 5, 2, 0.2, 0.1, True) | {"landing": {"p_hat": None}}]  # landing not seen: no label


def test_labels_are_split_by_hits_and_misses_and_the_offset_counts_greedy_throws_only(cell_):
    (w,) = throw_labels(log(cell_), cell_.boxes.targets, cell_.release.c_d, cell_.release.c_h,
                        cell_.release.gravity, window=10)
    assert (w.first, w.last, w.throws, w.hits) == (0, 5, 4, 2)
    assert w.label_hits_median == pytest.approx(-0.06, abs=1e-6)
    assert w.label_misses_median == pytest.approx(0.75, abs=1e-6)  # the explored miss's label counts
    # the misses' shortfall, from the closed form of a 45-degree flight: 2 vh^2 (d + h) = g d^2
    p = cell_.boxes.targets[5]
    rel = plan_release(p, cell_.release.c_d, cell_.release.c_h, cell_.release.gravity)
    g, h, vh = cell_.release.gravity, rel.position[2] - p[2], rel.horizontal_speed + 0.1 - 0.6  # step 2
    d = (vh ** 2 + np.sqrt(vh ** 4 + 2 * g * vh ** 2 * h)) / g
    short = np.linalg.norm(p[:2] - rel.position[:2]) - d
    assert w.misses_short_median == pytest.approx(short / 2, abs=1e-6)  # and step 3 landed on the target: 0
    assert w.greedy_throws == 3 and w.greedy_offset_mean == pytest.approx(0.1)  # the explored throw does not
    # the landing error is the speed physics would have needed to land there, against the target's
    assert w.greedy_landing_error_median == pytest.approx(0.17, abs=1e-6)  # of 0.15, 0.17, 0.5: |offset - label|


def test_a_window_must_hold_a_step_and_a_box_must_exist(cell_):
    args = (cell_.boxes.targets, cell_.release.c_d, cell_.release.c_h, cell_.release.gravity)
    with pytest.raises(ValueError, match="window must be >= 1"):
        throw_labels(log(cell_), *args, window=0)
    bad = [throw(cell_, 0, 0, 0.0, 0.0, True) | {"target_box": 40}]
    with pytest.raises(ValueError, match="target_box 40 is not one of the cell's 12 boxes"):
        throw_labels(bad, *args)


def test_the_command_reads_the_runs_cell_and_writes_json(tmp_path, cell_, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.json").write_text(json.dumps({"cell": str(DEFAULT_CELL)}))
    (run / "steps.jsonl").write_text("".join(json.dumps(r) + "\n" for r in log(cell_)))
    out = tmp_path / "labels.json"
    assert main(["throw-labels", str(run), "--window", "3", "--json", str(out)]) == 0
    rep = json.loads(out.read_text())[str(run)]
    assert rep["steps"] == 6 and [w["throws"] for w in rep["windows"]] == [3, 1]
    assert "residual labels" in capsys.readouterr().out
    assert main(["throw-labels", str(run), "--grasps-from", "1", "--grasps-until", "2", "--json", str(out)]) == 0
    rep = json.loads(out.read_text())[str(run)]
    assert (rep["by_grasp_from_step"], rep["by_grasp_until_step"]) == (1, 2)
    assert main(["throw-labels", str(run), "--grasps-from", "3", "--grasps-until", "2"]) == 2  # named, not a crash
    (run / "run.json").unlink()
    assert main(["throw-labels", str(run)]) == 2  # no run.json: the error names it


def test_the_label_is_computed_at_the_logged_label_point(cell_):
    """Runs from 2026-12-13 on log the point their label used (the landed box's target); older logs have p_hat only."""
    args = (cell_.boxes.targets, cell_.release.c_d, cell_.release.c_h, cell_.release.gravity)
    r = throw(cell_, 0, 4, 0.05, -0.08, True)
    r["landing"] = {"p_hat": [9.0, 9.0, -0.2], "label_point": r["landing"]["p_hat"]}  # p_hat far off: not used
    (w,) = throw_labels([r], *args, window=10)
    assert w.label_hits_median == pytest.approx(-0.08, abs=1e-6)


def test_labels_by_grasp_bin_the_throws_by_the_grasps_distance_from_the_centre_of_mass(cell_):
    args = (cell_.boxes.targets, cell_.release.c_d, cell_.release.c_h, cell_.release.gravity)
    com = np.array([0.10, 0.0, 0.0])

    def at(k, x, lack, hit, explored=False):
        return throw(cell_, k, 2, 0.02, lack, hit, explored) | {"truth": {"object": "hammer",
                                                                          "grasp_in_object": [x, 0.0, 0.01]}}

    recs = [at(0, 0.11, -0.05, True), at(1, 0.12, -0.07, True), at(2, 0.09, 0.5, False),  # 1-2 cm from it
            at(3, 0.02, 0.7, False), at(4, 0.03, 0.6, False, explored=True),  # 7-8 cm: physics lands them short
            throw(cell_, 5, 2, 0.0, 0.0, True) | {"truth": {"object": "part.urdf", "grasp_in_object": [0, 0, 0]}}]
    near, far = labels_by_grasp(recs, *args, {"hammer": com}, edges=(0.0, 0.03, 0.10))
    assert (near.object, near.near, near.far, near.throws) == ("hammer", 0.0, 0.03, 3)
    assert near.hit_rate == pytest.approx(2 / 3) and near.label_hits_median == pytest.approx(-0.06, abs=1e-6)
    assert near.label_misses_median == pytest.approx(0.5, abs=1e-6) and near.greedy_offset_mean == pytest.approx(0.02)
    assert (far.near, far.far, far.throws, far.hit_rate) == (0.03, 0.10, 2, 0.0)
    assert far.label_misses_median == pytest.approx(0.65, abs=1e-6)
    assert far.greedy_offset_mean == pytest.approx(0.02)  # the explored throw is no greedy offset
    with pytest.raises(ValueError, match=r"grasp bin edges must be >= 0 m and increasing, got \[0.0, 0.0\]"):
        labels_by_grasp(recs, *args, {"hammer": com}, edges=(0.0, 0.0))


def test_a_signed_axis_tells_the_two_sides_of_the_centre_of_mass_apart(cell_, tmp_path, capsys):
    """Two grasps 5 cm from the centre of mass, one each side along the object's x axis, whose throws need
    opposite residuals: the distance table pools them, the table along x keeps them apart."""
    args = (cell_.boxes.targets, cell_.release.c_d, cell_.release.c_h, cell_.release.gravity)
    com = np.array([0.10, 0.0, 0.0])

    def at(k, x, lack):
        true = throw(cell_, k, 2, 0.0, lack, True)["landing"]["p_hat"]
        return throw(cell_, k, 2, 0.0, lack, True) | {"truth": {"object": "hammer", "grasp_in_object": [x, 0.0, 0.0],
                                                                "crossing_point": true}}

    recs = [at(0, 0.05, 0.2), at(1, 0.05, 0.2), at(2, 0.15, -0.2), at(3, 0.15, -0.2)]
    (pooled,) = labels_by_grasp(recs, *args, {"hammer": com})
    assert (pooled.near, pooled.far, pooled.throws) == (0.03, 0.06, 4)
    assert pooled.label_true_mean == pytest.approx(0.0, abs=1e-6)  # the two sides cancel
    handle, head = labels_by_grasp(recs, *args, {"hammer": com}, axis=0)
    assert (handle.near, handle.far, handle.throws) == (-0.06, -0.03, 2) and (head.near, head.far) == (0.03, 0.06)
    assert handle.label_true_mean == pytest.approx(0.2, abs=1e-6)
    assert head.label_true_mean == pytest.approx(-0.2, abs=1e-6)
    with pytest.raises(ValueError, match=r"grasp axis must be None \(distance\) or 0, 1, 2"):
        labels_by_grasp(recs, *args, {"hammer": com}, axis=3)
    with pytest.raises(ValueError, match=r"grasp bin edges must be increasing, got \[0.0, -0.1\]"):
        labels_by_grasp(recs, *args, {"hammer": com}, edges=(0.0, -0.1), axis=0)
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.json").write_text(json.dumps({"cell": str(DEFAULT_CELL)}))
    (run / "steps.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    out = tmp_path / "labels.json"
    assert main(["throw-labels", str(run), "--grasp-axis", "x", "--json", str(out)]) == 0
    assert "offset along the object's x axis" in capsys.readouterr().out
    rep = json.loads(out.read_text())[str(run)]
    assert rep["grasp_axis"] == "x" and [b["throws"] for b in rep["by_grasp_axis"]] == [2, 2]
    assert main(["throw-labels", str(run), "--json", str(out)]) == 0
    assert "by_grasp_axis" not in json.loads(out.read_text())[str(run)]  # only when asked


def test_the_true_landing_error_is_measured_at_the_simulators_crossing_not_the_label_point(cell_):
    """A hit labelled at its box's target has landing error 0 at the label point; at the simulator's true crossing
    (``truth.crossing_point``) it has the speed physics would have needed there. Per window and per grasp bin."""
    args = (cell_.boxes.targets, cell_.release.c_d, cell_.release.c_h, cell_.release.gravity)

    def hit(k, offset, lack, x):
        true = throw(cell_, k, 6, offset, lack, True)["landing"]["p_hat"]  # where it really came down
        r = throw(cell_, k, 6, offset, offset, True)  # labelled at the target: label = offset, error 0
        return r | {"truth": {"object": "hammer", "grasp_in_object": [x, 0.0, 0.0], "crossing_point": true}}

    recs = [hit(0, 0.10, 0.04, 0.01), hit(1, 0.10, 0.02, 0.01), hit(2, 0.30, 0.10, 0.08),
            throw(cell_, 3, 6, 0.1, 0.1, True) | {"truth": {"object": "hammer", "grasp_in_object": [0.08, 0, 0]}}]
    (w,) = throw_labels(recs, *args, window=10)
    assert w.greedy_landing_error_median == pytest.approx(0.0, abs=1e-6)
    # |v_hat(crossing) - v_hat(target)| = |offset - lack|: 0.06, 0.08, 0.20; the throw without a crossing left out
    assert w.greedy_true_throws == 3 and w.greedy_true_landing_error_median == pytest.approx(0.08, abs=1e-6)
    near, far = labels_by_grasp(recs, *args, {"hammer": np.zeros(3)}, edges=(0.0, 0.03, 0.10))
    assert (near.greedy_true_throws, far.greedy_true_throws, far.throws) == (2, 1, 2)
    assert near.greedy_true_landing_error_median == pytest.approx(0.07, abs=1e-6)
    assert far.greedy_true_landing_error_median == pytest.approx(0.20, abs=1e-6)


def test_the_bins_average_the_labels_a_default_run_trains_on_and_those_the_true_crossing_gives(cell_):
    """label_in_box_mean: throws the detector saw in a box, at that box's target (off-box throws carry no label by
    default); label_true_mean: v - v_hat(true crossing) of every throw with a crossing, off-box ones included."""
    args = (cell_.boxes.targets, cell_.release.c_d, cell_.release.c_h, cell_.release.gravity)

    def at(k, offset, lack, box, x):
        r = throw(cell_, k, 6, offset, lack, box == 6)
        crossing = r["landing"]["p_hat"]  # where it came down, lacking `lack` m/s
        return r | {"landing": {"p_hat": crossing, "box": box},
                    "truth": {"object": "hammer", "grasp_in_object": [x, 0.0, 0.0], "crossing_point": crossing}}

    recs = [at(0, 0.10, 0.12, 6, 0.01), at(1, 0.10, 0.08, 6, 0.02),  # near hits, labelled at box 6's target
            at(2, 0.10, 0.50, None, 0.08), at(3, 0.10, 0.70, None, 0.09), at(4, 0.20, 0.25, 6, 0.07)]  # far
    near, far = labels_by_grasp(recs, *args, {"hammer": np.zeros(3)}, edges=(0.0, 0.03, 0.10))
    assert (near.in_box, near.true_labels, far.in_box, far.true_labels) == (2, 2, 1, 3)
    assert near.label_in_box_mean == pytest.approx(0.10, abs=1e-6)  # the offsets: a hit's label at its target
    assert near.label_true_mean == pytest.approx(0.10, abs=1e-6)  # (0.12 + 0.08) / 2
    assert far.label_in_box_mean == pytest.approx(0.20, abs=1e-6)  # only the throw that landed in a box
    assert far.label_true_mean == pytest.approx((0.50 + 0.70 + 0.25) / 3, abs=1e-6)  # the off-box ones too
    assert far.label_true_se == pytest.approx(np.std([0.50, 0.70, 0.25], ddof=1) / np.sqrt(3), abs=1e-6)
    assert far.label_in_box_se is None  # one throw


def test_the_grasp_table_counts_the_steps_from_its_first_to_its_last(cell_):
    recs = [throw(cell_, k, 2, 0.0, 0.1, True) | {"truth": {"object": "hammer", "grasp_in_object": [0, 0, 0]}}
            for k in range(6)]
    rep = throw_label_report(recs, cell_, window=10, first_step=1, last_step=3)
    assert [b["throws"] for b in rep["by_grasp"]] == [3]  # steps 1, 2, 3
    assert "steps 1-3:" in format_throw_labels("run", rep)
    assert [b["throws"] for b in throw_label_report(recs, cell_, first_step=4)["by_grasp"]] == [2]  # 4, 5
    with pytest.raises(ValueError, match="the grasp table's last step 0 is before its first 1"):
        throw_label_report(recs, cell_, first_step=1, last_step=0)


def test_a_urdf_objects_grasps_are_binned_from_its_centre_of_mass(cell_):
    recs = [throw(cell_, k, 2, 0.0, 0.1, True) | {"truth": {"object": "/objects/mug.urdf",
                                                            "grasp_in_object": [0.01 + 0.07 * (k % 2), 0, 0]}}
            for k in range(4)]
    rep = throw_label_report(recs, cell_, window=10)
    assert [(b["object"], b["throws"]) for b in rep["by_grasp"]] == [("/objects/mug.urdf", 2)] * 2


def test_the_target_table_counts_greedy_throws_and_the_long_and_short_misses_off_the_boxes(cell_):
    """By target box: greedy throws only; the true label at the crossing; off-box misses by the side they came
    down on (a long one past the far boxes carries no label by default)."""
    args = (cell_.boxes.targets, cell_.release.c_d, cell_.release.c_h, cell_.release.gravity)

    def at(k, box, offset, lack, rest_box, explored=False):
        r = throw(cell_, k, box, offset, lack, rest_box == box, explored)
        return r | {"truth": {"box": rest_box, "crossing_point": r["landing"]["p_hat"]}}

    recs = [at(0, 7, 0.20, 0.05, 7), at(1, 7, 0.20, -0.30, None), at(2, 7, 0.20, 0.10, 7),  # a long miss
            at(3, 7, 0.20, 0.60, None), at(4, 7, 0.90, -0.50, None, explored=True),  # a short one; explored
            at(5, 1, 0.00, 0.50, None) | {"truth": {"box": None}},  # nothing seen of where it came down
            at(6, 1, 0.00, 0.00, 1)]
    far, near = sorted(labels_by_target(recs, *args), key=lambda b: -b.box)
    assert (far.box, far.throws, far.off_box_long, far.off_box_short, far.true_labels) == (7, 4, 1, 1, 4)
    assert far.hit_rate == pytest.approx(0.5) and far.greedy_offset_mean == pytest.approx(0.20)
    assert far.label_true_median == pytest.approx(0.075, abs=1e-6)  # of -0.30, 0.05, 0.10, 0.60
    assert (near.box, near.throws, near.off_box_long, near.off_box_short, near.true_labels) == (1, 2, 0, 0, 1)
    rep = throw_label_report(recs, cell_, window=10)
    assert [b["box"] for b in rep["by_target"]] == [1, 7]
    assert "greedy throws by target box" in format_throw_labels("run", rep)


def test_without_the_simulators_truth_the_target_table_reads_the_trackers_landing(cell_):
    args = (cell_.boxes.targets, cell_.release.c_d, cell_.release.c_h, cell_.release.gravity)
    long_miss = throw(cell_, 0, 7, 0.2, -0.3, False)
    long_miss["landing"]["box"] = None
    hit = throw(cell_, 1, 7, 0.2, 0.2, True)
    hit["landing"]["box"] = 7
    (row,) = labels_by_target([long_miss, hit], *args)
    assert (row.throws, row.off_box_long, row.off_box_short, row.true_labels) == (2, 1, 0, 0)
    assert row.label_true_median is None
