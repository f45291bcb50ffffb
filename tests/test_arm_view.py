"""``tossingbot.perception.arm_view.BinView``: where it says the arm is out of the side camera's view of the bin,
the heightmap is the one captured with the arm at home (checked on renders of the same moment, the arm as it is
and moved home); over the bin the arm shows in it."""

import dataclasses

import numpy as np
import pybullet as p
import pytest

from drivers.pybullet.camera import LazyFrame
from drivers.pybullet.cell import ARM_JOINTS, SimCell
from planning.grasp import plan_transfer
from planning.throw import plan_throw
from tossingbot.bench.single_throw import execute, place_and_grasp
from tossingbot.cell.arm import cell_arm, throw_input
from tossingbot.cell.config import load_cell
from tossingbot.cell.sim_spec import sim_spec
from tossingbot.perception.arm_view import BinView
from tossingbot.perception.heightmap import HeightmapSpec, heightmap_from_rgbd

STRIDE = 25  # control periods between the compared moments


def heightmaps(sim: SimCell, spec: HeightmapSpec, home) -> tuple:
    """The side camera's heightmap now, and the one of the same moment with the arm's joints at ``home``."""
    cam = sim.cameras["side"]
    state = sim.scene_state()
    names = {p.getJointInfo(sim.body, j, physicsClientId=sim.client)[1].decode(): j
             for j in range(p.getNumJoints(sim.body, physicsClientId=sim.client))}
    at_home = dict(zip([names[n] for n in ARM_JOINTS], home, strict=True))
    moved = dataclasses.replace(state, arm_q=tuple(at_home.get(j, q) for j, q in
                                                   zip(sim.mirror.arm_joints, state.arm_q, strict=True)))
    out = []
    for s in (state, moved):
        f = LazyFrame(cam, s, 0.0).frame()
        out.append(heightmap_from_rgbd(f.color, f.depth, cam.intrinsics, cam.extrinsics, spec))
    return tuple(out)


def same(a, b) -> bool:
    return np.array_equal(a.height, b.height) and np.array_equal(a.color, b.color)


@pytest.mark.parametrize("box", [0, 11])
def test_where_the_arm_is_out_of_view_the_heightmap_is_the_one_at_home(box):
    """A throw and the return home: the shoulder stands at the bin's back edge through the throw (in view); the
    arm leaves the view partway home. Where ``clear`` says so the heightmap is the one with the arm at home, and a
    capture at the exit tick is the capture made once home."""
    cell = load_cell()
    sim = SimCell(sim_spec(cell, seed=1))
    arm, spec, ws = cell_arm(cell), HeightmapSpec.from_workspace(cell.workspace), cell.workspace
    side = sim.cameras["side"]
    view = BinView(arm, side.extrinsics, side.intrinsics, ws.x, ws.y, ws.z_bottom)
    try:
        sim.drop_objects(["seen"], 6, region=((-0.33, -0.16), (-0.73, -0.27)))  # clear of the grasped ball
        place_and_grasp(sim, cell, arm, "ball")
        sim.robot.wait(0.1)
        assert sim.gripper.is_holding()
        seen = {"clear": 0, "in_view_shows_arm": 0, "in_view": 0, "shows_after_exit": 0}

        def check(k: int, q_planned, exit_k=None) -> None:
            if k % STRIDE and k != exit_k:
                return
            clear = view.clear(q_planned[k])
            with_arm, at_home = heightmaps(sim, spec, cell.home)
            if clear:
                seen["clear"] += 1
                assert same(with_arm, at_home), f"tick {k}: the arm is said to be out of view but shows"
            else:
                seen["in_view"] += 1
                seen["in_view_shows_arm"] += not same(with_arm, at_home)
            if k == exit_k:
                seen["at_exit"] = capture()

        def capture():
            f = side.read()
            return heightmap_from_rgbd(f.color, f.depth, side.intrinsics, side.extrinsics, spec)

        throw = plan_throw(arm, throw_input(cell), cell.boxes.targets[box], np.array(sim.robot.getTargetQ()))
        assert view.exit_tick(throw.trajectory.q) is None  # the shoulder is at the back edge when the throw ends
        release = throw.trajectory.events["release"]
        first, first_held = (view.first_clear_tick(throw.trajectory.q, held_until=h) for h in (0, release + 1))
        # an object in the fingers (up to HELD_REACH from the TCP) keeps the view blocked at least as long
        assert first_held is None or (first is not None and first_held >= first)
        execute(sim, cell, throw.trajectory, {"gripper_open_command": lambda: sim.gripper.open(blocking=False)},
                after_tick=lambda k: check(k, throw.trajectory.q))
        back = plan_transfer(np.array(sim.robot.getTargetQ()), cell.home, cell.limits, cell.dt)
        exit_k = view.exit_tick(back.q)
        assert exit_k is not None and 0 < exit_k < 0.8 * len(back.q)  # out of view for the last part of the way
        execute(sim, cell, back, {}, after_tick=lambda k: check(k, back.q, exit_k))
        assert seen["clear"] >= 5 and seen["in_view"] >= 20
        assert seen["in_view_shows_arm"] >= 10  # the arm does show where it is said to be in view
        home = capture()
        assert same(seen["at_exit"], home)  # captured at the exit tick = captured at home (the objects at rest)
    finally:
        sim.close()
