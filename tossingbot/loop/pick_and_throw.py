"""Algorithm 1: the self-supervised pick-and-throw loop.

Each step: capture the side RGB-D image -> heightmap; pick the target box (stow evenly) and the
physics estimate v_hat for it; infer grasp and throw maps (16 rotations) from the model owner; choose a
grasp epsilon-greedily and execute the grasping primitive; if the fingers hold something, choose the
release speed (method-dependent, epsilon-greedy), execute the throwing primitive, let the object land,
and track the landing from the overhead camera's before/after images; store the labelled sample in the
replay buffer. Training runs in parallel in the model owner's thread. The bin is refilled when empty.

Robot time (the simulated clock, or the real robot's) is logged per phase for MPPH.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from drivers.interface import DriverError, ProtectiveStop
from drivers.streaming import StreamLimits, stream_trajectory
from planning.ballistics import BallisticRelease, horizontal_speed_for_landing, plan_release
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
from tossingbot.learning.labels import check_grasp_labels, check_landing_estimate, label_grasp, label_point
from tossingbot.learning.methods import get_method
from tossingbot.learning.owner import ModelOwner
from tossingbot.learning.replay import Sample
from tossingbot.learning.rotations import rotation_angle
from tossingbot.perception.heightmap import Heightmap, HeightmapSpec, heightmap_from_rgbd, pixel_to_point
from tossingbot.perception.landing import during_times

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
    exploration: Exploration = field(default_factory=Exploration)
    train: bool = True
    updates_per_step: int = 0  # extra synchronous training steps after each step (0: only the background)
    explore_min_height: float = 0.01  # m: random (exploration) grasps go where the heightmap shows something
    reset_after_failures: int = 20  # reset the bin after this many grasp failures in a row (objects out of reach)
    retry_radius: int = 2  # px: in an unchanged scene, grasps this close to one that just failed (same angle) are
    #                        not chosen again (a deterministic test policy would repeat the failure)
    scene_change_height: float = 0.01  # m: a heightmap pixel that moved more than this ...
    scene_change_pixels: int = 50  # ... in more than this many pixels means the scene changed

    def __post_init__(self) -> None:
        get_method(self.method)
        check_grasp_labels(self.grasp_label, self.explored_miss_label)
        check_landing_estimate(self.landing_estimate)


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
            wall time (s) the robot waited for capture and inference.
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


class PickAndThrow:
    """The loop, for any cell IO (simulated or real) and any method."""

    def __init__(self, cell_io: CellIO, cell: Cell, owner: ModelOwner, tracker, cfg: LoopConfig, seed: int = 0,
                 theta_of_rotation=None, n_rotations: int = 16):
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
        rows, cols = np.indices(cell.workspace.shape)
        self.pixel_xy = pixel_to_point(self.spec, rows, cols)[..., :2]
        # top-down reach over every height the grasp primitive visits (grasp, lift, pre-grasp), less a margin
        z_b = cell.workspace.z_bottom
        reach = min(top_down_reach(self.arm, z, cell.grasp_seed) for z in np.linspace(z_b, z_b + REACH_SPAN, 7))
        self.reachable = np.linalg.norm(self.pixel_xy, axis=-1) <= reach - REACH_MARGIN
        lim = cell.limits
        self.stream_limits = StreamLimits(lim.position_min, lim.position_max, lim.velocity)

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

    def _go_home(self, t_phase: dict) -> None:
        try:
            t0 = self.cell_io.now()
            q0 = np.array(self.cell_io.robot.getTargetQ())
            home = plan_transfer(q0, self.cell.home, self.cell.limits, self.cell.dt)
            self._execute(home, {})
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
            mask[r, max(i - d, 0):i + d + 1, max(j - d, 0):j + d + 1] = False
        return mask

    def decide(self, k: int) -> Decision:
        """Algorithm 1's choices for step ``k``, before anything moves: refill the bin if it is empty, capture the
        heightmap, choose the target box and its physics condition, infer the maps and choose a grasp."""
        w0 = time.perf_counter()
        cfg, cell_io = self.cfg, self.cell_io
        eps = cfg.exploration.epsilon(k)
        # the paper resets the bin when it is empty; like the authors' code (VPG), also after a run of failures,
        # when what is left lies where the primitive cannot grasp it (a far corner, against a wall)
        reset = cell_io.reset_if_empty(force=self.failures_in_a_row >= cfg.reset_after_failures)
        if reset:
            self.failures_in_a_row = 0
        t_start = cell_io.now()
        w_perc = time.perf_counter()
        hm = self.capture()
        box = choose_target(self.box_counts, self.rng)
        p = self.cell.boxes.targets[box]
        rel = plan_release(p, self.cell.release.c_d, self.cell.release.c_h, self.cell.release.gravity)
        d = float(np.linalg.norm(p[:2] - rel.position[:2]))
        condition = self.method.condition(rel.horizontal_speed, d)
        grasp_prob, throw_out = self.owner.infer(hm.color, hm.height, condition)
        # the robot waits for perception and inference: wall time on this machine (the simulated clock stands still)
        perception_wall = time.perf_counter() - w_perc
        r, i, j, g_explored = choose_grasp(grasp_prob, eps, self.rng,
                                           self.feasible_grasps(hm.height) & self.untried_grasps(hm.height),
                                           hm.height > cfg.explore_min_height)
        z = float(self.grasp_points(hm.height)[i, j])
        x = np.asarray(pixel_to_point(self.spec, i, j, z), dtype=float)
        return Decision(step=k, epsilon=eps, reset=reset, heightmap=hm, target_box=box, target=p, release=rel,
                        condition=condition, grasp_prob=grasp_prob, throw_out=throw_out, rotation=r, row=i, col=j,
                        theta=float(self.thetas[r]), position=x, explored=g_explored, robot_t0=t_start, wall_t0=w0,
                        perception_wall=perception_wall)

    def execute(self, dec: Decision) -> tuple[StepRecord, Sample | None]:
        """Carry out a decided step: the grasp, then (if the fingers hold something) the throw and the landing's
        tracking; returns the step's log record and its labelled sample (None when a driver fault, not the
        choice, ended the attempt)."""
        cfg, cell_io = self.cfg, self.cell_io
        k, r, i, j, theta, x, hm, box = (dec.step, dec.rotation, dec.row, dec.col, dec.theta, dec.position,
                                         dec.heightmap, dec.target_box)
        t_phase = {"perception_wall": dec.perception_wall}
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
            gp = plan_grasp(self.arm, self.cell.limits, q0, x, theta, dt=self.cell.dt,
                            ik_seed=self.cell.grasp_seed)
            t_phase["grasp"] = self._execute(gp.trajectory, {
                "gripper_close_command": lambda: cell_io.gripper.close(blocking=False)})
            cell_io.wait(0.05)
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
        rec.grasp_success = holding
        self.failures_in_a_row = 0 if holding else self.failures_in_a_row + 1
        if not holding and not not_the_grasps_fault:
            self.failed_here.append((r, i, j))
            self._failed_height = hm.height if self._failed_height is None else self._failed_height
        sample_condition, t_label = dec.condition, None
        if holding:
            cell_io.note_grasp()
            sample_condition, t_label = self._throw(rec, box, dec.target, dec.release, dec.throw_out[r, i, j],
                                                    dec.epsilon, dec.condition, t_phase)
        else:
            cell_io.gripper.open(blocking=False)
            self._go_home(t_phase)  # out of the side camera's heightmap before the next capture
        y = label_grasp(cfg.grasp_label, holding, rec.throw_success, bool(rec.throw and rec.throw.get("explored")),
                        cfg.explored_miss_label)
        not_the_grasps_fault |= bool(rec.throw and rec.throw.get("driver_fault"))
        sample = None if not_the_grasps_fault else Sample(
            color=hm.color, height=hm.height, rotation=r, row=i, col=j, condition=float(sample_condition),
            grasp_label=y, throw_label=t_label, meta={"step": k, "target_box": box,
                                                       "throw_success": rec.throw_success, "holding": holding})
        t_phase["total"] = cell_io.now() - dec.robot_t0  # every second the robot spent on this step, recoveries too
        rec.robot_time = t_phase
        rec.wall_time = time.perf_counter() - dec.wall_t0
        return rec, sample

    def step(self, k: int) -> tuple[StepRecord, Sample | None]:
        """One step of Algorithm 1: ``execute(decide(k))``."""
        return self.execute(self.decide(k))

    def _throw(self, rec: StepRecord, box: int, p, rel, out: float, eps: float, condition: float,
               t_phase: dict) -> tuple[float, float | None]:
        cell_io, cfg = self.cell_io, self.cfg
        v_xy, t_explored = self.method.throw_speed(rel.horizontal_speed, float(out), eps, self.rng, self.v_xy_max)
        rec.throw = {"speed_xy": v_xy, "physics_speed_xy": rel.horizontal_speed, "network_output": float(out),
                     "explored": t_explored}
        before = cell_io.overhead.read()
        during: list = []
        try:
            inp = throw_input(self.cell, release_latency=cell_io.gripper.actuation_latency,
                              release_cfg=self.release_cfg, min_tcp_height=self.cell.table_height + TABLE_CLEARANCE)
            plan = plan_throw(self.arm, inp, p, np.array(cell_io.robot.getTargetQ()), speed=v_xy * np.sqrt(2.0))
            t_rel: list[float] = []  # robot time of the release tick
            t_phase["throw"] = self._execute(plan.trajectory, {
                "gripper_open_command": lambda: cell_io.gripper.open(blocking=False),
                "release": lambda: t_rel.append(cell_io.now())})
            # frames of the fall for the tracker, taken while the arm already returns home
            times = t_rel[0] + during_times(plan.release.position, plan.release.velocity, float(p[2]),
                                            self.cell.release.gravity)
            t1 = cell_io.now()

            def capture(_k: int | None = None) -> None:
                while len(during) < len(times) and cell_io.now() >= times[len(during)] - 1e-9:
                    during.append(cell_io.overhead.read())

            def wait_for_frames() -> None:
                while len(during) < len(times):
                    cell_io.wait(max(times[len(during)] - cell_io.now(), 0.0))
                    capture()

            back = plan_transfer(np.array(cell_io.robot.getTargetQ()), self.cell.home, self.cell.limits, self.cell.dt)
            if cell_io.frames_in_control_loop:  # the fall is filmed while the arm returns
                self._execute(back, {}, after_tick=capture)
                wait_for_frames()
            else:  # the arm holds after the brake while the fall is filmed, then returns
                wait_for_frames()
                self._execute(back, {})
            cell_io.settle()
            t_phase["return"] = cell_io.now() - t1
        except (PlanningError, DriverError) as e:
            rec.error = f"throw failed: {e}"
            # a planning failure is the chosen speed's outcome; a driver fault (a stall, a stop) is nobody's label
            rec.throw["driver_fault"] = isinstance(e, DriverError) and not isinstance(e, ProtectiveStop)
            self._recover()
            cell_io.gripper.open(blocking=False)
            return condition, None
        landing = self.tracker.observe(before, cell_io.overhead.read(), during)
        rec.landing = {"box": landing.box, "p_hat": None if landing.p_hat is None else landing.p_hat.tolist(),
                       "source": landing.source}
        truth = cell_io.truth()
        rec.truth = None if truth is None else asdict(truth)
        rec.throw_success = landing.box == box
        if rec.throw_success:
            self.box_counts[box] += 1
        p_label = label_point(landing, self.cell.boxes.targets, cfg.landing_estimate)
        if p_label is None:
            return condition, None
        rec.landing["label_point"] = p_label.tolist()
        r_pos = plan.release.position
        try:
            v_hat_landing = horizontal_speed_for_landing(r_pos, p_label, self.cell.release.gravity)
        except PlanningError:
            return condition, None
        label = self.method.throw_label(v_xy, v_hat_landing)
        if label is None:  # a method that learns no throw (Physics-only)
            return condition, None
        d_landing = float(np.linalg.norm(p_label[:2] - r_pos[:2]))
        return self.method.condition(v_hat_landing, d_landing), label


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
    """Run ``steps`` steps, logging each to ``out_dir/steps.jsonl`` and checkpointing atomically."""
    out_dir.mkdir(parents=True, exist_ok=True)
    log = out_dir / "steps.jsonl"
    records = []
    for k in range(start_step, start_step + steps):
        rec, sample = loop.step(k)
        if sample is not None:
            loop.owner.store(sample)
        if loop.cfg.updates_per_step:
            loop.owner.train_now(loop.cfg.updates_per_step)
        rec.learner = loop.owner.stats()
        with open(log, "a", encoding="utf-8") as f:
            f.write(json.dumps(asdict(rec)) + "\n")
        records.append(rec)
        if progress:
            progress(rec)
        if (k + 1 - start_step) % checkpoint_every == 0 or k == start_step + steps - 1:
            state = {"step": k + 1, "box_counts": loop.box_counts, "rng": loop.rng.bit_generator.state,
                     "failures_in_a_row": loop.failures_in_a_row}
            loop.owner.checkpoint(out_dir / "checkpoint.pt", {"run_state": state, **(run_extra or {})})
            if loop.last_grasp_view is not None:
                from tossingbot.analysis.plots import plot_grasp

                (out_dir / "plots").mkdir(exist_ok=True)
                plot_grasp(**loop.last_grasp_view, path=out_dir / "plots" / "grasp_latest.png")
    return records
