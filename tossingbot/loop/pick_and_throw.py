"""Algorithm 1: the self-supervised pick-and-throw loop.

Each step: capture the side RGB-D image -> heightmap; pick the target box (stow evenly) and the
physics estimate v_hat for it; infer grasp and throw maps (every rotation of the model) from the model owner; choose a
grasp epsilon-greedily and execute the grasping primitive; if the fingers hold something, choose the
release speed (method-dependent, epsilon-greedy), execute the throwing primitive, let the object land,
and track the landing from the overhead camera's before/after images; store the labelled sample in the
replay buffer. Training runs in parallel in the model owner (a process, or a thread: ``RunSettings.learner``).
The bin is refilled when empty.

Robot time (the simulated clock, or the real robot's) is logged per phase for MPPH.

As in Algorithm 1, the landing of a throw is tracked while the next step goes on (``LoopConfig.landing``
"overlap", in ``run_loop``): the throw's step ends once the arm is home; its fall frames are taken, and the object's
rest awaited, during the next step's decision and grasp (the simulator films inside the control loop), and the
throw's record and sample are finished before that step throws or refills the bin. ``execute`` (and ``step``)
still track a step's own landing before returning. With ``LoopConfig.decide`` "ahead" the next step's heightmap
is captured as soon as the arm, throwing or on its way home, is out of the side camera's view of the bin
(``tossingbot.perception.arm_view``), and its inference runs while the arm goes on; ``decide`` takes the result up
and makes its random draws in the same order as when it captures at home (on a 2-core CPU the inference then
competes with the simulator, and "home", the default, is faster).
"""

from __future__ import annotations

import copy
import json
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from drivers import profile
from drivers.interface import DriverError, ProtectiveStop
from drivers.streaming import StreamLimits, stream_trajectory
from planning.ballistics import BallisticRelease, plan_release
from planning.errors import PlanningError
from planning.grasp import fingers_inside_walls, plan_grasp, plan_transfer, top_down_reach
from planning.release import optimal_release
from planning.throw import plan_throw
from planning.tool import gripper_geometry
from planning.trajectory import JointTrajectory
from tossingbot.cell.arm import cell_arm, throw_input
from tossingbot.cell.config import Cell
from tossingbot.cell.io import CellIO
from tossingbot.learning.exploration import Exploration, choose_grasp, choose_target
from tossingbot.learning.labels import LabelRules, label_step
from tossingbot.learning.methods import get_method
from tossingbot.learning.owner import ModelOwner
from tossingbot.learning.replay import Sample
from tossingbot.learning.rotations import rotation_angle
from tossingbot.perception.arm_view import BinView
from tossingbot.perception.heightmap import Heightmap, HeightmapSpec, heightmap_from_rgbd, pixel_to_point
from tossingbot.perception.landing import Landing, during_times

LANDINGS = ("overlap", "wait")  # LoopConfig.landing
FALL_FRAMES = ("snapshot", "read")  # LoopConfig.fall_frames
DECIDES = ("ahead", "home")  # LoopConfig.decide
REST_POLL = 0.05  # s between rest checks while the arm holds (as cell_io.settle() checks)
TABLE_CLEARANCE = 0.03  # m the TCP must keep above the table during a throw
REACH_SPAN = 0.30  # m above the bin floor over which top-down grasps must be reachable (grasp .. pre-grasp)
REACH_MARGIN = 0.005  # m kept inside the top-down reach


@dataclass(frozen=True)
class LoopConfig:
    """Settings of the loop. Lengths in m, times in s."""

    method: str = "residual"  # a registered method's name (tossingbot.learning.methods.METHODS)
    grasp_depth: float = 0.02  # the grasp point sits this far below the pixel's top surface
    min_grasp_height: float = 0.012  # and at least this far above the bin floor (fingertips off the floor)
    wall_margin: float = 0.02  # m kept between the open fingers and the bin walls
    grasp_label: str = "throw"  # "throw" or "gripper"
    explored_miss_label: str = "throw"  # grasp label after a miss at an explored speed (labels.label_grasp)
    landing_estimate: str = "box"  # the throw label's landing point: "box" (the landed box's target) or "rest"
    off_box_label: str = "none"  # a throw landed off the boxes: "none" (no throw label) or "rest" (at its rest point)
    grasp_condition: str = "target"  # the grasp loss's scalar: "target" (what inference sees) or "landing"
    exploration: Exploration = field(default_factory=Exploration)
    train: bool = True
    explore_min_height: float = 0.01  # m: random (exploration) grasps go where the heightmap shows something
    reset_after_failures: int = 20  # reset the bin after this many grasp failures in a row (objects out of reach)
    retry_radius: int = 2  # px: in an unchanged scene, grasps this close to one that just failed (same angle) are
    #                        not chosen again (a deterministic test policy would repeat the failure)
    scene_change_height: float = 0.01  # m: a heightmap pixel that moved more than this ...
    scene_change_pixels: int = 50  # ... in more than this many pixels means the scene changed
    landing: str = "overlap"  # "overlap": run_loop tracks a throw's landing during the next step; "wait": before
    #                           the step ends (the fall frames, then the object's rest: cell_io.settle())
    fall_frames: str = "snapshot"  # "snapshot": fall frames rendered only if the tracker looks at them (a camera
    #                                with snapshot(), the simulator's); "read": every one as it is taken
    decide: str = "home"  # "home": the next heightmap captured with the arm home; "ahead": run_loop captures it once
    #                       the arm is out of the side camera's view (throwing, or on its way home) and infers meanwhile

    def __post_init__(self) -> None:
        get_method(self.method)
        self.rules  # noqa: B018 -- validates the label settings
        if self.landing not in LANDINGS:
            raise ValueError(f"LoopConfig.landing must be one of {LANDINGS}, got {self.landing!r}")
        if self.fall_frames not in FALL_FRAMES:
            raise ValueError(f"LoopConfig.fall_frames must be one of {FALL_FRAMES}, got {self.fall_frames!r}")
        if self.decide not in DECIDES:
            raise ValueError(f"LoopConfig.decide must be one of {DECIDES}, got {self.decide!r}")

    @property
    def rules(self) -> LabelRules:
        """The label rules of these settings (``tossingbot.learning.labels.label_step``)."""
        return LabelRules(grasp_label=self.grasp_label, explored_miss_label=self.explored_miss_label,
                          landing_estimate=self.landing_estimate, off_box_label=self.off_box_label,
                          grasp_condition=self.grasp_condition)


@dataclass
class StepRecord:
    """One line of the per-step log (JSONL)."""

    step: int
    method: str
    epsilon: float
    target_box: int
    grasp: dict
    grasp_success: bool
    throw: dict | None = None
    landing: dict | None = None
    throw_success: bool = False
    truth: dict | None = None
    robot_time: dict = field(default_factory=dict)
    wall_time: float = 0.0
    learner: dict = field(default_factory=dict)
    reset: bool = False
    error: str | None = None


@dataclass
class Decision:
    """What the loop chose for one step before anything moved (``PickAndThrow.decide``).

    Attributes:
        step, epsilon, reset: the step index, its exploration rate, whether the bin was refilled first.
        heightmap: the side camera's ``Heightmap`` the choice was made on.
        target_box, target, release: the box chosen (index), its target point (m, base frame) and the physics
            release for it (``planning.ballistics.BallisticRelease``).
        condition: the scalar the network was conditioned on (the method's: v_hat m/s or d m).
        grasp_prob, throw_out: the inferred (R, H, W) maps.
        rotation, row, col, theta, position, explored: the chosen grasp (rotation index, pixel, angle rad,
            point m in the base frame) and whether it was a random (exploration) choice.
        robot_t0, wall_t0, perception_wall: robot clock (s) and wall clock (s) at the step's start, and the
            wall time (s) the robot waited for capture and inference: all of it when captured at home; when decided
            ahead, the part the robot time of the motion after the capture did not cover.
        ahead_wall: when decided ahead, the wall time (s) from the capture to the end of the inference; else None.
        landing_wait: robot time (s) spent before ``robot_t0`` finishing an earlier throw's landing (before a
            bin refill removed its object).
        resume_state: the loop's state before this decision (``PickAndThrow.resume_state``: what a run resumed
            at this step starts from).
    """

    step: int
    epsilon: float
    reset: bool
    heightmap: Heightmap
    target_box: int
    target: np.ndarray
    release: BallisticRelease
    condition: float
    grasp_prob: np.ndarray
    throw_out: np.ndarray
    rotation: int
    row: int
    col: int
    theta: float
    position: np.ndarray
    explored: bool
    robot_t0: float
    wall_t0: float
    perception_wall: float
    landing_wait: float = 0.0
    resume_state: dict = field(default_factory=dict)
    ahead_wall: float | None = None


@dataclass
class _Ahead:
    """The next step's decision begun during this step's motion (``PickAndThrow._decide_ahead``)."""

    step: int
    heightmap: Heightmap
    target: tuple  # (box, target point, release, condition), drawn on ``rng``
    rng: np.random.Generator  # a copy of the loop's generator, advanced by the target's draw
    inference: Future  # -> ((grasp_prob, throw_out), wall clock when done)
    robot_t0: float  # robot clock (s) and wall clock (s) at the capture
    wall_t0: float


class LandingWatch:
    """A throw's landing as the overhead camera films it: the frame ``before`` the throw, the fall frames due at
    robot times ``times`` (``tossingbot.perception.landing.during_times`` after the release; taken by ``grab``),
    then, once the object has come to rest, the frame ``after`` and the simulator's truth (``truth``: a dict, or
    None on a real cell).

    ``poll()`` takes the frames that are due and, with ``rest``, the after frame once ``CellIO.at_rest`` says so
    (from the last fall frame on): called after every control period of whatever the arm does meanwhile.
    ``finish()`` waits (robot time, the arm holding) for what is left.
    """

    def __init__(self, cell_io: CellIO, before, times: np.ndarray, grab):
        self.cell_io, self.before, self.times, self._grab = cell_io, before, np.asarray(times, dtype=float), grab
        self.during: list = []
        self.after = None
        self.truth: dict | None = None
        self.filmed_at: float | None = None  # robot time (s) of the last fall frame: the rest is awaited from it

    @property
    def done(self) -> bool:
        return self.after is not None

    def poll(self, _k: int | None = None, rest: bool = True) -> None:
        cell_io, during, times = self.cell_io, self.during, self.times
        now = cell_io.now()
        while len(during) < len(times) and now >= times[len(during)] - 1e-9:
            during.append(self._grab())
        if rest and self.after is None and len(during) == len(times):
            if self.filmed_at is None:
                self.filmed_at = now
            if cell_io.at_rest(self.filmed_at):
                self.take_after()

    def wait_for_frames(self) -> None:
        """Wait (robot time) until every fall frame is taken."""
        cell_io = self.cell_io
        while len(self.during) < len(self.times):
            cell_io.wait(max(self.times[len(self.during)] - cell_io.now(), 0.0))
            self.poll(rest=False)

    def take_after(self) -> None:
        """The after frame and the truth, now."""
        self.after = self.cell_io.overhead.read()
        truth = self.cell_io.truth()
        self.truth = None if truth is None else asdict(truth)

    def finish(self) -> float:
        """Wait for the fall frames left, then for the object's rest, and take the after frame; returns the robot
        time waited (s)."""
        cell_io = self.cell_io
        t0 = cell_io.now()
        self.wait_for_frames()
        if self.filmed_at is None:
            self.filmed_at = cell_io.now()
        while not self.done:
            if cell_io.at_rest(self.filmed_at):
                self.take_after()
            else:
                cell_io.wait(REST_POLL)
        return cell_io.now() - t0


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
        self.gripper = gripper_geometry(cell.gripper)
        self.rng = np.random.default_rng(seed)
        self.spec = HeightmapSpec.from_workspace(cell.workspace)
        self.release_cfg = optimal_release(self.arm, cell.release.c_d, cell.release.c_h, cell.limits,
                                           cell.release.velocity_margin)
        self.v_xy_max = self.release_cfg.max_speed / np.sqrt(2.0)
        self.box_counts = [0] * len(cell.boxes.targets)
        self.failures_in_a_row = 0
        self.failed_here: list[tuple[int, int, int]] = []  # (rotation, row, col) failed since the scene last changed
        self._failed_height: np.ndarray | None = None  # the heightmap those failures were tried on
        self.last_grasp_view: dict | None = None  # the latest step's heightmap, affordance and grasp (for plots)
        self.theta_of_rotation = theta_of_rotation or (lambda r: rotation_angle(r, n_rotations))  # the model's angles
        self.thetas = np.array([self.theta_of_rotation(r) for r in range(n_rotations)])
        half_turn = np.abs(np.angle(np.exp(1j * (self.thetas[None, :] - self.thetas[:, None] - np.pi)))) < 1e-9
        self.same_grasp = [[r, *np.flatnonzero(half_turn[r]).tolist()] if paired_rotations else [r]
                           for r in range(n_rotations)]  # the rotations one grasp at r occupies
        rows, cols = np.indices(cell.workspace.shape)
        self.pixel_xy = pixel_to_point(self.spec, rows, cols)[..., :2]
        # top-down reach over every height the grasp primitive visits (grasp, lift, pre-grasp), less a margin
        z_b = cell.workspace.z_bottom
        reach = min(top_down_reach(self.arm, z, cell.grasp_seed) for z in np.linspace(z_b, z_b + REACH_SPAN, 7))
        self.reachable = np.linalg.norm(self.pixel_xy, axis=-1) <= reach - REACH_MARGIN
        lim = cell.limits
        self.stream_limits = StreamLimits(lim.position_min, lim.position_max, lim.velocity)
        snapshot = getattr(cell_io.overhead, "snapshot", None)  # the simulator's lazy frames
        self._fall_frame = snapshot if cfg.fall_frames == "snapshot" and snapshot is not None else cell_io.overhead.read
        # a step whose landing is still tracked (execute_step): (its suspended _step, its LandingWatch, its Decision)
        self._pending: tuple | None = None
        ws = cell.workspace
        self.view = BinView(self.arm, cell_io.side_pose, cell_io.side.intrinsics, ws.x, ws.y, ws.z_bottom)
        self._ahead: _Ahead | None = None  # the next step's decision begun ahead (execute_step)
        self._pool: ThreadPoolExecutor | None = None  # the thread that infers ahead, made on first use
        self._finished: list[tuple[StepRecord, Sample | None]] = []  # steps finished meanwhile, oldest first

    # ---------------------------------------------------------------- motion
    # Every plan starts from the robot's *target* joints (what its servo holds after the last stream), not the
    # measured ones: a loaded arm sags by up to ~0.01 rad, and a first servo target that far from the last one
    # would be a velocity jump the controller refuses.
    def _execute(self, traj: JointTrajectory, actions: dict, after_tick=None) -> float:
        """Stream a trajectory; returns the robot time it took (s)."""
        events: dict[int, list] = {}
        for name, fire in actions.items():
            if name in traj.events:
                events.setdefault(traj.events[name], []).append((name, fire))
        cell_io = self.cell_io
        t0 = cell_io.now()
        with profile.section("motion"):
            stream_trajectory(cell_io.robot, traj.q, traj.dt, self.stream_limits, events,
                              realtime=cell_io.realtime, after_tick=after_tick, stall_periods=cell_io.stall_periods)
        return cell_io.now() - t0

    def _recover(self) -> None:
        """After a protective stop: wait out the controller, unlock, back off 5 cm upwards."""
        robot = self.cell_io.robot
        if robot.isProtectiveStopped():
            robot.recover()
            pose = np.array(robot.getActualTCPPose())
            pose[2] += 0.05
            try:
                robot.moveL(pose.tolist(), 0.1, 0.5)
            except DriverError:
                robot.recover()

    def _go_home(self, t_phase: dict, ahead: int | None = None) -> None:
        try:
            t0 = self.cell_io.now()
            q0 = np.array(self.cell_io.robot.getTargetQ())
            with profile.section("planning"):
                home = plan_transfer(q0, self.cell.home, self.cell.limits, self.cell.dt)
            self._execute(home, {}, after_tick=self._ahead_tick(home.q, ahead))
            t_phase["return"] = self.cell_io.now() - t0
        except (PlanningError, DriverError):
            self._recover()

    # ---------------------------------------------------------------- one step
    def capture(self) -> Heightmap:
        """The side camera's heightmap of the bin, now."""
        return capture_heightmap(self.cell_io, self.spec)

    def grasp_points(self, height: np.ndarray) -> np.ndarray:
        """(H, W) grasp heights (m above the bin floor): ``grasp_depth`` below the surface, >= ``min_grasp_height``."""
        return np.maximum(height - self.cfg.grasp_depth, self.cfg.min_grasp_height)

    def feasible_grasps(self, height: np.ndarray) -> np.ndarray:
        """(R, H, W): grasps the primitive can execute: within the arm's top-down reach, the open fingers
        clear of the bin walls (the others would fail to plan, or hit a wall and stop the robot)."""
        ws = self.cell.workspace
        z = ws.z_bottom + self.grasp_points(height)
        clear = fingers_inside_walls(self.pixel_xy[..., 0], self.pixel_xy[..., 1], z, self.thetas, ws.x, ws.y,
                                     ws.z_bottom + ws.wall_height, self.gripper, self.cfg.wall_margin)
        return clear & self.reachable

    def untried_grasps(self, height: np.ndarray) -> np.ndarray:
        """(R, H, W): False near grasps that failed on this same scene (the heightmap has not changed since)."""
        cfg = self.cfg
        R = len(self.thetas)
        mask = np.ones((R, *height.shape), dtype=bool)
        if self._failed_height is None or scene_changed(self._failed_height, height, cfg):
            self.failed_here, self._failed_height = [], None
            return mask
        d = cfg.retry_radius
        for r, i, j in self.failed_here:
            mask[self.same_grasp[r], max(i - d, 0):i + d + 1, max(j - d, 0):j + d + 1] = False
        return mask

    def decide(self, k: int) -> Decision:
        """Algorithm 1's choices for step ``k``, before anything moves: refill the bin if it is empty, capture the
        heightmap, choose the target box and its physics condition, infer the maps and choose a grasp."""
        w0 = time.perf_counter()
        cfg, cell_io = self.cfg, self.cell_io
        state = {"rng": self.rng.bit_generator.state, "failures_in_a_row": self.failures_in_a_row}
        eps = cfg.exploration.epsilon(k)
        waited = [0.0]  # robot time finishing an earlier landing before a refill removes its object

        def finish_landing() -> None:
            waited[0] += self._finish_landing()

        # the paper resets the bin when it is empty; like the authors' code (VPG), also after a run of failures,
        # when what is left lies where the primitive cannot grasp it (a far corner, against a wall)
        with profile.section("refill"):
            reset = cell_io.reset_if_empty(force=self.failures_in_a_row >= cfg.reset_after_failures,
                                           **({"before": finish_landing} if self._pending is not None else {}))
        if reset:
            self.failures_in_a_row = 0
        t_start = cell_io.now()
        w_perc = time.perf_counter()
        ahead, self._ahead = self._taken_ahead(k, reset), None
        rng, ahead_wall = self.rng, None
        if ahead is None:
            with profile.section("capture"):
                hm = self.capture()
            box, p, rel, condition = self._target(rng)
            with profile.section("infer"):
                grasp_prob, throw_out = self.owner.infer(hm.color, hm.height, condition)
            # the robot waits for perception and inference: wall time on this machine (the simulated clock stands
            # still)
            perception_wall = time.perf_counter() - w_perc
        else:  # captured and inferred while the arm came home: the robot waits for what that motion did not cover
            hm, (box, p, rel, condition), rng = ahead.heightmap, ahead.target, ahead.rng
            with profile.section("infer_wait"):
                (grasp_prob, throw_out), w_done = ahead.inference.result()
            ahead_wall = w_done - ahead.wall_t0
            perception_wall = max(0.0, ahead_wall - (t_start - ahead.robot_t0)) + (time.perf_counter() - w_perc)
        if len(grasp_prob) != len(self.thetas):
            raise ValueError(f"the model inferred {len(grasp_prob)} rotations; the loop was built for "
                             f"{len(self.thetas)} (pass n_rotations and theta_of_rotation of the model)")
        with profile.section("choose"):
            r, i, j, g_explored = choose_grasp(grasp_prob, eps, rng,
                                               self.feasible_grasps(hm.height) & self.untried_grasps(hm.height),
                                               hm.height > cfg.explore_min_height)
        if rng is not self.rng:
            self.rng.bit_generator.state = rng.bit_generator.state  # the draws made ahead, in decide's order
        z = float(self.grasp_points(hm.height)[i, j])
        x = np.asarray(pixel_to_point(self.spec, i, j, z), dtype=float)
        return Decision(step=k, epsilon=eps, reset=reset, heightmap=hm, target_box=box, target=p, release=rel,
                        condition=condition, grasp_prob=grasp_prob, throw_out=throw_out, rotation=r, row=i, col=j,
                        theta=float(self.thetas[r]), position=x, explored=g_explored, robot_t0=t_start, wall_t0=w0,
                        perception_wall=perception_wall, landing_wait=waited[0], resume_state=state,
                        ahead_wall=ahead_wall)

    def _target(self, rng: np.random.Generator) -> tuple:
        """The target box (drawn on ``rng``), its target point, physics release and the network's condition."""
        box = choose_target(self.box_counts, rng)
        p = self.cell.boxes.targets[box]
        rel = plan_release(p, self.cell.release.c_d, self.cell.release.c_h, self.cell.release.gravity)
        d = float(np.linalg.norm(p[:2] - rel.position[:2]))
        return box, p, rel, self.method.condition(rel.horizontal_speed, d)

    def _taken_ahead(self, k: int, reset: bool) -> _Ahead | None:
        """The decision begun ahead for step ``k``, if it is the one made now: no refill since its capture, and its
        target the one drawn now (the same box and draws: the counts of hits unchanged since); else None."""
        ahead = self._ahead
        if ahead is None:
            return None
        fresh = copy.deepcopy(self.rng)
        box = choose_target(self.box_counts, fresh)
        if ahead.step != k or reset or box != ahead.target[0] or \
                fresh.bit_generator.state != ahead.rng.bit_generator.state:
            ahead.inference.result()  # let it finish (it may not be cancelled once running): then it is dropped
            return None
        return ahead

    def _ahead_tick(self, q_traj, ahead: int | None, also=None, held_until: int = 0):
        """An ``after_tick`` for a motion after the grasp (joint targets ``q_traj``: the throw, the way home):
        ``also(k)`` every tick, and, with ``ahead`` (the next step's index) and from the first tick the arm, and an
        object in its fingers before tick ``held_until``, are out of the side camera's view
        (``BinView.first_clear_tick``), the next step's decision begun (``_decide_ahead``) unless it already is.
        None if there is nothing to do."""
        exit_k = None if ahead is None or self._ahead is not None else \
            self.view.first_clear_tick(q_traj, held_until=held_until)
        if exit_k is None:
            return also

        def tick(k: int) -> None:
            if also is not None:
                also(k)
            if k >= exit_k and self._ahead is None:
                self._decide_ahead(ahead)

        return tick

    def _decide_ahead(self, k: int) -> None:
        """Begin step ``k``'s decision now, with the arm out of the side camera's view: capture the heightmap, draw
        the target (on a copy of the generator), infer in a worker thread while the arm goes on."""
        t0, w0 = self.cell_io.now(), time.perf_counter()
        with profile.section("capture"):
            hm = self.capture()
        rng = copy.deepcopy(self.rng)
        target = self._target(rng)

        def infer() -> tuple:
            with profile.section("infer_ahead"):  # in its own thread, beside the motion
                maps = self.owner.infer(hm.color, hm.height, target[3])
            return maps, time.perf_counter()

        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="decide-ahead")
        self._ahead = _Ahead(k, hm, target, rng, self._pool.submit(infer), t0, w0)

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
        ahead = decide_next if self.cfg.decide == "ahead" and in_loop else None
        run = self._step(dec, overlap, ahead)
        try:
            watch = next(run)
        except StopIteration as stop:
            self._finished.append(stop.value)
        else:
            self._pending = (run, watch, dec)
        if self._ahead is not None:  # the owner serves one caller at a time: the inference ends before it is asked more
            with profile.section("infer_wait"):
                self._ahead.inference.result()
        finished, self._finished = self._finished, []
        return finished

    def finish(self) -> list[tuple[StepRecord, Sample | None]]:
        """Finish a landing still tracked (waiting for its frames and rest: robot time passes); returns the steps
        that finished (none if no landing was pending)."""
        self._finish_landing()
        finished, self._finished = self._finished, []
        return finished

    def resume_state(self, next_step: int) -> dict:
        """What a run resumed now starts from (``run_loop``'s checkpoints): the state after the last finished step,
        ``next_step`` the one after it; while a step's landing is still tracked, that step is done again on resume
        (its sample is not stored yet): its index, and the generator and failure count from before its decision."""
        if self._pending is not None:
            dec = self._pending[2]
            return {"step": dec.step, "box_counts": list(self.box_counts), **dec.resume_state}
        return {"step": next_step, "box_counts": list(self.box_counts), "rng": self.rng.bit_generator.state,
                "failures_in_a_row": self.failures_in_a_row}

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
        index, whose decision the throw or the way home begins (``_ahead_tick``)."""
        cfg, cell_io = self.cfg, self.cell_io
        k, r, i, j, theta, x, hm, box = (dec.step, dec.rotation, dec.row, dec.col, dec.theta, dec.position,
                                         dec.heightmap, dec.target_box)
        t_phase = {"perception_wall": dec.perception_wall}
        if dec.ahead_wall is not None:
            t_phase["perception_ahead_wall"] = dec.ahead_wall
        self.last_grasp_view = {"color": hm.color, "grasp_prob": dec.grasp_prob, "rotation": r, "row": i, "col": j,
                                "theta": theta, "step": k}
        rec = StepRecord(step=k, method=self.method.name, epsilon=dec.epsilon, target_box=box, reset=dec.reset,
                         grasp={"rotation": r, "row": i, "col": j, "theta": theta, "position": x.tolist(),
                                "explored": dec.explored, "probability": float(dec.grasp_prob[r, i, j])},
                         grasp_success=False)
        holding = False
        not_the_grasps_fault = False  # a driver fault, not the chosen grasp, ended the attempt: no label
        try:
            q0 = np.array(cell_io.robot.getTargetQ())
            with profile.section("planning"):
                gp = plan_grasp(self.arm, self.cell.limits, q0, x, theta, dt=self.cell.dt,
                                ik_seed=self.cell.grasp_seed)
            t_phase["grasp"] = self._execute(gp.trajectory, {
                "gripper_close_command": lambda: cell_io.gripper.close(blocking=False)}, after_tick=self._poll_landing)
            self._wait(0.05)
            holding = bool(cell_io.gripper.is_holding())
        except PlanningError as e:
            rec.error = f"grasp not planned: {e}"
        except ProtectiveStop as e:
            why = cell_io.stop_reason()  # the simulator can say why; a UR cannot (None)
            rec.error = f"protective stop during the grasp: {e}" + (f" ({why})" if why else "")
            self._recover()
        except DriverError as e:  # e.g. a stalled servo stream (the executor has stopped the arm)
            rec.error = f"grasp failed: {e}"
            not_the_grasps_fault = True
            self._recover()
        landing_wait = dec.landing_wait + self._finish_landing()  # the previous throw's, if not finished yet
        if landing_wait > 0:
            t_phase["landing_wait"] = landing_wait
        rec.grasp_success = holding
        self.failures_in_a_row = 0 if holding else self.failures_in_a_row + 1
        if not holding and not not_the_grasps_fault:
            self.failed_here.append((r, i, j))
            self._failed_height = hm.height if self._failed_height is None else self._failed_height
        landing, release_position = None, None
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
                landing = self._landed(rec, box, watch)
        else:
            cell_io.gripper.open(blocking=False)
            self._go_home(t_phase, ahead)  # out of the side camera's heightmap before the next capture
        explored = bool(rec.throw and rec.throw.get("explored"))
        labels = label_step(self.method, cfg.rules, target_condition=dec.condition, holding=holding,
                            throw_success=rec.throw_success, throw_explored=explored,
                            executed_speed=None if landing is None else rec.throw["speed_xy"],
                            landing_box=None if landing is None else landing.box,
                            p_hat=None if landing is None else landing.p_hat, targets=self.cell.boxes.targets,
                            release_position=release_position, gravity=self.cell.release.gravity)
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
        v_xy, t_explored = self.method.throw_speed(rel.horizontal_speed, float(out), eps, self.rng, self.v_xy_max)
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
                after_tick=self._ahead_tick(plan.trajectory.q, ahead if cell_io.frames_in_control_loop else None,
                                            held_until=plan.trajectory.events["release"] + 1))
            # frames of the fall for the tracker, taken while the arm already returns home
            watch = LandingWatch(cell_io, before, t_rel[0] + during_times(
                plan.release.position, plan.release.velocity, float(p[2]), self.cell.release.gravity), self._fall_frame)
            t1 = cell_io.now()
            with profile.section("planning"):
                back = plan_transfer(np.array(cell_io.robot.getTargetQ()), self.cell.home, self.cell.limits,
                                     self.cell.dt)
            if cell_io.frames_in_control_loop:  # the fall is filmed while the arm returns
                self._execute(back, {}, after_tick=self._ahead_tick(back.q, ahead, lambda _k: watch.poll(rest=overlap)))
                if overlap:  # the rest of the fall, and the rest, during the next step
                    t_phase["return"] = cell_io.now() - t1
                    return watch, plan.release.position
                watch.wait_for_frames()
            else:  # the arm holds after the brake while the fall is filmed, then returns
                watch.wait_for_frames()
                self._execute(back, {})
            cell_io.settle()
            t_phase["return"] = cell_io.now() - t1
        except (PlanningError, DriverError) as e:
            rec.error = f"throw failed: {e}"
            # a planning failure is the chosen speed's outcome; a driver fault (a stall, a stop) is nobody's label
            rec.throw["driver_fault"] = isinstance(e, DriverError) and not isinstance(e, ProtectiveStop)
            self._recover()
            cell_io.gripper.open(blocking=False)
            return None
        watch.take_after()
        return watch, plan.release.position

    def _landed(self, rec: StepRecord, box: int, watch: LandingWatch) -> Landing:
        """Track the landing ``watch`` filmed (``LandingTracker.observe``) into ``rec`` (landing, truth, success
        at box ``box``); counts a hit for the target choice."""
        with profile.section("track"):
            landing = self.tracker.observe(watch.before, watch.after, watch.during)
        rec.landing = {"box": landing.box, "p_hat": None if landing.p_hat is None else landing.p_hat.tolist(),
                       "source": landing.source}
        rec.truth = watch.truth
        rec.throw_success = landing.box == box
        if rec.throw_success:
            self.box_counts[box] += 1
        return landing


def capture_heightmap(cell_io: CellIO, spec: HeightmapSpec) -> Heightmap:
    """The ``Heightmap`` (colour (H, W, 3) uint8, height (H, W) m above the bin floor, valid) from the cell's
    side camera, built with the pose the cell IO says (``side_pose``: a calibration's, or the simulator's)."""
    frame = cell_io.side.read()
    return heightmap_from_rgbd(frame.color, frame.depth, cell_io.side.intrinsics, cell_io.side_pose, spec)


def scene_changed(before: np.ndarray, after: np.ndarray, cfg: LoopConfig) -> bool:
    """Whether the scene changed between two heightmaps (m): enough pixels moved by enough."""
    return int(np.count_nonzero(np.abs(after - before) > cfg.scene_change_height)) > cfg.scene_change_pixels


def run_loop(loop: PickAndThrow, steps: int, start_step: int, out_dir: Path, checkpoint_every: int = 25,
             progress=None, run_extra: dict | None = None) -> list[StepRecord]:
    """Run ``steps`` steps, logging each to ``out_dir/steps.jsonl`` and checkpointing atomically.

    A throw's landing is tracked during the next step, and the next step's decision begun on the way home
    (``PickAndThrow.execute_step``; the last step tracks its own landing), so a throw's sample is stored and its
    line written once that is done, after the next step's grasp; a checkpoint taken meanwhile resumes at the
    throw's step (``PickAndThrow.resume_state``)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    log = out_dir / "steps.jsonl"
    records = []

    def finished(done: list) -> None:
        for rec, sample in done:
            if sample is not None:
                with profile.section("store"):
                    loop.owner.store(sample)  # with --updates-per-step N, waits while the learner is too far behind
            with profile.section("stats"):
                rec.learner = loop.owner.stats()
            with profile.section("log"), open(log, "a", encoding="utf-8") as f:
                f.write(json.dumps(asdict(rec)) + "\n")
            records.append(rec)
            if profile.ACTIVE is not None:
                profile.ACTIVE.step(kind="record", step=rec.step, grasp=rec.grasp_success, throw=rec.throw is not None,
                                    robot_time=rec.robot_time, train_steps=rec.learner.get("train_steps"))
            if progress:
                progress(rec)

    end = start_step + steps
    for k in range(start_step, end):
        w0, c0 = time.perf_counter(), time.process_time()
        finished(loop.execute_step(loop.decide(k), track_now=k == end - 1, decide_next=k + 1 if k + 1 < end else None))
        if (k + 1 - start_step) % checkpoint_every == 0 or k == end - 1:
            with profile.section("checkpoint"):
                loop.owner.checkpoint(out_dir / "checkpoint.pt",
                                      {"run_state": loop.resume_state(k + 1), **(run_extra or {})})
            if loop.last_grasp_view is not None:
                from tossingbot.analysis.plots import plot_grasp

                with profile.section("plots"):
                    (out_dir / "plots").mkdir(exist_ok=True)
                    plot_grasp(**loop.last_grasp_view, path=out_dir / "plots" / "grasp_latest.png")
        if profile.ACTIVE is not None:
            profile.ACTIVE.step(kind="iteration", step=k, wall_s=time.perf_counter() - w0,
                                cpu_s=time.process_time() - c0)
    finished(loop.finish())  # nothing is left: the last step tracked its own landing
    return records
