"""One full step of Algorithm 1 through the throw: grasp, throw, fall frames, landing, labels.

The real cell, model owner, tracker and loop; only the grasp map is steered (to the ball's centre pixel,
as a trained model would), so the test reaches the throwing half of the step deterministically.
"""

import tempfile

import numpy as np
import pytest
import torch

from tossingbot.cell.config import load_cell
from tossingbot.cell.sim_io import SimCellIO
from tossingbot.learning.exploration import NO_EXPLORATION
from tossingbot.learning.learner import Learner, TrainerConfig
from tossingbot.learning.model import build_model
from tossingbot.learning.owner import ModelOwner
from tossingbot.learning.replay import ReplayBuffer
from tossingbot.loop.config import LoopConfig
from tossingbot.loop.pick_and_throw import PickAndThrow
from tossingbot.perception.landing import LandingTracker


class SteeredOwner(ModelOwner):
    """The real model owner whose grasp map is replaced by a peak at the highest heightmap pixel (the ball's top)."""

    throw_offset = 0.0  # m/s added to the throwing head's output (a residual method throws that much faster)

    def infer(self, color, height, condition):
        grasp, throw = super().infer(color, height, condition)
        throw = throw + self.throw_offset
        inner = height[10:-10, 10:-10]  # the wall tops show at the heightmap's edges
        i, j = np.add(np.unravel_index(int(np.argmax(inner)), inner.shape), 10)
        grasp = np.zeros_like(grasp)
        grasp[0, i, j] = 1.0
        return grasp, throw


def cell_with_one_ball(cell, xy=(0.05, -0.5)) -> SimCellIO:
    """The simulated cell with a single ball lying at ``xy`` (m) in the bin."""
    cell_io = SimCellIO(cell, seed=3, objects=["ball"], n_objects=1)
    cell_io.sim_cell.clear_objects()
    cell_io.sim_cell.place_object("ball", xy)
    return cell_io


class UnsureOwner(SteeredOwner):
    """A network that sees nothing it would grasp: the same low success probability everywhere."""

    probability = 0.05

    def infer(self, color, height, condition):
        grasp, throw = super().infer(color, height, condition)
        return np.full_like(grasp, self.probability), throw


def make_loop(cell, cell_io, method="residual", owner_cls=None, **cfg):
    model = build_model("cpu", width=0.0625, seed=0)
    learner = Learner(model, lambda c, h: np.concatenate([c.transpose(2, 0, 1) / 255.0, h[None]]).astype(np.float32),
                      TrainerConfig())
    owner = (owner_cls or SteeredOwner)(learner, ReplayBuffer(tempfile.mkdtemp()), train=False)
    loop = PickAndThrow(cell_io, cell, owner, LandingTracker.from_cell(cell, cell_io.overhead),
                        LoopConfig(method=method, exploration=NO_EXPLORATION, **cfg), seed=0,
                        theta_of_rotation=model.config.angle, n_rotations=model.config.num_rotations)
    return loop, owner


@pytest.fixture(scope="module")
def step_result():
    torch.set_num_threads(1)
    cell = load_cell()
    cell_io = cell_with_one_ball(cell)
    loop, owner = make_loop(cell, cell_io)
    try:
        q_before, t_before = np.array(cell_io.robot.getActualQ()), cell_io.now()
        decision = loop.decide(0)
        # deciding moves nothing and takes no robot time: Algorithm 1's choices are made before any motion
        assert np.array_equal(np.array(cell_io.robot.getActualQ()), q_before) and cell_io.now() == t_before
        assert decision.heightmap.height.shape == cell.workspace.shape
        rec, sample = loop.execute(decision)
        q_after = np.array(cell_io.robot.getActualQ())
    finally:
        owner.close()
        cell_io.close()
    return cell, rec, sample, q_after


def test_the_ball_is_grasped_thrown_and_tracked_into_the_target_box(step_result):
    cell, rec, _, q_after = step_result
    assert rec.error is None and rec.grasp_success
    # a fresh Residual-physics model (zero residual, no exploration) throws exactly v_hat
    assert rec.throw["speed_xy"] == pytest.approx(rec.throw["physics_speed_xy"])
    assert rec.truth["box"] == rec.target_box  # the simulator's truth: the ball is in the commanded box
    assert rec.landing["box"] == rec.target_box and rec.throw_success
    assert np.linalg.norm(np.subtract(rec.landing["p_hat"][:2], rec.truth["rest_point"][:2])) < 0.05
    assert rec.truth["object"] == "ball" and np.linalg.norm(rec.truth["grasp_in_object"]) < 0.02  # inside the ball
    # where it went on the ball as the ball lay before the grasp: the same point, within the lift's slip
    assert np.linalg.norm(np.subtract(rec.grasp["aim"]["in_object"], rec.truth["grasp_in_object"])) < 0.02
    assert {"throw", "return", "grasp", "total"} <= set(rec.robot_time)
    np.testing.assert_allclose(q_after, cell.home, atol=0.02)  # the arm is home, out of the side camera's view


def test_the_stored_sample_carries_both_labels(step_result):
    cell, rec, sample, _ = step_result
    assert sample.grasp_label == 1  # supervised by the throw's success
    # the label's landing point is the landed box's target (the paper's estimate, the default), so a hit at
    # the physics speed teaches the residual it threw: 0
    np.testing.assert_allclose(rec.landing["label_point"], cell.boxes.targets[rec.target_box])
    assert sample.throw_label == pytest.approx(rec.throw["speed_xy"] - rec.throw["physics_speed_xy"], abs=1e-9)


def test_a_throw_that_lands_off_the_boxes_is_labelled_where_the_fall_frames_saw_it_cross_the_target_height():
    """``off_box_label`` "crossing": a ball thrown 0.5 m/s too fast flies past the boxes and rolls off the table
    (the overhead camera never sees it come to rest); its label is computed where the fall frames saw it come
    down through the target height, past the target, at that point's v_hat."""
    torch.set_num_threads(1)
    cell = load_cell()
    cell_io = cell_with_one_ball(cell)
    loop, owner = make_loop(cell, cell_io, off_box_label="crossing")
    owner.throw_offset = 0.5
    try:
        rec, sample = loop.execute(loop.decide(0))
    finally:
        owner.close()
        cell_io.close()
    assert rec.grasp_success and rec.truth["box"] is None and rec.landing["box"] is None
    assert rec.landing["p_hat"] is None  # not seen at rest
    target, cross = cell.boxes.targets[rec.target_box], np.array(rec.landing["crossing"])
    assert cross[2] == target[2]
    along = target[:2] / np.linalg.norm(target[:2])  # outward, towards the target
    assert along @ cross[:2] > along @ target[:2] + 0.15  # past the target box (0.25 m by 0.15 m)
    np.testing.assert_allclose(rec.landing["label_point"], cross)
    np.testing.assert_allclose(rec.truth["crossing_point"][:2], cross[:2], atol=0.05)  # the simulator's crossing
    assert min(abs(rec.grasp["executed_theta"] - rec.grasp["theta"] - d) for d in (0.0, np.pi)) < 1e-9
    # the hindsight label: conditioned on the crossing's v_hat, far past the target's, and for a ball, whose flight
    # the ballistic model predicts well, a residual near 0 (a rest-point estimate would be metres off)
    assert sample.throw_condition > rec.throw["physics_speed_xy"] + 0.3
    assert sample.throw_label == pytest.approx(rec.throw["speed_xy"] - sample.throw_condition)
    assert abs(sample.throw_label) < 0.15


def test_the_bin_is_reset_after_a_run_of_failed_grasps():
    """An object where no grasp can reach it (a far corner) would stall the loop: it resets the bin."""
    cell = load_cell()
    cell_io = cell_with_one_ball(cell, (0.44, -0.84))
    loop, owner = make_loop(cell, cell_io, reset_after_failures=2)
    try:
        assert not loop.grasps.feasible(loop.capture()[1])[:, 0:12, -12:].any()  # nothing graspable in the corner
        loop.failures_in_a_row = 1
        first, _ = loop.step(0)
        assert not first.reset and not first.grasp_success and loop.failures_in_a_row == 2
        second, _ = loop.step(1)
        assert second.reset and len(cell_io.sim_cell.objects) == 1
        (body,) = cell_io.sim_cell.objects
        assert np.linalg.norm(cell_io.sim_cell.object_pose(body)[0][:2] - [0.44, -0.84]) > 0.05  # a fresh drop
    finally:
        owner.close()
        cell_io.close()


def test_the_bin_is_reset_after_greedy_grasps_the_network_itself_gave_no_chance():
    """``reset_below_probability``: failed greedy grasps at a predicted success below it count apart from the
    failures (20 by default); ``reset_after_hopeless`` of them in a row reset the bin at the next decision."""
    cell = load_cell()
    cell_io = cell_with_one_ball(cell, (0.44, -0.84))
    loop, owner = make_loop(cell, cell_io, owner_cls=UnsureOwner, reset_below_probability=0.1,
                            reset_after_hopeless=2)
    try:
        loop.hopeless_in_a_row = 1
        first, _ = loop.step(0)
        assert first.grasp["probability"] == pytest.approx(0.05) and not first.grasp_success and not first.reset
        assert (loop.failures_in_a_row, loop.hopeless_in_a_row) == (1, 2)
        assert loop.resume_state(1)["hopeless_in_a_row"] == 2  # a resumed run keeps counting
        second, _ = loop.step(1)
        assert second.reset and (loop.failures_in_a_row, loop.hopeless_in_a_row) == (1, 1)  # counted from the reset
    finally:
        owner.close()
        cell_io.close()
    with pytest.raises(ValueError, match=r"reset_below_probability .*\[0, 1\).*got 1"):
        LoopConfig(reset_below_probability=1)
    with pytest.raises(ValueError, match=r"reset_after_hopeless must be an integer >= 1.*got 0"):
        LoopConfig(reset_after_hopeless=0)


def test_a_bin_with_nothing_graspable_is_reset_at_the_decision_with_bin_reset_ungraspable():
    """``bin_reset`` "ungraspable": a heightmap with no executable grasp on anything above the floor (a cube in a
    far corner, beyond the arm's top-down reach) refills the bin at once, and the decision is made on the fresh
    heightmap; with "empty" (the default) the loop grasps at the floor."""
    cell = load_cell()
    for rule in ("empty", "ungraspable"):
        cell_io = SimCellIO(cell, seed=3, objects=["cube"], n_objects=1)
        cell_io.sim_cell.clear_objects()
        cell_io.sim_cell.place_object("cube", (0.42, -0.82))
        loop, owner = make_loop(cell, cell_io, bin_reset=rule)
        try:
            assert not loop.grasps.graspable(loop.capture().height)
            dec = loop.decide(0)
            (body,) = cell_io.sim_cell.objects
            moved = np.linalg.norm(cell_io.sim_cell.object_pose(body)[0][:2] - [0.42, -0.82]) > 0.05
            assert dec.reset == moved == (rule == "ungraspable")
            assert loop.grasps.graspable(dec.heightmap.height) == (rule == "ungraspable")  # a fresh drop
            if rule == "ungraspable":
                assert dec.heightmap.height[dec.row, dec.col] > 0.01  # the grasp goes for the ball
        finally:
            owner.close()
            cell_io.close()
    with pytest.raises(ValueError, match=r"bin_reset must be one of \('empty', 'ungraspable', 'hopeless'\), got "):
        LoopConfig(bin_reset="never")


def test_a_bin_the_network_gives_up_on_is_reset_before_a_grasp_with_bin_reset_hopeless():
    """``bin_reset`` "hopeless": when the network's best executable grasp is below ``reset_below_probability`` the
    bin is refilled at the decision, before any grasp is spent; a network sure of a grasp (the steered one, 1.0 at
    the ball) grasps as before."""
    cell = load_cell()
    for owner_cls, refilled in ((UnsureOwner, True), (SteeredOwner, False)):
        cell_io = cell_with_one_ball(cell, (0.05, -0.5))
        loop, owner = make_loop(cell, cell_io, owner_cls=owner_cls, reset_below_probability=0.1, bin_reset="hopeless")
        try:
            dec = loop.decide(0)
            (body,) = cell_io.sim_cell.objects
            moved = np.linalg.norm(cell_io.sim_cell.object_pose(body)[0][:2] - [0.05, -0.5]) > 0.05
            assert dec.reset == moved == refilled
        finally:
            owner.close()
            cell_io.close()


def test_a_ball_still_rolling_at_the_capture_is_waited_for_with_still_scene_wait():
    """``still_scene`` "wait": a second heightmap ``still_interval`` s after the first; a ball rolling between them
    is waited for, and the grasp is chosen on where it came to rest (the steered network grasps the highest pixel:
    the ball's top); in a still bin the first heightmap stands and no settling time is logged."""
    import pybullet as p

    from tossingbot.perception.heightmap import pixel_to_point

    cell = load_cell()
    for speed in (0.0, 0.3):
        cell_io = cell_with_one_ball(cell, (0.0, -0.5))
        loop, owner = make_loop(cell, cell_io, still_scene="wait")
        try:
            (ball,) = cell_io.sim_cell.objects
            p.resetBaseVelocity(ball, [speed, 0.0, 0.0], [0.0, -speed / 0.02, 0.0],
                                physicsClientId=cell_io.sim_cell.client)  # rolling along +x
            dec = loop.decide(0)
            rest = cell_io.sim_cell.object_pose(ball)[0]
            chosen = pixel_to_point(loop.spec, dec.row, dec.col)
            assert np.linalg.norm(chosen[:2] - rest[:2]) < 0.02  # the grasp goes where the ball is now
            assert (dec.settle_wait > 0) == (speed > 0)
            if speed > 0:
                assert rest[0] > 0.03  # it rolled on after the first capture
        finally:
            owner.close()
            cell_io.close()
    with pytest.raises(ValueError, match=r"still_scene must be one of \('off', 'wait'\), got 'yes'"):
        LoopConfig(still_scene="yes")
    with pytest.raises(ValueError, match=r"still_interval must be a time in \(0, 10\] s, got 0"):
        LoopConfig(still_interval=0)


class StallingRobot:
    """Fault injection: the real simulated robot, except that the first servo stream stalls."""

    def __init__(self, robot):
        self._robot, self.stalled = robot, False

    def __getattr__(self, name):
        return getattr(self._robot, name)

    def servoJ(self, *args):
        if not self.stalled:
            from drivers.interface import DeadlineMissed

            self.stalled = True
            raise DeadlineMissed("stream stalled (injected)")
        return self._robot.servoJ(*args)


def test_a_driver_fault_during_the_grasp_is_logged_and_not_learned_from():
    cell = load_cell()
    cell_io = cell_with_one_ball(cell)
    cell_io.robot = StallingRobot(cell_io.robot)
    loop, owner = make_loop(cell, cell_io)
    try:
        rec, sample = loop.step(0)
        assert "grasp failed: stream stalled (injected)" in rec.error and not rec.grasp_success
        assert sample is None  # the grasp was never tried: its pixel gets no failure label
        rec, sample = loop.step(1)  # the loop carries on: the next step grasps and throws the ball
        assert rec.error is None and rec.grasp_success and sample is not None
    finally:
        owner.close()
        cell_io.close()


def test_a_protective_stop_mid_throw_is_recovered_and_not_learned_from(monkeypatch):
    import tossingbot.loop.pick_and_throw as pt

    cell = load_cell()
    cell_io = cell_with_one_ball(cell)
    throwing = {"on": False, "ticks": 0, "release": None}
    plan_throw = pt.plan_throw

    def planned(*args, **kwargs):
        plan = plan_throw(*args, **kwargs)
        throwing.update(on=True, release=plan.trajectory.events["release"])
        return plan

    class StopMidThrow:
        """The real simulated robot, stopped by its controller halfway to the release of the first throw."""

        def __init__(self, robot):
            self._robot = robot

        def __getattr__(self, name):
            return getattr(self._robot, name)

        def servoJ(self, *args):
            if throwing["on"]:
                throwing["ticks"] += 1
                if throwing["ticks"] == throwing["release"] // 2:
                    throwing["on"] = False
                    self._robot.triggerProtectiveStop()
            return self._robot.servoJ(*args)

    monkeypatch.setattr(pt, "plan_throw", planned)
    cell_io.robot = StopMidThrow(cell_io.robot)
    loop, owner = make_loop(cell, cell_io)
    try:
        rec, sample = loop.step(0)
        assert rec.grasp_success and rec.error.startswith("throw failed") and rec.throw["driver_fault"]
        assert sample is None  # the grasp held and the throw never ended: neither head gets a label from it
        assert not cell_io.robot.isProtectiveStopped() and not cell_io.gripper.is_holding()
        rec, _ = loop.step(1)  # the loop carries on
        assert rec.error is None
    finally:
        owner.close()
        cell_io.close()


def test_a_grasp_that_failed_is_not_repeated_on_an_unchanged_scene():
    from tossingbot.loop.config import LoopConfig
    from tossingbot.loop.grasp_space import scene_changed

    cell = load_cell()
    cell_io = cell_with_one_ball(cell)
    loop, owner = make_loop(cell, cell_io)
    try:
        height = loop.capture().height
        assert loop.grasps.untried(height).all()
        loop.grasps.failed_here, loop.grasps._failed_height = [(3, 70, 90)], height.copy()
        m = loop.grasps.untried(height)
        assert not m[3, 68:73, 88:93].any() and m[3, 67, 90] and m[2, 70, 90]  # only near it, at that angle
        moved = height.copy()
        moved[:20, :20] += 0.05  # 400 pixels 5 cm higher: the scene changed, every grasp may be tried again
        assert scene_changed(height, moved, LoopConfig()) and loop.grasps.untried(moved).all()
        assert loop.grasps.failed_here == []
    finally:
        owner.close()
        cell_io.close()


def test_the_coupled_fingers_centre_an_off_centre_ball():
    """An RG2's fingers are coupled: a grasp 2 cm beside the ball's centre (along the closing axis) pushes the
    ball to the middle; both fingers stop at the same opening, the ball centred between the fingertips."""
    from planning.grasp import plan_grasp

    cell = load_cell()
    cell_io = cell_with_one_ball(cell, xy=(0.0, -0.5))
    loop, owner = make_loop(cell, cell_io)
    try:
        ball = cell_io.sim_cell.objects_in_workspace()[0]
        start, _ = cell_io.sim_cell.object_pose(ball)
        x = start + np.array([0.02, 0.0, 0.0])  # the fingers close along x (theta 0)
        gp = plan_grasp(loop.arm, cell.limits, np.array(cell_io.robot.getTargetQ()), x, 0.0, dt=cell.dt,
                        ik_seed=cell.grasp_seed)
        loop._execute(gp.trajectory, {"gripper_close_command": lambda: cell_io.gripper.close(blocking=False)})
        cell_io.wait(0.1)
        assert cell_io.gripper.is_holding()
        left, right = cell_io.sim_cell.finger_openings()
        assert left == pytest.approx(right, abs=1e-3) and left + right == pytest.approx(0.04, abs=2e-3)
        held, _ = cell_io.sim_cell.object_pose(ball)
        tcp = np.array(cell_io.robot.getActualTCPPose()[:3])
        assert np.linalg.norm(held - tcp) < 3e-3  # centred on the TCP, lifted with it
        assert held[0] - start[0] == pytest.approx(0.02, abs=3e-3)  # pushed 2 cm to the middle
    finally:
        owner.close()
        cell_io.close()
