"""Throw planning in a configured cell: ties ``planning`` to a ``Cell`` and writes the JSON contract."""

from __future__ import annotations

import numpy as np

from planning.errors import InvalidInput
from planning.grasp import top_down_orientation
from planning.kinematics import ArmModel, fk, ik, load_ur5
from planning.release import ReleaseConfiguration
from planning.throw import ThrowInput, ThrowPlan, plan_throw
from planning.tool import gripper_geometry
from tossingbot.cell.config import Cell


def cell_arm(cell: Cell) -> ArmModel:
    """The UR5 with the cell's gripper TCP."""
    return load_ur5(gripper_geometry(cell.gripper))


def post_grasp_state(cell: Cell, arm: ArmModel, xy=None, theta: float = 0.0) -> np.ndarray:
    """Joint angles (rad) after a top-down grasp at ``xy`` (default: the workspace centre), lifted to
    ``cell.post_grasp_height`` above the workspace bottom; IK seeded from the cell's grasp seed."""
    ws = cell.workspace
    if xy is None:
        xy = (0.5 * (ws.x[0] + ws.x[1]), 0.5 * (ws.y[0] + ws.y[1]))
    T = np.eye(4)
    T[:3, :3] = top_down_orientation(theta)
    T[:3, 3] = [xy[0], xy[1], ws.z_bottom + cell.post_grasp_height]
    return ik(arm, T, seed=cell.grasp_seed)


def throw_input(cell: Cell, release_latency: float | None = None, backend: str = "ruckig",
                release_cfg: ReleaseConfiguration | None = None, min_tcp_height: float | None = None) -> ThrowInput:
    """The cell's inputs to ``planning.throw.plan_throw``.

    From ``cell``: the release constants c_d, c_h (m), the velocity margin and gravity (m/s^2) of
    ``[release]``, the control period ``dt`` (s) and the joint limits. ``release_latency`` (s) defaults to
    the cell gripper's ``GripperGeometry.open_latency`` (``planning/tool.py``, the one source of the
    gripper's timing); a cell IO that knows its gripper's actuation latency passes that instead.
    ``release_cfg`` is a precomputed ``optimal_release`` for the same constants (None: computed and cached
    on the first plan); ``min_tcp_height`` (m, base z) is the floor the TCP must keep above (None: no check).
    """
    latency = gripper_geometry(cell.gripper).open_latency if release_latency is None else release_latency
    rel = cell.release
    return ThrowInput(limits=cell.limits, c_d=rel.c_d, c_h=rel.c_h, dt=cell.dt, gravity=rel.gravity,
                      release_latency=latency, velocity_margin=rel.velocity_margin, release_cfg=release_cfg,
                      min_tcp_height=min_tcp_height, backend=backend)


def plan_cell_throw(cell: Cell, target, start_q=None, backend: str = "ruckig", release_latency: float | None = None,
                    speed: float | None = None, arm: ArmModel | None = None) -> ThrowPlan:
    """Plan a throw to ``target`` (m, base frame) from ``start_q`` (rad; default: the post-grasp state) with the
    cell's ``throw_input`` (``release_latency`` in s, default the gripper's; ``speed`` in m/s, default ballistic).
    A target below the cell's table top is refused (``InvalidInput``)."""
    t = np.asarray(target, dtype=float)
    if t.shape == (3,) and np.all(np.isfinite(t)) and t[2] < cell.table_height:
        raise InvalidInput(f"target z = {t[2]:.4f} m is below the table top (z = {cell.table_height:.4f} m in "
                           f"{cell.name!r}): the object would land on the table first")
    arm = arm or cell_arm(cell)
    q0 = post_grasp_state(cell, arm) if start_q is None else np.asarray(start_q, dtype=float)
    return plan_throw(arm, throw_input(cell, release_latency=release_latency, backend=backend), target, q0,
                      speed=speed)


def throw_plan_json(plan: ThrowPlan, cell: Cell, arm: ArmModel, target) -> dict:
    """The ``plan-throw`` JSON contract (ARCHITECTURE.md) plus a few descriptive fields."""
    tr = plan.trajectory
    k = tr.events["release"]
    T = fk(arm, tr.q[k])
    out = {
        "dt": tr.dt,
        "joint_names": list(tr.joint_names),
        "t": tr.t.tolist(),
        "q": tr.q.tolist(),
        "qd": tr.qd.tolist(),
        "qdd": tr.qdd.tolist(),
        "release_index": k,
        "release_position": plan.release.position.tolist(),
        "release_velocity": plan.release.velocity.tolist(),
        "tcp_in_tool0": arm.tcp_in_tool0.tolist(),
        "limits": cell.limits.to_dict(),
    }
    out["extra"] = {
        "backend": plan.backend,
        "target": np.asarray(target, dtype=float).tolist(),
        "events": dict(tr.events),
        "release_speed": plan.release.speed,
        "max_release_speed": plan.max_speed,
        "speed_margin": plan.speed_margin,
        "fk_release_position": T[:3, 3].tolist(),
        "duration": tr.duration,
        "cell": str(cell.path),
    }
    return out
