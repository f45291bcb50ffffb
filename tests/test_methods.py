"""The learning methods as registered objects: the paper's four, and a new one added through the registry alone."""

import numpy as np
import pytest
import torch

from tossingbot.cell.config import load_cell
from tossingbot.learning.methods import (
    METHODS,
    Method,
    PhysicsOnly,
    ResidualPhysics,
    get_method,
    register_method,
    registered,
    unregister_method,
)
from tossingbot.loop.config import LoopConfig
from tossingbot.loop.log import read_log
from tossingbot.loop.run_loop import run_loop

from .test_app_throw import cell_with_one_ball, make_loop

SPEED = 1.7  # m/s: the toy method's constant release speed


class FixedSpeed(Method):
    """A toy method: always throws SPEED (explored throws as any method), conditioned on v_hat, trains no throw."""

    name, title = "fixed-speed", "Fixed speed"
    trains_throw = False

    def greedy_speed(self, v_hat, throw_out):
        return SPEED

    def throw_label(self, executed_speed, v_hat_at_landing):
        return None


def test_the_papers_four_methods_are_registered_in_order():
    assert list(METHODS) == ["residual", "physics", "regression", "regression-pop"]
    assert {n: m.title for n, m in METHODS.items()} == {
        "residual": "Residual-physics", "physics": "Physics-only", "regression": "Regression",
        "regression-pop": "Regression-PoP"}
    assert all(get_method(n).name == n for n in METHODS)
    assert [n for n, m in METHODS.items() if m.pretrains] == ["regression-pop"]
    assert [n for n, m in METHODS.items() if not m.trains_throw] == ["physics"]
    assert [n for n, m in METHODS.items() if not m.explores_throws] == ["physics"]


def test_an_unknown_method_is_refused_naming_the_choices():
    with pytest.raises(ValueError, match=r"^unknown method 'nope'; choose one of residual, physics, regression, "
                                         r"regression-pop$"):
        get_method("nope")
    with pytest.raises(ValueError, match="unknown method 'nope'"):
        LoopConfig(method="nope")
    from tossingbot.learning.pretrained import default_weights
    from tossingbot.loop.settings import RunSettings

    with pytest.raises(ValueError, match="unknown method 'nope'"):
        RunSettings(method="nope")
    with pytest.raises(ValueError, match="unknown method 'nope'"):
        default_weights("nope")


@pytest.mark.parametrize("name, v_hat, d, condition", [
    ("residual", 2.0, 0.5, 2.0), ("physics", 2.0, 0.5, 2.0),  # conditioned on v_hat (m/s)
    ("regression", 2.0, 0.5, 0.5), ("regression-pop", 2.0, 0.5, 0.5)])  # on the distance (m)
def test_each_method_conditions_the_network_on_v_hat_or_on_the_distance(name, v_hat, d, condition):
    assert get_method(name).condition(v_hat, d) == condition


@pytest.mark.parametrize("name, expected", [("physics", 2.0), ("residual", 2.3), ("regression", 0.3),
                                            ("regression-pop", 0.3)])
def test_greedy_throw_speed_per_method(name, expected):
    v, explored = get_method(name).throw_speed(2.0, 0.3, 0.0, np.random.default_rng(0), 2.5)
    assert v == pytest.approx(expected) and not explored


def test_greedy_speeds_are_clipped_to_the_feasible_range():
    rng = np.random.default_rng(0)
    assert get_method("residual").throw_speed(2.0, 1.0, 0.0, rng, 2.5) == (2.5, False)
    assert get_method("regression").throw_speed(2.0, -0.4, 0.0, rng, 2.5) == (1e-3, False)


def test_explored_speeds_are_random_positive_and_feasible_and_physics_only_never_explores():
    rng = np.random.default_rng(1)
    vs = [get_method("residual").throw_speed(2.0, 0.0, 1.0, rng, 2.5) for _ in range(100)]
    assert all(e and 0.5 <= v <= 2.5 for v, e in vs) and len({v for v, _ in vs}) == 100
    # Physics-only has no throw to learn: even at epsilon 1 it throws v_hat
    assert all(get_method("physics").throw_speed(2.0, 0.7, 1.0, rng, 2.5) == (2.0, False) for _ in range(20))


@pytest.mark.parametrize("name", ["residual", "regression", "regression-pop"])
def test_a_throw_draws_one_random_number_and_an_explored_one_a_uniform_speed_after_it(name):
    """The loop's rng also chooses grasps and targets: a throw's draws, in this order, decide every later step."""
    rng, ref = np.random.default_rng(7), np.random.default_rng(7)
    get_method(name).throw_speed(2.0, 0.3, 0.0, rng, 2.5)
    ref.random()
    assert rng.bit_generator.state == ref.bit_generator.state
    v, explored = get_method(name).throw_speed(2.0, 0.3, 1.0, rng, 2.5)
    ref.random()
    assert explored and v == ref.uniform(0.5, 2.5)  # (0.2 v_max, v_max]
    assert rng.bit_generator.state == ref.bit_generator.state


def test_physics_only_draws_no_random_number_for_its_throws():
    rng = np.random.default_rng(7)
    before = rng.bit_generator.state
    for eps in (0.0, 0.5, 1.0):
        get_method("physics").throw_speed(2.0, 0.3, eps, rng, 2.5)
    assert rng.bit_generator.state == before


def test_the_run_can_make_every_method_explore_throws_or_none():
    """``throw_exploration`` "epsilon": Physics-only explores as the learning methods do (one draw, then a random
    speed with probability epsilon); "none": no method draws. Physics-only's explored throw still trains nothing."""
    from tossingbot.learning.methods import THROW_EXPLORATIONS

    rng, ref = np.random.default_rng(3), np.random.default_rng(3)
    v, explored = get_method("physics").throw_speed(2.0, 0.7, 1.0, rng, 2.5, explore=THROW_EXPLORATIONS["epsilon"])
    ref.random()
    assert explored and v == ref.uniform(0.5, 2.5)
    assert get_method("physics").throw_speed(2.0, 0.7, 0.0, rng, 2.5, explore=True) == (2.0, False)
    before = rng.bit_generator.state
    for name in METHODS:
        assert get_method(name).throw_speed(2.0, 0.3, 1.0, rng, 2.5, explore=THROW_EXPLORATIONS["none"])[1] is False
    assert rng.bit_generator.state == before  # no method drew
    assert THROW_EXPLORATIONS["method"] is None  # each method's own explores_throws
    assert get_method("physics").throw_label(0.9, 2.0) is None
    with pytest.raises(ValueError, match=r"LoopConfig.throw_exploration must be one of \('method', 'epsilon', "
                                         r"'none'\), got 'always'"):
        LoopConfig(throw_exploration="always")
    from tossingbot.loop.run import loop_config
    from tossingbot.loop.settings import RunSettings

    assert loop_config(RunSettings(method="physics", throw_exploration="epsilon")).throw_exploration == "epsilon"
    assert loop_config(RunSettings()).throw_exploration == "method"
    with pytest.raises(ValueError, match=r"RunSettings.throw_exploration must be one of \('method', 'epsilon', "
                                         r"'none'\), got 'always'"):
        RunSettings(throw_exploration="always")  # refused before anything is built, as from a corrupt run.json


def test_throw_labels_per_method():
    assert get_method("residual").throw_label(2.2, 2.0) == pytest.approx(0.2)  # the residual delta_bar
    assert get_method("regression").throw_label(2.2, 2.0) == pytest.approx(2.2)  # the speed itself
    assert get_method("regression-pop").throw_label(2.2, 2.0) == pytest.approx(2.2)
    assert get_method("physics").throw_label(2.2, 2.0) is None  # Physics-only trains no throw loss
    for m in METHODS.values():
        assert (m.throw_label(2.2, 2.0) is not None) == m.trains_throw


def test_methods_without_a_pre_training_do_nothing_before_a_fresh_run():
    def scenes(n):
        raise AssertionError("a method without a pre-training captured scenes")

    for name in ("residual", "physics", "regression"):
        assert get_method(name).pretrain(None, scenes, None, None) is None


def test_the_registry_refuses_a_duplicate_a_nameless_method_and_a_non_method():
    with pytest.raises(ValueError, match=r"a method named 'residual' is already registered \(ResidualPhysics"):
        register_method(ResidualPhysics())

    class Nameless(PhysicsOnly):
        name = ""

    with pytest.raises(ValueError, match="Nameless has no name"):
        register_method(Nameless())
    with pytest.raises(TypeError, match="needs a Method instance, got 'residual'"):
        register_method("residual")
    with pytest.raises(ValueError, match="unknown method 'fixed-speed'"):
        unregister_method("fixed-speed")
    assert list(METHODS) == ["residual", "physics", "regression", "regression-pop"]


def test_registered_adds_a_method_for_a_with_block_only():
    with registered(FixedSpeed()) as m:
        assert get_method("fixed-speed") is m
        from tossingbot.cli import build_parser
        from tossingbot.cli.run_commands import settings_from_args

        assert settings_from_args(build_parser().parse_args(["run", "--method", "fixed-speed"])).method == "fixed-speed"
    assert "fixed-speed" not in METHODS
    with pytest.raises(SystemExit):  # the CLI's choices are the registry's names
        build_parser().parse_args(["run", "--method", "fixed-speed"])


def test_a_method_registered_through_the_registry_runs_the_loop_and_is_logged_by_name(tmp_path):
    torch.set_num_threads(1)
    cell = load_cell()
    cell_io = cell_with_one_ball(cell)
    with registered(FixedSpeed()):
        loop, owner = make_loop(cell, cell_io, method="fixed-speed")
        try:
            assert SPEED < loop.v_xy_max
            run_loop(loop, 2, 0, tmp_path, checkpoint_every=2)
        finally:
            owner.close()
            cell_io.close()
    assert "fixed-speed" not in METHODS
    records = read_log(tmp_path)
    assert [r["method"] for r in records] == ["fixed-speed", "fixed-speed"]
    first = records[0]
    assert first["grasp_success"] and first["throw"] is not None  # the steered grasp holds the ball
    assert first["throw"]["physics_speed_xy"] != pytest.approx(SPEED)  # so SPEED is the method's, not physics'
    for r in records:
        if r["throw"] is not None:
            assert r["throw"]["speed_xy"] == SPEED and not r["throw"]["explored"]
    stored = owner.replay.get(owner.replay.ids[0])
    assert stored.throw_label is None  # the toy trains no throw
    assert stored.condition == pytest.approx(first["throw"]["physics_speed_xy"])  # conditioned on v_hat
