"""Algorithm 1's overlap: a throw's landing tracked during the next step (``PickAndThrow.execute_step``) gives
the landing tracked at once, costs the throw's step no landing wait, is finished before a refill removes its
object, and a checkpoint taken meanwhile resumes at the throw's step; the next decision begun on the way home
is the one made at home (the same heightmap, the same draws in the same order)."""

import numpy as np
import pytest
import torch

from tests.test_app_throw import make_loop
from tossingbot.cell.config import load_cell
from tossingbot.cell.sim_io import SimCellIO


def cell_with_balls(cell, spots) -> SimCellIO:
    cell_io = SimCellIO(cell, seed=3, objects=["ball"], n_objects=1)
    cell_io.sim_cell.clear_objects()
    for xy in spots:
        cell_io.sim_cell.place_object("ball", xy)
    return cell_io


def two_steps(overlap: bool, ahead: bool = False):
    """Two balls; step 0 throws one, step 1 the other: with ``overlap`` step 0's landing is tracked during step 1;
    with ``ahead`` step 1's decision begins on step 0's way home. Also returns step 1's decision, the heightmap
    captured at home before it, and the generator's state after it."""
    torch.set_num_threads(1)
    cell = load_cell()
    cell_io = cell_with_balls(cell, [(0.05, -0.5), (-0.2, -0.65)])
    loop, owner = make_loop(cell, cell_io, decide="ahead" if ahead else "home")
    try:
        dec0 = loop.decide(0)
        first = loop.execute_step(dec0, track_now=not overlap, decide_next=1)
        pending_state = loop.resume_state(1)
        at_home = loop.capture()
        dec1 = loop.decide(1)
        rng_after = loop.rng.bit_generator.state
        second = loop.execute_step(dec1, track_now=True)
    finally:
        owner.close()
        cell_io.close()
    return first, second, pending_state, dec0, dec1, at_home, rng_after


@pytest.fixture(scope="module")
def runs():
    return two_steps(overlap=False), two_steps(overlap=True)


def test_the_landing_tracked_during_the_next_step_is_the_one_tracked_at_once(runs):
    (w_first, w_second, *_), (o_first, o_second, *_) = runs
    assert len(w_first) == 1 and len(w_second) == 1  # waiting: each step finishes in its own call
    assert o_first == [] and [r.step for r, _ in o_second] == [0, 1]  # overlapped: step 0 finishes during step 1
    wait0, over0 = w_first[0][0], o_second[0][0]
    assert wait0.grasp_success and over0.grasp_success and wait0.truth["box"] == wait0.target_box
    assert over0.landing["box"] == wait0.landing["box"] == over0.truth["box"] == over0.target_box
    assert over0.landing["source"] == wait0.landing["source"]
    np.testing.assert_allclose(over0.landing["p_hat"], wait0.landing["p_hat"], atol=0.01)
    np.testing.assert_allclose(over0.truth["rest_point"], wait0.truth["rest_point"], atol=0.01)
    assert w_first[0][1].grasp_label == o_second[0][1].grasp_label == 1
    assert o_second[0][1].throw_label == pytest.approx(w_first[0][1].throw_label)
    # the overlapped throw's step ends with the arm home: no wait for the fall frames and the rest (a ball that
    # lands in a box: the fall frames end while the arm returns; then at least the settle's 0.3 s)
    assert over0.robot_time["total"] <= wait0.robot_time["total"] - 0.3 + 1e-6
    assert over0.robot_time["return"] <= wait0.robot_time["return"] - 0.3 + 1e-6
    assert over0.robot_time["throw"] == pytest.approx(wait0.robot_time["throw"])


def test_a_checkpoint_taken_while_a_landing_is_tracked_resumes_at_that_step(runs):
    (_, _, waited_state, *_), (_, _, pending_state, dec0, *_) = runs
    assert waited_state["step"] == 1  # nothing pending: the next step
    assert pending_state["step"] == 0 and pending_state["rng"] == dec0.resume_state["rng"]
    assert pending_state["failures_in_a_row"] == 0


def test_a_refill_waits_for_the_pending_landing_first():
    """One ball: after its throw the bin is empty, so the next decision refills it, but only once the landing
    of the thrown ball (which the refill removes) has been tracked."""
    torch.set_num_threads(1)
    cell = load_cell()
    cell_io = cell_with_balls(cell, [(0.05, -0.5)])
    loop, owner = make_loop(cell, cell_io)
    try:
        assert loop.execute_step(loop.decide(0)) == []
        dec1 = loop.decide(1)
        assert dec1.reset and dec1.landing_wait > 0
        (rec0, sample0), (rec1, _) = loop.execute_step(dec1, track_now=True)
        assert loop.finish() == []
    finally:
        owner.close()
        cell_io.close()
    assert rec0.step == 0 and rec0.landing["box"] == rec0.truth["box"] == rec0.target_box and sample0 is not None
    assert rec1.reset and rec1.robot_time["landing_wait"] == pytest.approx(dec1.landing_wait)
    assert rec1.robot_time["total"] >= dec1.landing_wait


def test_the_decision_begun_on_the_way_home_is_the_one_made_at_home(runs):
    _, (_, o_second, _, _, home_dec1, _, home_rng) = runs
    _, second, _, _, dec1, at_home, rng_after = two_steps(overlap=True, ahead=True)
    assert home_dec1.ahead_wall is None and dec1.ahead_wall is not None  # captured ahead, inferred meanwhile
    # the arm was out of the side camera's view at the capture and nothing moved since: the heightmap at home
    np.testing.assert_array_equal(dec1.heightmap.height, at_home.height)
    np.testing.assert_array_equal(dec1.heightmap.color, at_home.color)
    np.testing.assert_array_equal(dec1.heightmap.height, home_dec1.heightmap.height)
    for key in ("target_box", "rotation", "row", "col", "explored", "condition"):
        assert getattr(dec1, key) == getattr(home_dec1, key), key
    np.testing.assert_array_equal(dec1.grasp_prob, home_dec1.grasp_prob)
    assert rng_after == home_rng  # the same draws, in the same order
    assert [r.step for r, _ in second] == [0, 1] and second[1][0].grasp == o_second[1][0].grasp
    # the robot waited only for what the motion after the capture did not cover
    assert dec1.perception_wall <= home_dec1.perception_wall + 0.5 and dec1.perception_wall >= 0
    assert second[1][0].robot_time["perception_ahead_wall"] == pytest.approx(dec1.ahead_wall)


def test_a_throw_whose_next_decision_began_during_it_goes_straight_to_the_next_grasp():
    torch.set_num_threads(1)
    cell = load_cell()
    cell_io = cell_with_balls(cell, [(0.05, -0.5), (-0.2, -0.65)])
    loop, owner = make_loop(cell, cell_io, decide="direct")
    loop.box_counts = [1] * len(cell.boxes.targets)
    loop.box_counts[9] = 0  # the target: a box whose throw leaves the side camera's view before it ends
    try:
        dec0 = loop.decide(0)
        assert dec0.target_box == 9
        assert loop.execute_step(dec0, decide_next=1) == []  # its landing is tracked during step 1
        at_throw_end = np.array(cell_io.robot.getTargetQ())
        assert np.abs(at_throw_end - np.asarray(cell.home)).max() > 0.1  # the arm did not go home
        dec1 = loop.decide(1)
        assert dec1.ahead_wall is not None  # the decision begun during the throw was taken up
        done = loop.execute_step(dec1, track_now=True)
    finally:
        owner.close()
        cell_io.close()
    (rec0, _), (rec1, _) = done
    assert rec0.robot_time["return"] == 0.0 and rec0.error is None
    assert rec0.landing["box"] == rec0.truth["box"] == 9  # the fall was filmed during the next grasp
    assert rec1.error is None and rec1.grasp_success  # planned and grasped from where the throw ended


def test_a_throw_whose_way_home_starts_in_view_turns_from_it_to_the_next_grasp():
    """Box 0: the arm comes back into the side camera's view only on its way home, so the next decision begins
    there; ``decision_latency`` later the way home hands over, moving, to the next grasp."""
    torch.set_num_threads(1)
    cell = load_cell()
    cell_io = cell_with_balls(cell, [(0.05, -0.5), (-0.2, -0.65)])
    loop, owner = make_loop(cell, cell_io, decide="direct")
    loop.box_counts = [1] * len(cell.boxes.targets)
    loop.box_counts[0] = 0
    try:
        dec0 = loop.decide(0)
        assert dec0.target_box == 0
        assert loop.execute_step(dec0, decide_next=1) == []
        assert loop.moving is not None  # handed over moving: the way home ended before home
        q_turn, qd_turn, _ = loop.moving
        assert np.abs(qd_turn).max() > 0.2 and np.abs(q_turn - np.asarray(cell.home)).max() > 0.05
        assert cell_io.now() - loop.ahead.pending.robot_t0 == pytest.approx(loop.cfg.decision_latency, abs=0.003)
        dec1 = loop.decide(1)
        assert dec1.ahead_wall is not None
        done = loop.execute_step(dec1, track_now=True)
    finally:
        owner.close()
        cell_io.close()
    (rec0, _), (rec1, _) = done
    assert rec0.throw["next_grasp_from"] == "return" and rec0.error is None
    assert 0 < rec0.robot_time["return"] < 1.0
    assert rec0.landing["box"] == rec0.truth["box"] == 0  # the fall was filmed during the next grasp
    assert rec1.error is None and rec1.grasp_success  # planned from the moving state and streamed on from it
    assert loop.moving is None
