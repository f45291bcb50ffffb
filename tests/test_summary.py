"""The test-mode summary: throw success by the tracker and by the simulator's truth, and their agreement."""

import pytest

from tossingbot.analysis.summary import AGREEMENT_WARNING, standard_error, success_lines, summarize


def step(k, target, tracked, truth, grasped=True, obj="ball"):
    """A step record as the loop logs it (only the fields the summary reads); tracked/truth: box or None."""
    thrown = grasped and tracked != "no throw"
    return {"step": k, "target_box": target, "grasp_success": grasped,
            "throw_success": thrown and tracked == target,
            "landing": {"box": tracked} if thrown else None,
            "truth": {"box": truth, "object": obj} if thrown else ({"box": None, "object": obj} if grasped else None)}


def test_truth_and_tracker_side_by_side_with_their_agreement():
    # 10 grasps and throws at box 1 and 1 failed grasp; the tracker misjudges step 3 (in box 1, tracked None)
    recs = [step(k, 1, 1, 1) for k in range(6)] + [step(6, 1, None, None), step(7, 1, 0, 0), step(8, 1, 2, 2),
                                                   step(9, 1, 0, 0), step(10, 0, None, None, grasped=False)]
    recs[3] = step(3, 1, None, 1)
    s = summarize(recs)
    assert s["steps"] == 11 and s["judged_throws"] == 10
    assert s["throw_success"] == s["throw_success_tracker"] == pytest.approx(5 / 11)
    assert s["throw_success_truth"] == pytest.approx(6 / 11)
    assert s["throw_success_truth_given_grasp"] == pytest.approx(6 / 10)
    assert s["tracker_agreement"] == pytest.approx(0.9) and s["success_agreement"] == pytest.approx(0.9)
    assert s["tracker_disagreements"] == [{"step": 3, "target_box": 1, "tracked_box": None, "truth_box": 1}]
    assert s["tracker_warning"] and s["tracker_agreement_se"] == pytest.approx((0.9 * 0.1 / 10) ** 0.5)
    assert s["per_object"]["ball"] == {"throws": 10, "throw_success": 0.5, "throw_success_truth": 0.6,
                                       "dropped": None}  # a truth from before it logged the crossing
    assert s["grasps_at_no_object"] is None  # a log from before grasps named their object
    assert s["precisions"] is None  # nor their arithmetic
    mixed = [{**r, "learner": {"precision": p}} for r, p in zip(recs, ["bf16"] * 6 + ["fp32"] * 5, strict=True)]
    assert summarize(mixed)["precisions"] == ["bf16", "fp32"]  # a run resumed on another CPU
    lines = success_lines(s)
    assert lines[0] == "throw success (of steps): tracker 45.5 % (+- 15.0), simulator truth 54.5 % (+- 15.0)"
    assert lines[-1].startswith("WARNING: the landing tracker disagrees with the simulator's truth in 10.0 % of throws")


def test_a_wrong_box_the_success_judgement_shares_still_counts_as_a_disagreement():
    recs = [step(k, 1, 1, 1) for k in range(40)] + [step(40, 1, 0, 2)]  # both say miss, boxes differ
    s = summarize(recs)
    assert s["success_agreement"] == 1.0 and s["tracker_agreement"] == pytest.approx(40 / 41)
    assert s["tracker_agreement"] >= AGREEMENT_WARNING and not s["tracker_warning"]
    assert not any(line.startswith("WARNING") for line in success_lines(s))


def test_per_object_grasp_success_counts_the_failed_grasps_by_what_they_went_for():
    def aimed(k, obj, grasped):
        return {**step(k, 1, 1, 1, grasped=grasped, obj=obj or "ball"), "grasp": {"object": obj}}

    recs = ([aimed(k, "ball", True) for k in range(3)] + [aimed(3, "ball", False)]
            + [aimed(4, "rod", True)] + [aimed(k, "rod", False) for k in (5, 6, 7)] + [aimed(8, None, False)])
    s = summarize(recs)
    assert s["grasps_at_no_object"] == 1
    assert s["per_object"]["ball"]["grasps"] == 4 and s["per_object"]["ball"]["grasp_success"] == 0.75
    assert s["per_object"]["rod"]["grasps"] == 4 and s["per_object"]["rod"]["grasp_success"] == 0.25
    assert s["per_object"]["rod"]["grasp_success_se"] == pytest.approx((0.25 * 0.75 / 4) ** 0.5)
    assert s["per_object"]["rod"]["throws"] == 1 and s["per_object"]["ball"]["throws"] == 3
    never_held = summarize([aimed(0, "cube", False)])["per_object"]["cube"]
    assert never_held["throws"] == 0 and never_held["throw_success"] is None and never_held["grasp_success"] == 0


def test_a_throw_that_never_came_down_through_the_box_tops_counts_as_dropped():
    def thrown(k, crossing):
        r = step(k, 1, None if crossing is None else 1, None if crossing is None else 1, obj="hammer")
        return {**r, "throw": {"speed_xy": 1.5}, "truth": {**r["truth"], "crossing_point": crossing}}

    s = summarize([thrown(0, [1.0, 0.5, 0.0]), thrown(1, None), thrown(2, None), thrown(3, [1.0, 0.4, 0.0])])
    assert s["per_object"]["hammer"]["dropped"] == 2 and s["per_object"]["hammer"]["throws"] == 4


def test_without_truth_a_real_cell_has_the_tracker_only():
    recs = [{**step(k, 0, 0, 0), "truth": None} for k in range(3)]
    s = summarize(recs)
    assert s["throw_success"] == 1.0 and s["throw_success_truth"] is None and s["tracker_agreement"] is None
    assert not s["tracker_warning"] and s["per_object"] == {}


def test_standard_error():
    assert standard_error(0.5, 100) == pytest.approx(0.05)
    assert standard_error(None, 10) is None and standard_error(0.5, 0) is None


def test_mpph_counts_where_the_next_grasp_went_from():
    from tossingbot.bench.mpph import mpph_from_records

    def rec(total, throw=None):
        return {"robot_time": {"total": total, "perception_wall": 0.5, "grasp": 1.0},
                "grasp_success": throw is not None,
                "throw_success": bool(throw), "throw": throw, "wall_time": 2.0}

    rep = mpph_from_records([rec(2.0), rec(5.0, {"next_grasp_from": "return"}), rec(4.0, {"next_grasp_from": "throw"}),
                             rec(6.0, {})])
    t = rep["throw_steps"]
    assert t["count"] == 3 and t["next_grasp_from"] == {"home": 1, "throw": 1, "return": 1}
    assert t["robot_median_s"] == 5.0 and t["robot_mean_s"] == 5.0 and rep["picks"] == 2
