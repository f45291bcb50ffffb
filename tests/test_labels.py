"""The label rules of one step (``tossingbot.learning.labels.label_step``), their settings, and the stored sample."""

import json
from dataclasses import asdict

import numpy as np
import pytest

from planning.ballistics import horizontal_speed_for_landing, plan_release
from tossingbot.cell.config import load_cell
from tossingbot.learning.labels import LabelRules, label_step
from tossingbot.learning.methods import get_method
from tossingbot.learning.replay import ReplayBuffer, Sample


@pytest.fixture(scope="module")
def cell():
    return load_cell()


def _throw(cell, target_box: int):
    rel = plan_release(cell.boxes.targets[target_box], cell.release.c_d, cell.release.c_h, cell.release.gravity)
    return rel, rel.horizontal_speed  # the target's v_hat is the residual method's condition


DEFAULT_RULES = LabelRules()


def _label(cell, rules=DEFAULT_RULES, method="residual", target_box=7, landed_box=1, p_hat=None, speed=1.7,
           explored=False, holding=True, crossing=None):
    rel, c_target = _throw(cell, target_box)
    if p_hat is None and landed_box is not None:
        p_hat = cell.boxes.targets[landed_box] + [0.05, 0.02, 0.0]  # off the box's target point
    return label_step(get_method(method), rules, target_condition=c_target, holding=holding,
                      throw_success=landed_box == target_box, throw_explored=explored, executed_speed=speed,
                      landing_box=landed_box, p_hat=p_hat, targets=cell.boxes.targets,
                      release_position=rel.position, gravity=cell.release.gravity, crossing=crossing), rel, c_target


def test_a_throw_that_missed_into_another_box_is_labelled_at_that_box_and_its_condition(cell):
    labels, rel, c_target = _label(cell)  # thrown at box 7 (outer ring), landed in box 1 (inner ring)
    v_hat_landed = horizontal_speed_for_landing(rel.position, cell.boxes.targets[1], cell.release.gravity)
    assert labels.grasp_label == 0 and labels.throw_label == pytest.approx(1.7 - v_hat_landed)
    assert labels.throw_condition == pytest.approx(v_hat_landed)  # the hindsight label, at the landing's v_hat
    assert labels.grasp_condition == c_target != pytest.approx(v_hat_landed)  # the grasp, at the target's
    np.testing.assert_array_equal(labels.label_point, cell.boxes.targets[1])
    old, _, _ = _label(cell, LabelRules(grasp_condition="landing"))  # what runs before 2026-12-18 stored
    assert old.grasp_condition == old.throw_condition == pytest.approx(v_hat_landed)


def test_a_hit_labels_the_residual_it_was_thrown_with(cell):
    _, c_target = _throw(cell, 7)
    labels, _, _ = _label(cell, landed_box=7, speed=c_target + 0.25)
    assert labels.grasp_label == 1 and labels.throw_label == pytest.approx(0.25)
    assert labels.grasp_condition == labels.throw_condition == pytest.approx(c_target)


def test_a_throw_off_the_boxes_is_not_labelled_without_an_unbiased_estimate_unless_asked_for(cell):
    table = np.array([0.8, -0.1, cell.table_height])
    labels, rel, c_target = _label(cell, landed_box=None, p_hat=table)  # the fall frames saw no crossing
    assert labels.grasp_label == 0 and labels.throw_label is None  # no unbiased landing estimate: no label
    assert labels.throw_condition == labels.grasp_condition == c_target
    np.testing.assert_array_equal(labels.label_point, table)  # still logged
    rest, _, _ = _label(cell, LabelRules(off_box_label="rest"), landed_box=None, p_hat=table)
    v_hat_rest = horizontal_speed_for_landing(rel.position, table, cell.release.gravity)
    assert rest.throw_label == pytest.approx(1.7 - v_hat_rest) and rest.throw_condition == pytest.approx(v_hat_rest)


def test_a_throw_off_the_boxes_can_be_labelled_where_the_fall_frames_saw_it_cross_the_target_height(cell):
    table = np.array([0.8, -0.1, cell.table_height])
    cross = np.array([0.7, -0.08, cell.boxes.targets[7, 2]])  # short of its rest point, as a sliding object is
    rules = LabelRules(off_box_label="crossing")
    labels, rel, _ = _label(cell, rules, landed_box=None, p_hat=table, crossing=cross)
    v_hat_cross = horizontal_speed_for_landing(rel.position, cross, cell.release.gravity)
    assert labels.throw_label == pytest.approx(1.7 - v_hat_cross)
    assert labels.throw_condition == pytest.approx(v_hat_cross)
    np.testing.assert_array_equal(labels.label_point, cross)
    unseen, _, c_target = _label(cell, rules, landed_box=None, p_hat=table)  # the frames never saw it cross
    assert unseen.throw_label is None and unseen.throw_condition == c_target
    np.testing.assert_array_equal(unseen.label_point, table)
    gone, _, _ = _label(cell, rules, landed_box=None, p_hat=None, crossing=cross)  # e.g. rolled off the table
    assert gone.throw_label == pytest.approx(labels.throw_label)
    assert _label(cell, rules, landed_box=None, p_hat=None)[0].label_point is None
    in_box, _, _ = _label(cell, rules, crossing=cross)  # a landing in a box is labelled at that box, as always
    np.testing.assert_array_equal(in_box.label_point, cell.boxes.targets[1])
    assert _label(cell, LabelRules(off_box_label="none"), landed_box=None, p_hat=table,
                  crossing=cross)[0].throw_label is None  # "none" ignores it
    # --landing-estimate crossing: a landing in a box is labelled at its crossing too (a hit's label is then not the
    # residual it was thrown with), at the box's target where the frames saw none
    everywhere = LabelRules(landing_estimate="crossing")
    in_cross = cross + np.array([0.1, 0.3, 0.0])
    hit, _, _ = _label(cell, everywhere, crossing=in_cross)
    np.testing.assert_array_equal(hit.label_point, in_cross)
    assert hit.throw_label == pytest.approx(1.7 - horizontal_speed_for_landing(rel.position, in_cross,
                                                                               cell.release.gravity))
    np.testing.assert_array_equal(_label(cell, everywhere)[0].label_point, cell.boxes.targets[1])


def test_what_carries_no_throw_label(cell):
    for kwargs in ({"holding": False}, {"landed_box": None, "p_hat": None},  # no grasp; landing not seen
                   {"method": "physics"}):  # a method that learns no throw
        labels, _, c_target = _label(cell, **kwargs)
        assert labels.throw_label is None and labels.grasp_condition == labels.throw_condition == c_target
    high = np.array([0.8, -0.1, 1.5])  # higher above the release than it is far: no 45-degree flight reaches it
    labels, _, _ = _label(cell, landed_box=None, p_hat=high, rules=LabelRules(off_box_label="rest"))
    assert labels.throw_label is None and labels.label_point is not None
    regression, rel, _ = _label(cell, method="regression")
    assert regression.throw_label == pytest.approx(1.7)  # the speed itself, conditioned on the landing's distance
    assert regression.throw_condition == pytest.approx(np.linalg.norm(cell.boxes.targets[1, :2] - rel.position[:2]))


def test_an_explored_miss_can_leave_the_grasp_out_of_the_grasp_loss(cell):
    rules = LabelRules(explored_miss_label="none")
    labels, _, _ = _label(cell, rules, explored=True)
    assert labels.grasp_label is None and labels.throw_label is not None  # the residual still learns from it
    assert _label(cell, rules, explored=False)[0].grasp_label == 0  # the network's own miss blames the grasp
    assert _label(cell, explored=True)[0].grasp_label == 0  # the paper's reading, the default
    with pytest.raises(ValueError, match=r"off_box_label must be one of .* got 'floor'"):
        LabelRules(off_box_label="floor")
    with pytest.raises(ValueError, match=r"grasp_condition must be one of .* got 'release'"):
        LabelRules(grasp_condition="release")


def test_samples_store_both_conditions_and_old_ones_load_with_one(tmp_path):
    rng = np.random.default_rng(0)
    color, height = rng.integers(0, 255, (8, 10, 3), dtype=np.uint8), rng.random((8, 10)).astype(np.float32)
    buf = ReplayBuffer(tmp_path)
    a = buf.add(Sample(color, height, 2, 3, 4, 1.63, None, 0.4, throw_condition=1.14))
    b = buf.add(Sample(color, height, 2, 3, 4, 1.63, 1, None))
    again = ReplayBuffer(tmp_path)
    sa, sb = again.get(a), again.get(b)
    assert (sa.condition, sa.throw_condition, sa.grasp_label, sa.throw_conditioned_on) == (1.63, 1.14, None, 1.14)
    assert sb.throw_condition is None and sb.throw_conditioned_on == 1.63
    assert again.stats()["grasp_successes"] == 1
    # an index line written before the field existed: the throw trains at the one condition it was stored with
    lines = (tmp_path / "index.jsonl").read_text().splitlines()
    rec = json.loads(lines[0])
    del rec["throw_condition"]
    (tmp_path / "index.jsonl").write_text("\n".join([json.dumps(rec), *lines[1:]]) + "\n")
    old = ReplayBuffer(tmp_path).get(a)
    assert old.throw_condition is None and old.throw_conditioned_on == 1.63


def test_the_learning_settings_reach_the_run_and_old_runs_resume_with_what_they_trained_with(tmp_path):
    from tossingbot.cli import build_parser
    from tossingbot.cli.run_commands import settings_from_args
    from tossingbot.loop.settings import (
        SETTINGS_ADDED,
        RunSettings,
        fresh_model_config,
        label_rules,
        load_settings,
        save_settings,
        trainer_config,
    )
    from tossingbot.perception.heightmap import HeightmapStats

    today = ["--throw-loss", "grasp-label", "--off-box-label", "rest", "--grasp-condition", "landing",
             "--grasp-symmetry", "none", "--canvas-padding", "zero", "--bn-inference", "train",
             "--explored-miss-label", "none"]
    with pytest.raises(ValueError, match="explored_miss_label 'none' with throw_loss 'grasp-label'"):
        settings_from_args(build_parser().parse_args(["run", *today]))
    s = settings_from_args(build_parser().parse_args(["run", *today[:-2]]))
    assert (s.throw_loss, s.off_box_label, s.grasp_condition, s.grasp_symmetry, s.canvas_padding, s.bn_inference) \
        == ("grasp-label", "rest", "landing", "none", "zero", "train")
    fresh = settings_from_args(build_parser().parse_args(["run"]))
    assert (fresh.throw_loss, fresh.off_box_label, fresh.grasp_condition, fresh.grasp_symmetry,
            fresh.canvas_padding, fresh.bn_inference) == ("all", "none", "target", "half-turn", "floor", "eval")
    # what each setting builds
    stats = HeightmapStats((0.5, 0.5, 0.5), (0.25, 0.25, 0.25), 0.01, 0.02)
    assert fresh_model_config(fresh, stats) == {"num_rotations": 8, "rotation_span": np.pi,
                                                 "pad_values": (-2.0, -2.0, -2.0, -0.5), "condition": "concat"}
    assert fresh_model_config(s, stats) == {"num_rotations": 16, "rotation_span": 2 * np.pi, "pad_values": None,
                                            "condition": "concat"}
    after = settings_from_args(build_parser().parse_args(["run", "--head-condition", "after-norm"]))
    assert fresh_model_config(after, stats)["condition"] == "after-norm"
    pair = RunSettings(grasp_symmetry="pair")
    assert trainer_config(pair).pair_rotations and not trainer_config(fresh).pair_rotations
    assert fresh_model_config(pair, stats)["num_rotations"] == 16
    assert (trainer_config(s).throw_loss, trainer_config(s).bn_inference) == ("grasp-label", "train")
    assert label_rules(s) == LabelRules(off_box_label="rest", grasp_condition="landing")
    for name, bad in (("off_box_label", "floor"), ("grasp_condition", "release"), ("grasp_symmetry", "quarter"),
                      ("canvas_padding", "mean"), ("bn_inference", "batch"), ("head_condition", "film")):
        with pytest.raises(ValueError, match=rf"RunSettings.{name} must be one of .* got '{bad}'"):
            RunSettings(**{name: bad})
    # run.json records them; one written before they existed resumes with the values its run trained with
    save_settings(fresh, tmp_path)
    assert load_settings(tmp_path) == fresh
    old = asdict(fresh)
    for k in ("off_box_label", "grasp_condition", "grasp_symmetry", "canvas_padding", "bn_inference"):
        del old[k]
    (tmp_path / "run.json").write_text(json.dumps({"format_version": 3, **old}))
    back = load_settings(tmp_path)
    assert (back.off_box_label, back.grasp_condition, back.grasp_symmetry, back.canvas_padding, back.bn_inference) \
        == ("rest", "landing", "none", "zero", "eval")
    assert all(getattr(back, k) == SETTINGS_ADDED[k] for k in asdict(fresh) if k not in old)


def test_condition_scaling_cell_maps_the_cell_s_boxes_onto_minus_one_to_one():
    from dataclasses import replace

    from planning.ballistics import plan_release
    from tossingbot.cell.config import load_cell
    from tossingbot.learning.methods import get_method
    from tossingbot.loop.settings import RunSettings, cell_condition_scaling, fresh_model_config
    from tossingbot.perception.heightmap import HeightmapStats

    cell, stats = load_cell(), HeightmapStats((0.5, 0.5, 0.5), (0.25, 0.25, 0.25), 0.01, 0.02)
    rel = cell.release
    for method in ("residual", "regression"):  # v_hat (m/s), or the distance (m)
        releases = [plan_release(p, rel.c_d, rel.c_h, rel.gravity) for p in cell.boxes.targets]
        m = get_method(method)
        values = np.array([m.condition(r.horizontal_speed, float(np.linalg.norm(p[:2] - r.position[:2])))
                           for p, r in zip(cell.boxes.targets, releases, strict=True)])
        off, scale = cell_condition_scaling(method, cell)
        seen = (values - off) / scale
        assert seen.min() == pytest.approx(-1.0) and seen.max() == pytest.approx(1.0), (method, seen)
    assert cell_condition_scaling("residual", cell)[0] == pytest.approx(1.385, abs=0.01)  # 1.14 and 1.63 m/s
    one = replace(cell, boxes=replace(cell.boxes, targets=cell.boxes.targets[:1], yaw=cell.boxes.yaw[:1]))
    off, scale = cell_condition_scaling("residual", one)
    assert scale == 1.0 and off == pytest.approx(1.139, abs=0.01)  # one box: centred only
    s = RunSettings(condition_scaling="cell", head_condition="after-norm")
    got = fresh_model_config(s, stats, cell)
    assert (got["condition_offset"], got["condition_scale"]) == cell_condition_scaling("residual", cell)
    assert "condition_offset" not in fresh_model_config(RunSettings(condition_scaling="none"), stats, cell)
    with pytest.raises(ValueError, match="condition_scaling 'cell' needs the run's cell"):
        fresh_model_config(s, stats)
    with pytest.raises(ValueError, match=r"RunSettings.condition_scaling must be one of .* got 'std'"):
        RunSettings(condition_scaling="std")


@pytest.mark.parametrize("content, match", [(None, r"run.json is missing: .* is not a run directory"),
                                            ("[1, 2]", r"run.json holds a JSON list, not the object of run settings"),
                                            ('{"lr": ', r"run.json is not JSON"),
                                            ('{"format_version": 99}', r"format_version 99 is not one this version")])
def test_a_missing_or_corrupt_run_json_is_named(tmp_path, content, match):
    from tossingbot.loop.settings import load_settings

    if content is not None:
        (tmp_path / "run.json").write_text(content)
    with pytest.raises(ValueError, match=match):
        load_settings(tmp_path)


def test_the_grasp_wrist_setting_reaches_the_loop_and_is_checked():
    from tossingbot.cli import build_parser
    from tossingbot.cli.run_commands import settings_from_args
    from tossingbot.loop.run import loop_config
    from tossingbot.loop.settings import RunSettings

    exact = settings_from_args(build_parser().parse_args(["run", "--grasp-wrist", "exact"]))
    assert loop_config(exact).grasp_wrist == "exact"
    assert loop_config(settings_from_args(build_parser().parse_args(["run"]))).grasp_wrist == "nearest"
    with pytest.raises(ValueError, match=r"RunSettings.grasp_wrist must be one of .* got 'either'"):
        RunSettings(grasp_wrist="either")


def test_the_learning_rates_reach_the_trainer_and_are_checked():
    from tossingbot.cli import build_parser
    from tossingbot.cli.run_commands import relabelled, settings_from_args
    from tossingbot.loop.settings import SETTINGS_ADDED, RunSettings, trainer_config

    s = settings_from_args(build_parser().parse_args(["run", "--lr", "2e-4", "--throw-lr", "1e-3"]))
    assert (trainer_config(s).lr, trainer_config(s).throw_lr) == (2e-4, 1e-3)
    default = trainer_config(settings_from_args(build_parser().parse_args(["run"])))
    assert (default.lr, default.throw_lr) == (1e-4, None)
    assert (SETTINGS_ADDED["lr"], SETTINGS_ADDED["throw_lr"]) == (1e-4, None)  # what every earlier run trained with
    arm, changed = relabelled(RunSettings(), build_parser().parse_args(["run", "--throw-lr", "1e-3"]))
    assert arm.throw_lr == 1e-3 and changed == {"throw_lr": [None, 1e-3]}  # a continued run may change it
    with pytest.raises(ValueError, match=r"throw_lr must be a finite learning rate > 0 .* got -0.001"):
        RunSettings(throw_lr=-1e-3)
    with pytest.raises(ValueError, match=r"TrainerConfig.lr must be finite and >= 0, got inf"):
        RunSettings(lr=float("inf"))
    s = settings_from_args(build_parser().parse_args(["run", "--throw-priority", "10"]))
    assert trainer_config(s).throw_priority == 10.0
    assert default.throw_priority == SETTINGS_ADDED["throw_priority"] == 1.0
    arm, changed = relabelled(RunSettings(), build_parser().parse_args(["run", "--throw-priority", "10"]))
    assert changed == {"throw_priority": [1.0, 10.0]}
    arm, changed = relabelled(RunSettings(), build_parser().parse_args(["run", "--bin-reset", "ungraspable"]))
    assert arm.bin_reset == "ungraspable" and changed == {"bin_reset": ["empty", "ungraspable"]}
    for bad in (-1.0, float("nan")):
        with pytest.raises(ValueError, match=r"throw_priority must be a finite weight >= 0 .* got -1.0|got nan"):
            RunSettings(throw_priority=bad)
