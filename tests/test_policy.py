import numpy as np
import pytest

from tossingbot.learning.exploration import Exploration, choose_grasp, choose_target
from tossingbot.learning.labels import label_grasp


def test_epsilon_anneals_from_half_to_a_tenth():
    e = Exploration(0.5, 0.1, 1000)
    assert e.epsilon(0) == 0.5 and e.epsilon(500) == pytest.approx(0.3) and e.epsilon(5000) == pytest.approx(0.1)
    with pytest.raises(ValueError):
        Exploration(0.1, 0.5, 10)


def test_greedy_grasp_is_the_best_pixel_over_all_rotations():
    q = np.zeros((16, 140, 180))
    q[7, 30, 40] = 0.9
    q[2, 100, 10] = 0.8
    assert choose_grasp(q, 0.0, np.random.default_rng(0)) == (7, 30, 40, False)


def test_exploration_grasps_are_random_and_inside_candidates():
    q = np.zeros((16, 140, 180))
    rng = np.random.default_rng(0)
    cand = np.zeros((140, 180), bool)
    cand[50:60, 70:80] = True
    picks = [choose_grasp(q, 1.0, rng, cand) for _ in range(200)]
    assert all(p[3] and 50 <= p[1] < 60 and 70 <= p[2] < 80 for p in picks)
    assert len({p[0] for p in picks}) == 16


def test_greedy_grasp_skips_infeasible_grasps_and_ignores_an_empty_mask():
    q = np.zeros((16, 140, 180))
    q[7, 30, 40] = 0.9
    q[2, 100, 10] = 0.8
    feasible = np.ones_like(q, bool)
    feasible[7] = False
    assert choose_grasp(q, 0.0, np.random.default_rng(0), feasible) == (2, 100, 10, False)
    assert choose_grasp(q, 0.0, np.random.default_rng(0), np.zeros_like(q, bool)) == (7, 30, 40, False)
    rng = np.random.default_rng(1)
    assert all(choose_grasp(q, 1.0, rng, feasible)[0] != 7 for _ in range(200))
    # exploration on occupied pixels only, still among the feasible grasps; greedy ignores the explore mask
    occupied = np.zeros((140, 180), bool)
    occupied[10:20, 30:40] = True
    picks = [choose_grasp(q, 1.0, rng, feasible, occupied) for _ in range(200)]
    assert all(p[0] != 7 and 10 <= p[1] < 20 and 30 <= p[2] < 40 for p in picks)
    assert choose_grasp(q, 0.0, rng, feasible, occupied) == (2, 100, 10, False)
    assert choose_grasp(q, 1.0, rng, feasible, np.zeros_like(occupied))[0] != 7  # empty: the feasible set


@pytest.mark.parametrize("mode, miss_mode, holding, hit, explored, y", [
    ("throw", "throw", True, True, False, 1),  # a hit is a good grasp
    ("throw", "throw", True, False, False, 0),  # the network's own throw missed: the grasp is blamed
    ("throw", "throw", True, False, True, 0),  # the paper's words: any miss, even at a random speed
    ("throw", "gripper", True, False, True, 1),  # the variant: a random speed's miss falls back on the fingertips
    ("throw", "gripper", False, False, True, 0),
    ("throw", "gripper", True, False, False, 0),  # the variant changes explored throws only
    ("throw", "gripper", True, True, True, 1),
    ("throw", "none", True, False, True, None),  # the variant: a random speed's miss carries no grasp loss
    ("throw", "none", True, False, False, 0),  # ... the network's own misses still do
    ("throw", "none", True, True, True, 1),
    ("throw", "none", False, False, False, 0),
    ("gripper", "none", True, False, True, 1),  # option 1 is the fingertip check whatever the throw
    ("gripper", "throw", True, False, False, 1),  # option 1: holding is success
    ("gripper", "throw", False, False, False, 0),
])
def test_grasp_labels(mode, miss_mode, holding, hit, explored, y):
    assert label_grasp(mode, holding, hit, explored, miss_mode) == y


def test_grasp_label_modes_are_checked():
    with pytest.raises(ValueError, match="'width'"):
        label_grasp("width", True, True)
    with pytest.raises(ValueError, match=r"explored-miss grasp label .* got 'never'"):
        label_grasp("throw", True, True, explored_miss_mode="never")


def test_the_trainer_the_loop_and_the_run_settings_check_the_grasp_label_by_one_rule():
    from tossingbot.learning.learner import TrainerConfig
    from tossingbot.loop.config import LoopConfig
    from tossingbot.loop.settings import RunSettings

    for make in (TrainerConfig, LoopConfig, RunSettings):
        with pytest.raises(ValueError, match=r"^grasp label must be one of \('throw', 'gripper'\), got 'width'$"):
            make(grasp_label="width")


def test_targets_stow_evenly():
    rng = np.random.default_rng(0)
    counts = [0] * 12
    for _ in range(120):
        counts[choose_target(counts, rng)] += 1
    assert counts == [10] * 12


def test_the_explored_miss_label_reaches_the_run_settings_and_is_checked():
    from tossingbot.cli import build_parser
    from tossingbot.cli.run_commands import settings_from_args
    from tossingbot.loop.config import LoopConfig
    from tossingbot.loop.settings import RunSettings

    args = build_parser().parse_args(["run", "--explored-miss-label", "gripper", "--objects", "hammers"])
    assert settings_from_args(args).explored_miss_label == "gripper"
    assert settings_from_args(build_parser().parse_args(["run"])).explored_miss_label == "throw"  # the paper's reading
    with pytest.raises(ValueError, match="got 'gripper-width'"):
        RunSettings(explored_miss_label="gripper-width")
    with pytest.raises(ValueError, match="got 'nope'"):
        LoopConfig(explored_miss_label="nope")


def test_the_throw_loss_setting_reaches_the_run_settings_and_is_checked():
    from tossingbot.cli import build_parser
    from tossingbot.cli.run_commands import settings_from_args
    from tossingbot.loop.settings import RunSettings

    args = build_parser().parse_args(["run", "--throw-loss", "grasp-label"])
    assert settings_from_args(args).throw_loss == "grasp-label"
    assert settings_from_args(build_parser().parse_args(["run"])).throw_loss == "all"  # every labelled throw
    with pytest.raises(ValueError, match=r"throw_loss .* got 'misses'"):
        RunSettings(throw_loss="misses")


def test_the_huber_delta_setting_reaches_the_trainer_and_is_checked():
    from tossingbot.cli import build_parser
    from tossingbot.cli.run_commands import settings_from_args
    from tossingbot.loop.settings import RunSettings

    assert settings_from_args(build_parser().parse_args(["run", "--huber-delta", "0.1"])).huber_delta == 0.1
    assert settings_from_args(build_parser().parse_args(["run"])).huber_delta == 1.0
    for bad in (0.0, -0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match=rf"huber_delta must be a finite speed > 0 m/s, got {bad!r}"):
            RunSettings(huber_delta=bad)


def test_the_landing_estimate_setting_reaches_the_loop_and_is_checked():
    from tossingbot.cli import build_parser
    from tossingbot.cli.run_commands import settings_from_args
    from tossingbot.loop.config import LoopConfig
    from tossingbot.loop.settings import RunSettings

    args = build_parser().parse_args(["run", "--landing-estimate", "rest"])
    assert settings_from_args(args).landing_estimate == "rest"
    assert settings_from_args(build_parser().parse_args(["run"])).landing_estimate == "box"  # the paper's
    with pytest.raises(ValueError, match=r"landing_estimate must be one of .* got 'floor'"):
        RunSettings(landing_estimate="floor")
    with pytest.raises(ValueError, match=r"landing_estimate must be one of .* got 'floor'"):
        LoopConfig(landing_estimate="floor")


def test_a_run_saved_before_the_throw_loss_setting_resumes_with_the_loss_it_trained_with(tmp_path):
    import json
    from dataclasses import asdict

    from tossingbot.loop.settings import RunSettings, load_settings, save_settings

    old = asdict(RunSettings(method="regression-pop"))
    del old["throw_loss"], old["huber_delta"], old["landing_estimate"], old["updates_per_step"]
    (tmp_path / "run.json").write_text(json.dumps(old))
    assert load_settings(tmp_path).throw_loss == "all" and load_settings(tmp_path).method == "regression-pop"
    assert load_settings(tmp_path).huber_delta == 1.0  # the delta every run before the setting trained with
    assert load_settings(tmp_path).landing_estimate == "rest"  # and the landing point
    save_settings(RunSettings(throw_loss="grasp-label"), tmp_path)
    assert load_settings(tmp_path).throw_loss == "grasp-label"  # a recorded setting resumes as recorded


def test_run_json_records_its_format_version_and_refuses_a_newer_one(tmp_path):
    import json

    import pytest

    from tossingbot.loop.settings import RUN_FORMAT_VERSION, RunSettings, load_settings, save_settings

    save_settings(RunSettings(method="physics"), tmp_path)
    saved = json.loads((tmp_path / "run.json").read_text())
    assert saved["format_version"] == RUN_FORMAT_VERSION
    assert load_settings(tmp_path).method == "physics"
    saved["format_version"] = RUN_FORMAT_VERSION + 1
    (tmp_path / "run.json").write_text(json.dumps(saved))
    with pytest.raises(ValueError, match="format_version"):
        load_settings(tmp_path)
    (tmp_path / "run.json").write_text("{not json")
    with pytest.raises(ValueError, match="not JSON"):
        load_settings(tmp_path)
