"""One scripted pick-and-throw in the simulator: ``tossingbot throw --object NAME --box K [--offset M] [--residual V]``.

One object lies alone in the bin; the arm grasps it top-down across its long axis at its centre of mass (the
simulator's truth) or ``offset`` m along that axis from it, lifts it, and throws it to box K with the physics-only
release (no learning), or with ``residual`` m/s added to its horizontal speed as Residual-physics adds its delta
(the release point and direction stay the ballistic ones), planned by ``planning`` and executed through
``drivers.streaming``. The object leaves the fingers when they open. Reported: where it landed (crossing of the
target height, and where it came to rest), whether that is box K, the measured release state of the TCP beside the
commanded one, and how far the object turned in the fingers between the grasp and the open command.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import pybullet as p

from calibration.solve import rotation_angle
from drivers.pybullet.cell import SimCell
from drivers.streaming import StreamLimits, stream_trajectory
from planning.ballistics import SQRT2, plan_release
from planning.grasp import plan_grasp
from planning.throw import plan_throw
from planning.trajectory import JointTrajectory
from tossingbot.cell.arm import cell_arm, throw_input
from tossingbot.cell.config import Cell
from tossingbot.cell.sim_spec import sim_spec
from tossingbot.loop.config import LoopConfig
from tossingbot.loop.grasp_space import grasp_height

GRASP_REGION = 0.10  # m: the object is placed within this of the workspace centre
MAX_OFFSET = 0.5  # m: grasp points farther along an object than this are refused (no object here is that long)
FLIGHT_TIMEOUT = 3.0  # s


def check_offset(offset, name: str = "offset") -> None:
    """``ValueError`` naming ``name`` and the bound unless ``offset`` is a number of metres within ``MAX_OFFSET``
    of the centre of mass."""
    if isinstance(offset, bool) or not isinstance(offset, int | float) or not abs(offset) <= MAX_OFFSET:
        raise ValueError(f"{name}: {offset!r} must be a number within +-{MAX_OFFSET} m of the centre of mass")


@dataclass
class ThrowResult:
    """One throw; positions in m (base frame), velocities m/s, times s."""

    object: str
    box: int
    seed: int
    grasped: bool
    target: list[float]
    landed_box: int | None = None
    success: bool = False
    landing_point: list[float] | None = None  # where it crossed the target height descending
    rest_point: list[float] | None = None
    landing_error: float | None = None  # |landing_point - target| in the xy plane
    commanded_release_position: list[float] | None = None
    commanded_release_velocity: list[float] | None = None
    measured_release_position: list[float] | None = None
    measured_release_velocity: list[float] | None = None
    release_position_error: float | None = None
    release_velocity_error: float | None = None  # relative
    object_release_delay: float | None = None  # s from the release tick until the fingers lost contact
    offset: float = 0.0  # m along the object's long axis from its centre of mass, where it was grasped
    residual: float = 0.0  # m/s added to the ballistic horizontal release speed (Residual-physics' delta)
    release_speed_xy: float | None = None  # m/s, the commanded horizontal release speed (v_hat + residual)
    in_hand_turn: float | None = None  # deg the object turned against the fingers from the grasp to the open command
    lost_before_open: bool = False  # the fingers lost it before the open command (it slipped out in the swing)
    protective_stop: str | None = None

    def to_dict(self) -> dict:
        return asdict(self)


def stream_limits(cell: Cell) -> StreamLimits:
    lim = cell.limits
    return StreamLimits(lim.position_min, lim.position_max, lim.velocity)


def execute(sim: SimCell, cell: Cell, traj: JointTrajectory, actions: dict[str, object], after_tick=None):
    """Stream ``traj``; ``actions`` maps an event name to a callable fired on that event's tick."""
    events: dict[int, list] = {}
    for name, fire in actions.items():
        if name in traj.events:
            events.setdefault(traj.events[name], []).append((name, fire))
    return stream_trajectory(sim.robot, traj.q, traj.dt, stream_limits(cell), events, realtime=False,
                             after_tick=after_tick)


def grasp_angle(sim: SimCell, body: int) -> float:
    """Finger-closing direction across the object's long (x) axis (rad, about gravity)."""
    x = sim.object_rotation(body)[:, 0]
    return float(np.arctan2(x[1], x[0]) + np.pi / 2)


def surface_below(sim: SimCell, xy, z_floor: float) -> float:
    """Height (m above the bin floor at ``z_floor``) of the first surface a ray straight down meets at ``xy``: what
    a noise-free heightmap reads there."""
    hit = p.rayTest([xy[0], xy[1], z_floor + 0.5], [xy[0], xy[1], z_floor - 0.01], physicsClientId=sim.client)[0]
    return max(0.0, float(hit[3][2]) - z_floor) if hit[0] >= 0 else 0.0


def place_and_grasp(sim: SimCell, cell: Cell, arm, object_name: str,
                    approach_speed: float = LoopConfig.approach_speed, offset: float = 0.0,
                    min_grasp_height: float | None = None) -> tuple[int, np.ndarray, np.ndarray]:
    """Put one object near the workspace centre at a random yaw and grasp it top-down across its long (x) axis,
    ``offset`` m along that axis from its centre of mass (simulator truth), entering the descent at
    ``approach_speed`` (m/s, the loop's): at the centre of mass's height (``min_grasp_height`` None), or at the
    loop's height there (``grasp_height`` of the surface below, with that floor clearance, m). Returns (body,
    centre of mass before the grasp, grasp point), in m, base frame."""
    ws = cell.workspace
    centre = np.array([(ws.x[0] + ws.x[1]) / 2, (ws.y[0] + ws.y[1]) / 2])
    body = sim.place_object(object_name, centre + sim.rng.uniform(-GRASP_REGION, GRASP_REGION, 2),
                            yaw=float(sim.rng.uniform(-np.pi, np.pi)))
    com = np.asarray(sim.object_pose(body)[0], dtype=float)
    x = com + offset * sim.object_rotation(body)[:, 0]
    if min_grasp_height is not None:
        x[2] = ws.z_bottom + float(grasp_height(surface_below(sim, x, ws.z_bottom), LoopConfig.grasp_depth,
                                                min_grasp_height))
    grasp = plan_grasp(arm, cell.limits, np.array(sim.robot.getActualQ()), x, grasp_angle(sim, body), dt=cell.dt,
                       close_time=arm.gripper.close_time, ik_seed=cell.grasp_seed, approach_speed=approach_speed)
    execute(sim, cell, grasp.trajectory, {"gripper_close_command": lambda: sim.gripper.close(blocking=False)})
    return body, com, x


def in_hand_rotation(sim: SimCell, body: int) -> np.ndarray:
    """The object's orientation in the left finger's frame (3, 3): constant while it is held rigidly."""
    finger = p.getLinkState(sim.body, sim.link_index["finger_left"], physicsClientId=sim.client)[5]
    return np.array(p.getMatrixFromQuaternion(finger)).reshape(3, 3).T @ sim.object_rotation(body)


def run_single_throw(cell: Cell, object_name: str, box: int, seed: int = 0, backend: str = "ruckig",
                     drag_coefficient: float = 0.0, offset: float = 0.0, residual: float = 0.0) -> ThrowResult:
    """``offset``: m along the object's long axis from its centre of mass (``place_and_grasp``), grasped at the
    loop's grasp height (``LoopConfig.min_grasp_height``) when not 0, at the centre of mass's height when 0.
    ``residual``: m/s added to the ballistic horizontal release speed v_hat (the loop's ``speed_xy`` is
    v_hat + delta); ValueError unless v_hat + residual > 0, and the planner refuses a release speed over the
    arm's limit (``ReleaseSpeedTooHigh``) before anything moves."""
    if not 0 <= box < len(cell.boxes.targets):
        raise ValueError(f"box {box} is outside 0..{len(cell.boxes.targets) - 1}")
    check_offset(offset)
    arm = cell_arm(cell)
    target = cell.boxes.targets[box]
    v_hat = plan_release(target, cell.release.c_d, cell.release.c_h, cell.release.gravity).horizontal_speed
    if isinstance(residual, bool) or not isinstance(residual, int | float) or not np.isfinite(residual) \
            or not v_hat + residual > 0:
        raise ValueError(f"residual: {residual!r} m/s must be a finite number above -{v_hat:.3f} m/s (the ballistic "
                         f"horizontal speed to box {box}), so that the release speed is positive")
    res = ThrowResult(object=object_name, box=box, seed=seed, grasped=False, target=target.tolist(),
                      offset=float(offset), residual=float(residual), release_speed_xy=float(v_hat + residual))
    with SimCell(sim_spec(cell, seed), drag_coefficient=drag_coefficient) as sim:
        body, _, _ = place_and_grasp(sim, cell, arm, object_name, offset=offset,
                                     min_grasp_height=LoopConfig.min_grasp_height if offset else None)
        sim.robot.wait(0.1)
        res.grasped = sim.gripper.is_holding() and sim.in_contact_with_gripper(body)
        if not res.grasped:
            return res
        held_as = in_hand_rotation(sim, body)
        speed = None if residual == 0 else (v_hat + residual) * SQRT2  # the 45-degree release's |v|
        plan = plan_throw(arm, throw_input(cell, backend=backend), target, np.array(sim.robot.getActualQ()),
                          speed=speed)
        k_rel = plan.trajectory.events["release"]
        k_open = plan.trajectory.events["gripper_open_command"]
        measured = {}
        contact_lost = []

        def after(k: int) -> None:
            if k < k_open and not res.lost_before_open and not sim.in_contact_with_gripper(body):
                res.lost_before_open = True
            if k == k_open:
                res.in_hand_turn = float(np.degrees(rotation_angle(held_as.T @ in_hand_rotation(sim, body))))
            if k == k_rel:
                measured["pose"] = sim.robot.getActualTCPPose()
                measured["speed"] = sim.robot.getActualTCPSpeed()
            if k >= plan.trajectory.events["gripper_open_command"] and not contact_lost \
                    and not sim.in_contact_with_gripper(body):
                contact_lost.append(k)

        try:
            execute(sim, cell, plan.trajectory, {"gripper_open_command": lambda: sim.gripper.open(blocking=False)},
                    after_tick=after)
        except Exception as e:  # a protective stop mid-throw is a result, not a crash
            res.protective_stop = str(e)
        res.commanded_release_position = plan.release.position.tolist()
        res.commanded_release_velocity = plan.release.velocity.tolist()
        if measured:
            mp, mv = np.array(measured["pose"][:3]), np.array(measured["speed"][:3])
            res.measured_release_position, res.measured_release_velocity = mp.tolist(), mv.tolist()
            res.release_position_error = float(np.linalg.norm(mp - plan.release.position))
            res.release_velocity_error = float(np.linalg.norm(mv - plan.release.velocity) / plan.release.speed)
        if contact_lost:
            res.object_release_delay = (contact_lost[0] - k_rel) * cell.dt
        _track_landing(sim, body, target, res)
    return res


def _track_landing(sim: SimCell, body: int, target: np.ndarray, res: ThrowResult) -> None:
    prev, _ = sim.object_pose(body)
    t_end = sim.robot.time + FLIGHT_TIMEOUT
    while sim.robot.time < t_end:
        sim.robot.step_period()
        pos, _ = sim.object_pose(body)
        if res.landing_point is None and prev[2] > target[2] >= pos[2]:
            a = (prev[2] - target[2]) / (prev[2] - pos[2])
            res.landing_point = (prev + a * (pos - prev)).tolist()
        prev = pos
        if res.landing_point is not None and np.linalg.norm(sim.object_velocity(body)) < 1e-2:
            break
    res.rest_point = prev.tolist()
    if res.landing_point is not None:
        res.landing_error = float(np.linalg.norm(np.array(res.landing_point[:2]) - target[:2]))
    inside = sim.box_of(prev)
    below_top = prev[2] < target[2]
    res.landed_box = inside if (inside is not None and below_top) else None
    res.success = res.landed_box == res.box
