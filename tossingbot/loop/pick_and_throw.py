"""Algorithm 1: the self-supervised pick-and-throw loop, ``PickAndThrow``.

Each step: capture the side RGB-D image -> heightmap; pick the target box (stow evenly) and the
physics estimate v_hat for it; infer grasp and throw maps (every rotation of the model) from the model owner; choose a
grasp epsilon-greedily and execute the grasping primitive; if the fingers hold something, choose the
release speed (method-dependent, epsilon-greedy), execute the throwing primitive, let the object land,
and track the landing from the overhead camera's before/after images; label the step and hand its sample to the
model owner, which stores it in the replay buffer and trains in parallel (a process, or a thread:
``RunSettings.learner``). The bin is refilled when empty. ``decide`` makes the choices (nothing moves), ``execute``
carries them out; ``tossingbot.loop.run_loop`` runs the steps one after another.

Robot time (the simulated clock, or the real robot's) is logged per phase for MPPH.

As in Algorithm 1, the landing of a throw is tracked while the next step goes on (``LoopConfig.landing``
"overlap", ``execute_step``): the throw's step ends once the arm is home; its fall frames are taken, and the
object's rest awaited (``tossingbot.loop.landing_watch``), during the next step's decision and grasp (the simulator
films inside the control loop), and the throw's record and sample are finished before that step throws or refills
the bin. ``execute`` (and ``step``) still track a step's own landing before returning. With ``LoopConfig.decide``
"ahead" the next step's decision begins during the motion (``tossingbot.loop.decide_ahead``); with "direct" the
arm goes on to the next grasp from where it is once that decision is made: from the throw's end, or, turning, from
its way home (the return's stream handed over moving to the grasp's, ``moving``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict

import numpy as np

from drivers import profile
from drivers.interface import DriverError, ProtectiveStop
from drivers.streaming import StreamLimits
from planning.errors import PlanningError
from planning.grasp import plan_grasp, plan_transfer
from planning.release import optimal_release
from planning.segments import ruckig_brake
from planning.throw import plan_throw
from planning.trajectory import JointTrajectory, from_second_sample
from tossingbot.cell.arm import cell_arm, throw_input
from tossingbot.cell.config import Cell
from tossingbot.cell.io import CellIO
from tossingbot.learning.exploration import choose_grasp, choose_target
from tossingbot.learning.labels import label_step
from tossingbot.learning.methods import THROW_EXPLORATIONS, get_method
from tossingbot.learning.owner import ModelOwner
from tossingbot.learning.replay import Sample
from tossingbot.learning.rotations import rotation_angle
from tossingbot.loop.config import LoopConfig
from tossingbot.loop.decide_ahead import DecideAhead
from tossingbot.loop.grasp_space import GraspSpace, scene_changed
from tossingbot.loop.landing_watch import LandingWatch
from tossingbot.loop.motion import recover, stream
from tossingbot.loop.records import Decision, StepRecord
from tossingbot.perception.arm_view import BinView
from tossingbot.perception.heightmap import Heightmap, HeightmapSpec, heightmap_from_rgbd
from tossingbot.perception.landing import Landing, during_times, flight_time

TABLE_CLEARANCE = 0.03  # m the TCP must keep above the table during a throw


class PickAndThrow:
    """The loop, for any cell IO (simulated or real) and any method."""

    def __init__(self, cell_io: CellIO, cell: Cell, owner: ModelOwner, tracker, cfg: LoopConfig, seed: int = 0,
                 theta_of_rotation=None, n_rotations: int = 16, paired_rotations: bool = False):
        """``theta_of_rotation(r)``: the gripper angle (rad) of the model's rotation r of ``n_rotations`` (default:
        16 over 2 pi); ``paired_rotations``: rotations whose angles differ by pi are one grasp (a model trained
        with ``TrainerConfig.pair_rotations``): a failed grasp rules out both on the same scene."""
        self.cell_io, self.cell, self.owner, self.tracker, self.cfg = cell_io, cell, owner, tracker, cfg
        self.method = get_method(cfg.method)
        self.arm = cell_arm(cell)
        self.rng = np.random.default_rng(seed)
        self.spec = HeightmapSpec.from_workspace(cell.workspace)
        self.release_cfg = optimal_release(self.arm, cell.release.c_d, cell.release.c_h, cell.limits,
                                           cell.release.velocity_margin)
        self.v_xy_max = self.release_cfg.max_speed / np.sqrt(2.0)
        self.box_counts = [0] * len(cell.boxes.targets)
        self.failures_in_a_row = 0
        self.hopeless_in_a_row = 0  # failed greedy grasps in a row below cfg.reset_below_probability
        self.last_grasp_view: dict | None = None  # the latest step's heightmap, affordance and grasp (for plots)
        self.theta_of_rotation = theta_of_rotation or (lambda r: rotation_angle(r, n_rotations))  # the model's angles
        self.grasps = GraspSpace(cell, self.arm, self.spec, cfg,
                                 np.array([self.theta_of_rotation(r) for r in range(n_rotations)]), paired_rotations)
        self.thetas = self.grasps.thetas
        lim = cell.limits
        self.stream_limits = StreamLimits(lim.position_min, lim.position_max, lim.velocity)
        snapshot = getattr(cell_io.overhead, "snapshot", None)  # the simulator's lazy frames
        self._fall_frame = snapshot if cfg.fall_frames == "snapshot" and snapshot is not None else cell_io.overhead.read
        # a step whose landing is still tracked (execute_step): (its suspended _step, its LandingWatch, its Decision)
        self._pending: tuple | None = None
        ws = cell.workspace
        self.view = BinView(self.arm, cell_io.side_pose, cell_io.side.intrinsics, ws.x, ws.y, ws.z_bottom)
        self.ahead = DecideAhead(self)  # the next step's decision begun during this one's motion (execute_step)
        self._finished: list[tuple[StepRecord, Sample | None]] = []  # steps finished meanwhile, oldest first
        # (q, qd, qdd) of the last target a stream handed over moving (the turn to the next grasp): the next motion
        # is planned from it and streamed on from there (``_execute``), else the arm is braked (``_come_to_rest``)
        self.moving: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        # called after each refill of the bin, before the new scene is captured (test mode's online learning puts
        # the network back as it was: ``ModelOwner.restore``)
        self.on_refill: Callable[[], None] | None = None

    def _execute(self, traj: JointTrajectory, actions: dict, after_tick=None, hand_over=None) -> float:
        """Stream a trajectory (``tossingbot.loop.motion.stream``); returns the robot time it took (s). Where the
        arm is ``moving``, ``traj`` must be planned from that state: it is streamed on from its second sample."""
        start_velocity, moving, self.moving = None, self.moving, None
        if moving is not None:
            q, qd, _ = moving
            gap = max(float(np.max(np.abs(traj.q[0] - q))), float(np.max(np.abs(traj.qd[0] - qd))))
            if gap > 1e-6:
                raise RuntimeError(f"the arm is moving, and the motion to stream was not planned from its state "
                                   f"(off by {gap:.3g} rad or rad/s)")
            traj, start_velocity = from_second_sample(traj), qd
        return stream(self.cell_io, traj, self.stream_limits, actions, after_tick, hand_over, start_velocity)

    def _start_state(self) -> tuple:
        """Where the next motion is planned from: (q, qd, qdd) where the arm is ``moving``, else (the robot's
        target joints, None, None): at rest."""
        if self.moving is not None:
            return self.moving
        return np.array(self.cell_io.robot.getTargetQ()), None, None

    def _come_to_rest(self) -> None:
        """Brake the arm where it is ``moving`` (jerk-limited, Ruckig); nothing to do at rest."""
        if self.moving is not None:
            q, qd, qdd = self.moving
            with profile.section("planning"):
                brake = ruckig_brake(q, qd, qdd, self.cell.limits, self.cell.dt)
            self._execute(brake, {})

    def _turn(self, back: JointTrajectory, overlap: bool):
        """The ``hand_over`` of the way home ``back`` that turns to the next grasp (``LoopConfig.decide``
        "direct", a cell whose clock waits for its commands): at the first tick ``decision_latency`` after the next
        decision's capture, unless the bin would be refilled first; None where the loop does not turn."""
        cfg, cell_io = self.cfg, self.cell_io
        if not overlap or cfg.decide != "direct" or cell_io.realtime:
            return None

        def hand_over(k: int) -> bool:
            pending = self.ahead.pending
            if pending is None or cell_io.now() - pending.robot_t0 < cfg.decision_latency - 1e-9:
                return False
            if cell_io.will_reset(self._reset_due()) is not False:
                return False
            self.moving = (back.q[k].copy(), back.qd[k].copy(), back.qdd[k].copy())
            return True

        return hand_over

    def _recover(self) -> None:
        recover(self.cell_io.robot)

    def _go_home(self, t_phase: dict, ahead: int | None = None) -> None:
        try:
            t0 = self.cell_io.now()
            q0 = np.array(self.cell_io.robot.getTargetQ())
            with profile.section("planning"):
                home = plan_transfer(q0, self.cell.home, self.cell.limits, self.cell.dt)
            self._execute(home, {}, after_tick=self.ahead.after_tick(home.q, ahead))
            t_phase["return"] = self.cell_io.now() - t0
        except (PlanningError, DriverError):
            self._recover()

    def capture(self) -> Heightmap:
        """The side camera's heightmap of the bin, now."""
        return capture_heightmap(self.cell_io, self.spec)

    def _look(self, condition) -> tuple:
        """Capture the heightmap and infer the network's maps at the physics ``condition``: (heightmap, grasp
        maps, throw output)."""
        with profile.section("capture"):
            hm = self.capture()
        with profile.section("infer"):
            grasp_prob, throw_out = self.owner.infer(hm.color, hm.height, condition)
        return hm, grasp_prob, throw_out

    def decide(self, k: int, epsilon_step: int | None = None) -> Decision:
        """Algorithm 1's choices for step ``k``, before anything moves: refill the bin if it is empty, capture the
        heightmap, choose the target box and its physics condition, infer the maps and choose a grasp (with
        ``cfg.bin_reset`` "ungraspable", a heightmap with nothing graspable refills the bin and is taken again; with
        "hopeless", one where the network's best grasp is below ``cfg.reset_below_probability``).
        ``epsilon_step``: the step of the exploration schedule (default ``k``; an actor of ``run --actors N``
        passes the run's steps so far)."""
        w0 = time.perf_counter()
        cfg, cell_io = self.cfg, self.cell_io
        state = {"rng": self.rng.bit_generator.state, "failures_in_a_row": self.failures_in_a_row,
                 "hopeless_in_a_row": self.hopeless_in_a_row}
        eps = cfg.exploration.epsilon(k if epsilon_step is None else epsilon_step)
        waited = [0.0]  # robot time finishing an earlier landing before a refill removes its object

        def finish_landing() -> None:
            waited[0] += self._finish_landing()

        # the paper resets the bin when it is empty; like the authors' code (VPG), also after a run of failures,
        # when what is left lies where the primitive cannot grasp it (a far corner, against a wall)
        reset = self._refill(self._reset_due(), finish_landing)
        t_start = cell_io.now()
        w_perc = time.perf_counter()
        ahead = self.ahead.take(k, reset)
        if ahead is None:
            self._come_to_rest()  # turned toward a grasp this decision does not make
        rng, ahead_wall = self.rng, None
        if ahead is None and cfg.decide == "direct" and not self.view.clear(np.array(cell_io.robot.getTargetQ())):
            self._go_home({})  # the arm stayed where a throw ended, in the side camera's view
        if ahead is None:
            box, p, rel, condition = self.choose_target(rng)
            hm, grasp_prob, throw_out = self._look(condition)
            # the robot waits for perception and inference: wall time on this machine (the simulated clock stands
            # still)
            perception_wall = time.perf_counter() - w_perc
        else:  # captured and inferred while the arm came home: the robot waits for what that motion did not cover
            hm, (box, p, rel, condition), rng = ahead.heightmap, ahead.target, ahead.rng
            with profile.section("infer_wait"):
                (grasp_prob, throw_out), w_done = ahead.inference.result()
            ahead_wall = w_done - ahead.wall_t0
            perception_wall = max(0.0, ahead_wall - (t_start - ahead.robot_t0)) + (time.perf_counter() - w_perc)
        settle_wait = 0.0
        if cfg.still_scene == "wait":
            t_capture = t_start if ahead is None else ahead.robot_t0
            w_still = time.perf_counter()
            hm, maps, settle_wait = self._still(hm, (grasp_prob, throw_out), condition, t_capture)
            grasp_prob, throw_out = maps
            perception_wall += time.perf_counter() - w_still
        feasible = self.grasps.feasible(hm.height)
        if (cfg.bin_reset == "ungraspable" and not self.grasps.graspable(hm.height, feasible)) or \
                (cfg.bin_reset == "hopeless" and self._hopeless(grasp_prob, feasible, hm.height)):
            # nothing the fingers can reach is left (it lies against a wall or in a corner), or nothing the network
            # would grasp: refill now, rather than spend grasps on the floor until the failures' reset
            reset = self._refill(True, finish_landing)
            if reset:
                self._come_to_rest()  # as after a refill at the top: the arm may have turned toward this grasp
                if not self.view.clear(np.array(cell_io.robot.getTargetQ())):
                    self._go_home({})
                w_again = time.perf_counter()
                t_start = cell_io.now()
                hm, grasp_prob, throw_out = self._look(condition)
                perception_wall += time.perf_counter() - w_again
                feasible = self.grasps.feasible(hm.height)
        if not np.all(np.isfinite(grasp_prob)):  # a diverged network: nothing moves on its maps
            raise ValueError(f"step {k}: the network's grasp maps have {int((~np.isfinite(grasp_prob)).sum())}"
                                     f" non-finite values (NaN or inf): its weights have diverged; nothing moved")
        if len(grasp_prob) != len(self.thetas):
            raise ValueError(f"the model inferred {len(grasp_prob)} rotations; the loop was built for "
                             f"{len(self.thetas)} (pass n_rotations and theta_of_rotation of the model)")
        with profile.section("choose"):
            r, i, j, g_explored = choose_grasp(grasp_prob, eps, rng, feasible & self.grasps.untried(hm.height),
                                               hm.height > cfg.explore_min_height)
        if rng is not self.rng:
            self.rng.bit_generator.state = rng.bit_generator.state  # the draws made ahead, in decide's order
        x = self.grasps.position(hm.height, i, j)
        return Decision(step=k, epsilon=eps, reset=reset, heightmap=hm, target_box=box, target=p, release=rel,
                        condition=condition, grasp_prob=grasp_prob, throw_out=throw_out, rotation=r, row=i, col=j,
                        theta=float(self.thetas[r]), position=x, explored=g_explored, robot_t0=t_start, wall_t0=w0,
                        perception_wall=perception_wall, landing_wait=waited[0], resume_state=state,
                        ahead_wall=ahead_wall, settle_wait=settle_wait)

    def _still(self, hm: Heightmap, maps: tuple, condition, t_capture: float) -> tuple[Heightmap, tuple, float]:
        """``LoopConfig.still_scene`` "wait": ``hm`` (captured at robot time ``t_capture``, s) and its inferred
        ``maps`` if a heightmap taken ``still_interval`` s after it shows the same scene; else, once two heightmaps
        ``still_interval`` apart agree (or ``still_timeout`` s have passed), the last one and its maps at
        ``condition``. Returns (heightmap, maps, robot time waited after the scene was seen moving, s). With the arm
        in the side camera's view (a throw to a near box ends there) the check is skipped."""
        cfg, cell_io = self.cfg, self.cell_io
        if not self.view.clear(np.array(cell_io.robot.getActualQ())):
            return hm, maps, 0.0
        left = cfg.still_interval - (cell_io.now() - t_capture)
        if left > 0:
            self._come_to_rest()  # an arm turned toward this grasp on its way home brakes before it waits
            cell_io.wait(left)
        with profile.section("capture"):
            again = self.capture()
        if not scene_changed(hm.height, again.height, cfg):
            return hm, maps, 0.0
        self._come_to_rest()
        t0 = cell_io.now()
        while cell_io.now() - t0 < cfg.still_timeout:
            cell_io.wait(cfg.still_interval)
            with profile.section("capture"):
                latest = self.capture()
            moved, again = scene_changed(again.height, latest.height, cfg), latest
            if not moved:
                break
        with profile.section("infer"):
            maps = self.owner.infer(again.color, again.height, condition)
        return again, maps, cell_io.now() - t0

    def _hopeless(self, grasp_prob: np.ndarray, feasible: np.ndarray, height: np.ndarray) -> bool:
        """Whether the network's best executable grasp not yet failed on this scene is predicted below
        ``cfg.reset_below_probability`` (``bin_reset`` "hopeless"), or no such grasp is left."""
        allowed = feasible & self.grasps.untried(height)
        return not allowed.any() or float(grasp_prob[allowed].max()) < self.cfg.reset_below_probability

    def choose_target(self, rng: np.random.Generator) -> tuple:
        """The target box (drawn on ``rng``), its target point, physics release and the network's condition."""
        box = choose_target(self.box_counts, rng)
        p = self.cell.boxes.targets[box]
        rel, condition = self.method.target_condition(p, self.cell.release)
        return box, p, rel, condition

    def execute(self, dec: Decision) -> tuple[StepRecord, Sample | None]:
        """Carry out a decided step: the grasp, then (if the fingers hold something) the throw and the landing's
        tracking; returns the step's log record and its labelled sample (``tossingbot.learning.labels.label_step``;
        None when a driver fault, not the choice, ended the attempt, or the step has no label to learn from)."""
        if self._pending is not None:
            raise RuntimeError(f"step {self._pending[2].step}'s landing is still tracked: execute_step and finish "
                               f"carry it on")
        (done,) = self.execute_step(dec, track_now=True)
        return done

    def execute_step(self, dec: Decision, track_now: bool = False,
                     decide_next: int | None = None) -> list[tuple[StepRecord, Sample | None]]:
        """``execute`` as Algorithm 1 overlaps it (``run_loop``): an earlier step's landing still tracked is followed
        during this step's grasp (its fall frames and rest as they come) and finished right after it (before this
        step's object is noted, thrown or a refill removes objects); this step's own landing, if it throws, is
        left to the next step (``LoopConfig.landing`` "overlap", on a cell that films inside its control loop)
        unless ``track_now``. With ``decide_next`` (the next step's index; ``LoopConfig.decide`` "ahead", on a cell
        that films inside its control loop) the next decision is begun once the arm is out of the side camera's
        view after the grasp (``decide`` takes it up).
        Returns the steps this call finished (their records and samples), oldest first."""
        in_loop = self.cell_io.frames_in_control_loop
        overlap = self.cfg.landing == "overlap" and not track_now and in_loop
        ahead = decide_next if self.cfg.decide in ("ahead", "direct") and in_loop else None
        run = self._step(dec, overlap, ahead)
        try:
            watch = next(run)
        except StopIteration as stop:
            self._finished.append(stop.value)
        else:
            self._pending = (run, watch, dec)
        self.ahead.wait()  # the owner serves one caller at a time: the inference ends before it is asked more
        finished, self._finished = self._finished, []
        return finished

    def finish(self) -> list[tuple[StepRecord, Sample | None]]:
        """Finish a landing still tracked (waiting for its frames and rest: robot time passes); returns the steps
        that finished (none if no landing was pending)."""
        self._finish_landing()
        finished, self._finished = self._finished, []
        return finished

    def _refill(self, force: bool, finish_landing) -> bool:
        """``cell_io.reset_if_empty(force)``, a landing still tracked finished first (``finish_landing``) if the bin
        is refilled; after a refill the failure counts start again. Whether the bin was refilled."""
        with profile.section("refill"):
            reset = self.cell_io.reset_if_empty(force=force,
                                                **({"before": finish_landing} if self._pending is not None else {}))
        if reset:
            self.failures_in_a_row = self.hopeless_in_a_row = 0
            if self.on_refill is not None:
                self.on_refill()
        return reset

    def _reset_due(self) -> bool:
        """Whether the bin is reset at the next decision even if objects are left: after
        ``cfg.reset_after_failures`` failed grasps in a row, or ``cfg.reset_after_hopeless`` failed greedy grasps in
        a row that the network itself gave less than ``cfg.reset_below_probability``."""
        cfg = self.cfg
        return (self.failures_in_a_row >= cfg.reset_after_failures
                or self.hopeless_in_a_row >= cfg.reset_after_hopeless)

    def resume_state(self, next_step: int) -> dict:
        """What a run resumed now starts from (``run_loop``'s checkpoints): the state after the last finished step,
        ``next_step`` the one after it; while a step's landing is still tracked, that step is done again on resume
        (its sample is not stored yet): its index, and the generator and failure count from before its decision."""
        if self._pending is not None:
            dec = self._pending[2]
            return {"step": dec.step, "box_counts": list(self.box_counts), **dec.resume_state}
        return {"step": next_step, "box_counts": list(self.box_counts), "rng": self.rng.bit_generator.state,
                "failures_in_a_row": self.failures_in_a_row, "hopeless_in_a_row": self.hopeless_in_a_row}

    def _finish_landing(self) -> float:
        """Finish the pending landing (``LandingWatch.finish``) and its step (into ``_finished``); returns the
        robot time waited (s)."""
        if self._pending is None:
            return 0.0
        run, watch, _ = self._pending
        self._pending = None
        with profile.section("landing_wait"):
            waited = watch.finish()
        try:
            next(run)
        except StopIteration as stop:
            self._finished.append(stop.value)
        else:
            raise RuntimeError("a step paused twice for its landing")
        return waited

    def _poll_landing(self, _k: int | None = None) -> None:
        """After each control period of this step's grasp: the pending landing's frames and rest, if due."""
        if self._pending is not None:
            self._pending[1].poll()

    def _wait(self, seconds: float) -> None:
        """``cell_io.wait(seconds)``, polling the pending landing after each control period."""
        if self._pending is None or self._pending[1].done:
            self.cell_io.wait(seconds)
            return
        dt = self.cell.dt
        for _ in range(int(round(seconds / dt))):
            self.cell_io.wait(dt)
            self._poll_landing()

    def _step(self, dec: Decision, overlap: bool, ahead: int | None = None):
        """The step ``dec`` as a generator: it runs to its end (returning (record, sample)), except that with
        ``overlap`` a throw pauses it once the arm is home, yielding the throw's ``LandingWatch``: the next step
        polls that watch while it moves and resumes this generator to finish the record. ``ahead``: the next step's
        index, whose decision the throw or the way home begins (``DecideAhead.after_tick``)."""
        cfg, cell_io = self.cfg, self.cell_io
        k, r, i, j, theta, x, hm, box = (dec.step, dec.rotation, dec.row, dec.col, dec.theta, dec.position,
                                         dec.heightmap, dec.target_box)
        t_phase = {"perception_wall": dec.perception_wall}
        if dec.ahead_wall is not None:
            t_phase["perception_ahead_wall"] = dec.ahead_wall
        if dec.settle_wait:
            t_phase["settle_wait"] = dec.settle_wait  # the bin was still moving at the capture
        self.last_grasp_view = {"color": hm.color, "grasp_prob": dec.grasp_prob, "rotation": r, "row": i, "col": j,
                                "theta": theta, "step": k}
        rec = StepRecord(step=k, method=self.method.name, epsilon=dec.epsilon, target_box=box, reset=dec.reset,
                         grasp={"rotation": r, "row": i, "col": j, "theta": theta, "position": x.tolist(),
                                "explored": dec.explored, "probability": float(dec.grasp_prob[r, i, j])},
                         grasp_success=False)
        holding = False
        not_the_grasps_fault = False  # a driver fault, not the chosen grasp, ended the attempt: no label
        if cell_io.has_truth:
            cell_io.note_aim()  # the objects as they lie before this grasp moves any (evaluation only)
        try:
            q0, qd0, qdd0 = self._start_state()
            with profile.section("planning"):
                gp = plan_grasp(self.arm, self.cell.limits, q0, x, theta, dt=self.cell.dt,
                                ik_seed=self.cell.grasp_seed, start_qd=qd0, start_qdd=qdd0,
                                approach_speed=cfg.approach_speed, either_way=cfg.grasp_wrist == "nearest")
            # the gripper angle executed: theta, or (grasp_wrist "nearest") theta + pi where that is nearer the IK seed
            # (one grasp, but the object lies the other way round in the fingers, and a throw may tell)
            rec.grasp["executed_theta"] = gp.theta
            t_phase["grasp"] = self._execute(gp.trajectory, {
                "gripper_close_command": lambda: cell_io.gripper.close(blocking=False)}, after_tick=self._poll_landing)
            self._wait(0.05)
            holding = bool(cell_io.gripper.is_holding())
        except PlanningError as e:
            rec.error = f"grasp not planned: {e}"
            self._come_to_rest()
        except ProtectiveStop as e:
            why = cell_io.stop_reason()  # the simulator can say why; a UR cannot (None)
            rec.error = f"protective stop during the grasp: {e}" + (f" ({why})" if why else "")
            self._recover()
        except DriverError as e:  # e.g. a stalled servo stream (the executor has stopped the arm)
            rec.error = f"grasp failed: {e}"
            not_the_grasps_fault = True
            self._recover()
        if cell_io.has_truth:  # what the step's grasp went for, by the simulator (per-object grasp success)
            rec.grasp["object"] = cell_io.grasp_object(rec.grasp["position"])
            aim = cell_io.grasp_aim(rec.grasp["position"], rec.grasp.get("executed_theta", theta))
            if aim is not None:  # where on that object, as it lay before the grasp (evaluation only)
                rec.grasp["aim"] = asdict(aim)
        landing_wait = dec.landing_wait + self._finish_landing()  # the previous throw's, if not finished yet
        if landing_wait > 0:
            t_phase["landing_wait"] = landing_wait
        rec.grasp_success = holding
        self.failures_in_a_row = 0 if holding else self.failures_in_a_row + 1
        if holding:
            self.hopeless_in_a_row = 0
        elif not dec.explored and not not_the_grasps_fault:  # a random grasp's probability says nothing
            hopeless = rec.grasp["probability"] < cfg.reset_below_probability
            self.hopeless_in_a_row = self.hopeless_in_a_row + 1 if hopeless else 0
        if not holding and not not_the_grasps_fault:
            self.grasps.note_failure(r, i, j, hm.height)
        landing, crossing, release_position = None, None, None
        t_end = w_end = None  # robot and wall clock where the step's own work ended (before its landing's tracking)
        if holding:
            cell_io.note_grasp()
            thrown = self._throw(rec, box, dec.target, dec.release, dec.throw_out[r, i, j], dec.epsilon, t_phase,
                                 overlap, ahead)
            if thrown is not None:
                watch, release_position = thrown
                if not watch.done:  # tracked while the next step goes on
                    t_end, w_end = cell_io.now(), time.perf_counter()
                    yield watch
                landing, crossing = self._landed(rec, box, dec.target, watch)
        else:
            cell_io.gripper.open(blocking=False)
            self._go_home(t_phase, ahead)  # out of the side camera's heightmap before the next capture
        explored = bool(rec.throw and rec.throw.get("explored"))
        labels = label_step(self.method, cfg.rules, target_condition=dec.condition, holding=holding,
                            throw_success=rec.throw_success, throw_explored=explored,
                            executed_speed=None if landing is None else rec.throw["speed_xy"],
                            landing_box=None if landing is None else landing.box,
                            p_hat=None if landing is None else landing.p_hat, targets=self.cell.boxes.targets,
                            release_position=release_position, gravity=self.cell.release.gravity,
                            crossing=crossing)
        if labels.label_point is not None:
            rec.landing["label_point"] = labels.label_point.tolist()
        not_the_grasps_fault |= bool(rec.throw and rec.throw.get("driver_fault"))
        nothing_to_learn = labels.grasp_label is None and labels.throw_label is None
        sample = None if not_the_grasps_fault or nothing_to_learn else Sample(
            color=hm.color, height=hm.height, rotation=r, row=i, col=j, condition=labels.grasp_condition,
            grasp_label=labels.grasp_label, throw_label=labels.throw_label, throw_condition=labels.throw_condition,
            meta={"step": k, "target_box": box, "throw_success": rec.throw_success, "holding": holding})
        # every second the robot spent on this step, recoveries and waits for an earlier landing too
        t_phase["total"] = (cell_io.now() if t_end is None else t_end) - dec.robot_t0 + dec.landing_wait
        rec.robot_time = t_phase
        rec.wall_time = (time.perf_counter() if w_end is None else w_end) - dec.wall_t0
        return rec, sample

    def step(self, k: int) -> tuple[StepRecord, Sample | None]:
        """One step of Algorithm 1: ``execute(decide(k))``."""
        return self.execute(self.decide(k))

    def _throw(self, rec: StepRecord, box: int, p, rel, out: float, eps: float, t_phase: dict,
               overlap: bool = False, ahead: int | None = None) -> tuple[LandingWatch, np.ndarray] | None:
        """Throw the held object at target ``p`` (box ``box``, physics release ``rel``) with the method's speed
        from the throwing head's output ``out`` (epsilon ``eps``) and film its landing; returns (the landing's
        ``LandingWatch``, the planned release position (m)), or None when the throw failed. The watch is complete
        (frames, rest, after frame) unless ``overlap``: then it is returned once the arm is home, to be polled by
        the next step's motions. ``ahead``: the next step's index, whose decision the throw or the return begins."""
        cell_io = self.cell_io
        v_xy, t_explored = self.method.throw_speed(rel.horizontal_speed, float(out), eps, self.rng, self.v_xy_max,
                                                   explore=THROW_EXPLORATIONS[self.cfg.throw_exploration])
        rec.throw = {"speed_xy": v_xy, "physics_speed_xy": rel.horizontal_speed, "network_output": float(out),
                     "explored": t_explored}
        before = cell_io.overhead.read()
        try:
            inp = throw_input(self.cell, release_latency=cell_io.gripper.actuation_latency,
                              release_cfg=self.release_cfg, min_tcp_height=self.cell.table_height + TABLE_CLEARANCE)
            with profile.section("planning"):
                plan = plan_throw(self.arm, inp, p, np.array(cell_io.robot.getTargetQ()), speed=v_xy * np.sqrt(2.0))
            t_rel: list[float] = []  # robot time of the release tick
            t_phase["throw"] = self._execute(plan.trajectory, {
                "gripper_open_command": lambda: cell_io.gripper.open(blocking=False),
                "release": lambda: t_rel.append(cell_io.now())},
                after_tick=self.ahead.after_tick(plan.trajectory.q, ahead if cell_io.frames_in_control_loop else None,
                                            held_until=plan.trajectory.events["release"] + 1))
            # frames of the fall for the tracker, taken while the arm already returns home
            g = self.cell.release.gravity
            watch = LandingWatch(cell_io, before, t_rel[0] + during_times(
                plan.release.position, plan.release.velocity, float(p[2]), g), self._fall_frame, released_at=t_rel[0],
                flight_time=flight_time(plan.release.position, plan.release.velocity, float(p[2]), g),
                box_only=self.cfg.rules.off_box_label != "rest")  # only "rest" labels need an off-box rest point
            t1 = cell_io.now()
            if overlap and self.cfg.decide == "direct" and self.ahead.pending is not None:
                # the next decision began during the throw: its grasp starts from here (the fall frames and the rest
                # are taken during it)
                t_phase["return"] = 0.0
                rec.throw["next_grasp_from"] = "throw"
                return watch, plan.release.position
            with profile.section("planning"):
                back = plan_transfer(np.array(cell_io.robot.getTargetQ()), self.cell.home, self.cell.limits,
                                     self.cell.dt)
            if cell_io.frames_in_control_loop:  # the fall is filmed while the arm returns
                poll = self.ahead.after_tick(back.q, ahead, lambda _k: watch.poll(rest=overlap))
                self._execute(back, {}, after_tick=poll, hand_over=self._turn(back, overlap))
                if overlap:  # the rest of the fall, and the rest, during the next step
                    t_phase["return"] = cell_io.now() - t1
                    if self.moving is not None:
                        rec.throw["next_grasp_from"] = "return"
                    return watch, plan.release.position
                watch.wait_for_frames()
            else:  # the arm holds after the brake while the fall is filmed, then returns
                watch.wait_for_frames()
                self._execute(back, {})
            cell_io.settle()
            t_phase["return"] = cell_io.now() - t1
        except (PlanningError, DriverError) as e:
            rec.error = f"throw failed: {e}"
            # a planning failure is the chosen speed's outcome; a driver fault (a stall, a protective stop: a
            # collision, a person, the controller) is nobody's label: the grasp held, and the throw never ended
            rec.throw["driver_fault"] = isinstance(e, DriverError)
            self._recover()
            cell_io.gripper.open(blocking=False)
            return None
        watch.take_after()
        return watch, plan.release.position

    def _landed(self, rec: StepRecord, box: int, p, watch: LandingWatch) -> tuple[Landing, np.ndarray | None]:
        """Track the landing ``watch`` filmed (``LandingTracker.observe``) into ``rec`` (landing, truth, success
        at box ``box``); counts a hit for the target choice. Returns the landing and, where the label rules use it
        (``LabelRules.uses_crossing``), where the fall frames saw the object cross the target ``p``'s height
        ((3,) m, or None)."""
        with profile.section("track"):
            landing = self.tracker.observe(watch.before, watch.after, watch.during)
            crossing = None
            if self.cfg.rules.uses_crossing(landing.box):
                crossing = self.tracker.crossing(watch.before, watch.during, watch.times[:len(watch.during)]
                                                 - watch.released_at, float(p[2]), watch.flight_time)
        rec.landing = {"box": landing.box, "p_hat": None if landing.p_hat is None else landing.p_hat.tolist(),
                       "source": landing.source}
        if crossing is not None:
            rec.landing["crossing"] = crossing.tolist()
        rec.truth = watch.truth
        rec.throw_success = landing.box == box
        if rec.throw_success:
            self.box_counts[box] += 1
        return landing, crossing



def capture_heightmap(cell_io: CellIO, spec: HeightmapSpec) -> Heightmap:
    """The ``Heightmap`` (colour (H, W, 3) uint8, height (H, W) m above the bin floor, valid) from the cell's
    side camera, built with the pose the cell IO says (``side_pose``: a calibration's, or the simulator's)."""
    frame = cell_io.side.read()
    return heightmap_from_rgbd(frame.color, frame.depth, cell_io.side.intrinsics, cell_io.side_pose, spec)
