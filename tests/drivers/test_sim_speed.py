"""The simulator's speed settings keep its behaviour: sleeping objects wake on contact and can be grasped; the
one-query protective-stop check is the per-body check; lazy frames render bit-identical images; the [sim]
keys of a cell file reach the simulator."""

import dataclasses
import re

import numpy as np
import pybullet as p
import pytest

from drivers.interface import ProtectiveStop
from drivers.pybullet.cell import SimCell
from drivers.pybullet.spec import SimCellSpec
from tossingbot.cell.config import ConfigError, load_cell
from tossingbot.cell.sim_spec import sim_spec


def _cell(seed: int = 0, noise: bool = False, **settings) -> SimCell:
    return SimCell(dataclasses.replace(sim_spec(load_cell(), seed), **settings), noise=noise)


def _asleep(sim: SimCell, body: int) -> bool:
    """Bullet clears a sleeping body's velocities; an awake body under gravity never has exactly zero."""
    v, w = p.getBaseVelocity(body, physicsClientId=sim.client)
    return not any(v) and not any(w)


# ---------------------------------------------------------------- object sleeping
def test_sleeping_is_off_by_default_and_resting_objects_stay_awake():
    assert SimCellSpec().object_sleeping is False and SimCellSpec().substeps == 2
    assert sim_spec(load_cell()).object_sleeping is True  # configs/sim.toml's [sim] turns it on
    sim = _cell(object_sleeping=False)
    try:
        cube = sim.place_object("cube", (0.0, -0.5), settle=3.0)
        assert not _asleep(sim, cube)
    finally:
        sim.close()


def test_a_sleeping_object_wakes_when_a_thrown_object_hits_it():
    """A ball rolled into a resting cube pushes it as far whether the cube was asleep or not."""

    def push(sleeping: bool) -> tuple[bool, float]:
        sim = _cell(object_sleeping=sleeping)
        try:
            cube = sim.place_object("cube", (0.0, -0.5), settle=3.0)
            was_asleep = _asleep(sim, cube)
            before = sim.object_pose(cube)[0]
            ball = sim.add_object("ball", [-0.1, -0.5, sim.spec.table_height + 0.025])
            p.resetBaseVelocity(ball, [2.0, 0.0, 0.0], physicsClientId=sim.client)  # test-only: a thrown object
            sim.robot.wait(0.5)
            return was_asleep, float(sim.object_pose(cube)[0][0] - before[0])
        finally:
            sim.close()

    (asleep_off, pushed_awake), (asleep_on, pushed_asleep) = push(False), push(True)
    assert not asleep_off and asleep_on
    assert pushed_awake > 0.02
    assert pushed_asleep == pytest.approx(pushed_awake, abs=1e-3)


def test_removing_an_object_wakes_the_ones_resting_on_it():
    sim = _cell(object_sleeping=True)
    try:
        base = sim.place_object("cube", (0.0, -0.5), settle=0.3)
        top = sim.add_object("cube", [0.0, -0.5, sim.spec.table_height + 0.061])
        sim.robot.wait(3.0)
        assert _asleep(sim, base) and _asleep(sim, top)
        z0 = sim.object_pose(top)[0][2]
        sim.remove_object(base)
        sim.robot.wait(0.5)
        assert sim.object_pose(top)[0][2] < z0 - 0.03  # fell onto the table, not left floating asleep
    finally:
        sim.close()


def test_a_grasp_of_a_sleeping_object_holds_through_the_lift():
    from planning.grasp import plan_grasp
    from tossingbot.bench.single_throw import execute, grasp_angle
    from tossingbot.cell.arm import cell_arm

    cell = load_cell()
    arm = cell_arm(cell)
    sim = SimCell(dataclasses.replace(sim_spec(cell, 0), object_sleeping=True))
    try:
        rod = sim.place_object("rod", (0.02, -0.48), yaw=0.4, settle=3.0)
        assert _asleep(sim, rod)
        com, _ = sim.object_pose(rod)
        grasp = plan_grasp(arm, cell.limits, np.array(sim.robot.getActualQ()), com, grasp_angle(sim, rod),
                           dt=cell.dt, close_time=arm.gripper.close_time, ik_seed=cell.grasp_seed)
        execute(sim, cell, grasp.trajectory, {"gripper_close_command": lambda: sim.gripper.close(blocking=False)})
        sim.robot.wait(0.3)
        assert sim.gripper.is_holding() and sim.in_contact_with_gripper(rod)
        assert sim.object_pose(rod)[0][2] > com[2] + 0.05
        assert not _asleep(sim, rod)
    finally:
        sim.close()


def test_sleep_settings_are_validated():
    with pytest.raises(ValueError, match="sleep_threshold"):
        SimCellSpec(sleep_threshold=0.0)
    with pytest.raises(ValueError, match="object_sleeping"):
        SimCellSpec(object_sleeping=1)
    with pytest.raises(ValueError, match="substeps"):
        SimCellSpec(substeps=1.5)
    with pytest.raises(ValueError, match="substeps"):
        SimCellSpec(substeps=0)


# ---------------------------------------------------------------- one contact query per period
def _per_body_contacts(sim: SimCell) -> list:
    """The check as it was: one getContactPoints query per scene body."""
    return [(b, list(p.getContactPoints(bodyA=sim.body, bodyB=b, physicsClientId=sim.client)))
            for b in sim._static_bodies()]


def test_the_one_query_check_equals_the_per_body_check_and_stops_on_the_table(arm):
    from planning.grasp import top_down_orientation
    from planning.kinematics import ik

    sim = _cell(seed=3)
    try:
        sim.drop_objects(["seen"], 4, settle=0.5)  # object contacts in the arm's query too, once it reaches them
        periods = {"compared": 0, "with_scene_contact": 0}

        def compare(_t: float) -> None:
            one = sim.robot._scene_contacts()
            assert one == _per_body_contacts(sim)
            periods["compared"] += 1
            periods["with_scene_contact"] += any(points for _, points in one)

        sim.robot.add_post_period_hook(compare)
        T = np.eye(4)
        T[:3, :3] = top_down_orientation(0.0)
        T[:3, 3] = [0.0, -0.5, sim.spec.table_height - 0.05]  # 5 cm into the table
        q_in = ik(arm, T, seed=np.array(sim.robot.getActualQ()))
        with pytest.raises(ProtectiveStop, match=r"collision of .* with the scene"):
            sim.robot.moveJ(q_in, 0.5, 1.0)
        sim.robot.recover()  # the exempt contacts are filtered from the same query
        pose = np.array(sim.robot.getActualTCPPose())
        sim.robot.moveL((pose + np.array([0, 0, 0.1, 0, 0, 0])).tolist(), 0.2, 1.0)
        assert not sim.robot.isProtectiveStopped()
        assert periods["with_scene_contact"] > 0 and periods["compared"] > 2500
    finally:
        sim.close()


def test_a_collision_in_the_last_period_of_a_move_still_stops(arm):
    """The check runs after every period's physics: a move that ends in the table stops on its way in."""
    from planning.grasp import top_down_orientation
    from planning.kinematics import ik

    sim = _cell(seed=3)
    try:
        T = np.eye(4)
        T[:3, :3] = top_down_orientation(0.0)
        T[:3, 3] = [0.1, -0.45, sim.spec.table_height - 0.01]  # 1 cm into the table: only the last periods touch
        q_in = ik(arm, T, seed=np.array(sim.robot.getActualQ()))
        with pytest.raises(ProtectiveStop, match="collision"):
            sim.robot.moveJ(q_in, 1.0, 1.4)
    finally:
        sim.close()


# ---------------------------------------------------------------- substeps
def test_substeps_set_the_physics_time_step():
    for n in (1, 2, 4):
        sim = _cell(substeps=n)
        try:
            step = p.getPhysicsEngineParameters(physicsClientId=sim.client)["fixedTimeStep"]
            assert step == pytest.approx(sim.spec.dt / n)
            q = np.array(sim.robot.getActualQ()) + 0.1
            sim.robot.moveJ(q)
            assert np.max(np.abs(np.array(sim.robot.getActualQ()) - q)) < 1e-3
        finally:
            sim.close()


# ---------------------------------------------------------------- lazy frames
def _same(a, b) -> bool:
    return (np.array_equal(a.color, b.color) and np.array_equal(a.depth, b.depth)
            and a.color.dtype == b.color.dtype and a.depth.dtype == b.depth.dtype and a.timestamp == b.timestamp)


def test_a_snapshot_renders_bit_identical_to_an_eager_read_later():
    sim = _cell(seed=2)
    try:
        bodies = sim.drop_objects(["seen"], 6, settle=0.05)  # still falling: every frame differs
        sim.robot.moveJ(np.array(sim.robot.getActualQ()) + np.array([0.3, 0.2, 0, 0, 0, 0]), asynchronous=True)
        pairs = []
        for _ in range(3):
            for name, cam in sim.cameras.items():
                pairs.append((name, cam.read(), cam.snapshot()))
            sim.robot.wait(0.04)
        assert not any(lazy.rendered for _, _, lazy in pairs)
        sim.remove_object(bodies[0])  # the object set changes before the frames are looked at
        sim.add_object("hammer", [0.1, -0.5, 0.0])
        sim.robot.wait(0.2)
        for name, cam in sim.cameras.items():
            pairs.append((name, cam.read(), cam.snapshot()))
        sim.robot.wait(0.3)
        name, first, _ = pairs[0]
        assert not np.array_equal(first.depth, sim.cameras[name].read().depth)  # the scene moved on
        for _, eager, lazy in reversed(pairs):  # newest first: the older ones need the mirror rebuilt
            assert _same(eager, lazy)
            assert lazy.rendered
        assert sim.mirror.rebuilds >= 1
    finally:
        sim.close()


def test_a_snapshot_of_the_textured_calibration_plate_is_bit_identical(tmp_path):
    import cv2

    from drivers.pybullet.spec import PlateSpec

    texture = tmp_path / "checker.png"
    cv2.imwrite(str(texture), (np.indices((64, 64, 3)).sum(0) // 8 % 2 * 255).astype(np.uint8))
    spec = dataclasses.replace(sim_spec(load_cell(), 0), plate=PlateSpec(str(texture), (0.2, 0.15)))
    sim = SimCell(spec)
    try:
        sim.robot.moveJ([1.5708, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])  # the plate in the side camera's view
        cam = sim.cameras["side"]
        eager, lazy = cam.read(), cam.snapshot()
        sim.robot.moveJ([1.3, -1.4, 1.5708, -1.5708, -1.5708, 0.5])
        assert not np.array_equal(eager.color, cam.read().color)
        assert _same(eager, lazy)
    finally:
        sim.close()


def test_snapshots_leave_the_physics_unchanged():
    def run(snapshots: bool) -> list:
        sim = _cell(seed=4)
        try:
            bodies = sim.drop_objects(["seen"], 5, settle=0.02)
            frames = []
            for _ in range(10):
                sim.robot.wait(0.02)
                if snapshots:
                    frames.append(sim.cameras["overhead"].snapshot())
                    _ = frames[-1].depth
            return [sim.object_pose(b)[0].tolist() + sim.object_pose(b)[1].tolist() for b in bodies]
        finally:
            sim.close()

    assert run(True) == run(False)


def test_noise_is_drawn_when_a_snapshot_is_rendered():
    a, b = _cell(seed=5, noise=True), _cell(seed=5, noise=True)
    try:
        lazy = b.cameras["side"].snapshot()
        eager = a.cameras["side"].read()  # the first draw from a's generator
        assert _same(eager, lazy)  # the first draw from b's generator, made now
        clean = _cell(seed=5)
        try:
            assert not np.array_equal(clean.cameras["side"].read().depth, eager.depth)
        finally:
            clean.close()
    finally:
        a.close()
        b.close()


# ---------------------------------------------------------------- the cell file's [sim] section
def test_the_cell_files_sim_section_reaches_the_simulator(tmp_path):
    from tossingbot.cell.config import DEFAULT_CELL

    text = re.sub(r"^\[sim\]\n(?:(?!\[).*\n)*", "", DEFAULT_CELL.read_text(), flags=re.MULTILINE)  # its own [sim]
    assert "[sim]" not in text
    good = tmp_path / "fast.toml"
    good.write_text(text + "\n[sim]\nsubsteps = 1\nobject_sleeping = true\nsleep_threshold = 0.002\n"
                           "finger_spinning_friction = 0.0\n")
    spec = sim_spec(load_cell(good))
    assert (spec.substeps, spec.object_sleeping, spec.sleep_threshold) == (1, True, 0.002)
    assert spec.gripper.spinning_friction == 0.0 and sim_spec(load_cell()).gripper.spinning_friction > 0
    default = sim_spec(load_cell(DEFAULT_CELL))
    assert (default.substeps, default.object_sleeping) == (2, True)
    plain = tmp_path / "plain.toml"
    plain.write_text(text)
    assert (sim_spec(load_cell(plain)).substeps, sim_spec(load_cell(plain)).object_sleeping) == (2, False)
    for body, match in (("substeps = 0", "sim.substeps"), ("object_sleeping = 1", "sim.object_sleeping"),
                        ("sleep_threshold = -1.0", "sim.sleep_threshold"), ("sleeping = true", "unknown key"),
                        ("finger_spinning_friction = -0.001", "sim.finger_spinning_friction"),
                        ("finger_spinning_friction = nan", "sim.finger_spinning_friction")):
        bad = tmp_path / "bad.toml"
        bad.write_text(text + f"\n[sim]\n{body}\n")
        with pytest.raises(ConfigError, match=match):
            load_cell(bad)
