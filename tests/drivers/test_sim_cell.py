import numpy as np
import pybullet as p
import pytest

from drivers.interface import CommandRejected, Gripper, ProtectiveStop, RGBDCamera, RobotControl, RobotReceive
from planning.kinematics import fk
from tossingbot.cell.sim_spec import build_sim_cell


@pytest.fixture
def sim():
    s = build_sim_cell(seed=3)
    yield s
    s.close()


def test_the_sim_drivers_meet_the_interfaces(sim):
    assert isinstance(sim.robot, RobotControl) and isinstance(sim.robot, RobotReceive)
    assert isinstance(sim.gripper, Gripper)
    assert all(isinstance(c, RGBDCamera) for c in sim.cameras.values())


def test_pybullet_tcp_agrees_with_pinocchio_within_half_a_millimetre(sim, arm):
    rng = np.random.default_rng(0)
    joints = sim.robot._joints
    for _ in range(50):
        q = rng.uniform(-np.pi, np.pi, 6)
        for j, v in zip(joints, q, strict=True):  # test-only: teleport to compare the two kinematic models
            p.resetJointState(sim.body, j, v, physicsClientId=sim.client)
        pose = np.array(sim.robot.getActualTCPPose())
        T = fk(arm, q)
        assert np.linalg.norm(pose[:3] - T[:3, 3]) < 5e-4
        R = np.array(p.getMatrixFromQuaternion(p.getLinkState(sim.body, sim.link_index["tcp"],
                                                              computeForwardKinematics=True,
                                                              physicsClientId=sim.client)[5])).reshape(3, 3)
        assert np.allclose(R, T[:3, :3], atol=1e-6)


def test_the_arm_moves_through_its_motors_and_holds_under_gravity(sim):
    q0 = np.array(sim.robot.getActualQ())
    sim.robot.wait(1.0)
    assert np.max(np.abs(np.array(sim.robot.getActualQ()) - q0)) < 1e-4
    target = q0 + np.array([0.3, -0.2, 0.25, 0.1, -0.2, 0.4])
    sim.robot.moveJ(target, 1.0, 2.0)
    assert np.max(np.abs(np.array(sim.robot.getActualQ()) - target)) < 1e-3
    assert sim.robot.getTimestamp() > 0.5  # it took simulated time


def test_same_seed_same_world():
    a, b = build_sim_cell(seed=11), build_sim_cell(seed=11)
    try:
        ba, bb = a.drop_objects(["seen"], 6), b.drop_objects(["seen"], 6)
        for x, y in zip(ba, bb, strict=True):
            np.testing.assert_array_equal(a.object_pose(x)[0], b.object_pose(y)[0])
    finally:
        a.close()
        b.close()


def test_drop_twelve_objects_into_the_workspace(sim):
    bodies = sim.drop_objects(["seen"], 12)
    assert len(bodies) == 12 and len(sim.objects_in_workspace()) == 12
    names = set(sim.objects.values())
    assert names <= {"ball", "cube", "rod", "hammer"} and len(names) > 1


def test_the_bin_is_refilled_when_empty(sim):
    assert sim.refill_if_empty(["cube"], 3) and len(sim.objects) == 3
    assert not sim.refill_if_empty(["cube"], 3)
    for body in list(sim.objects):  # throw them all out of the workspace (test-only teleport)
        p.resetBasePositionAndOrientation(body, [1.0, 0.0, -0.15], [0, 0, 0, 1], physicsClientId=sim.client)
    assert sim.refill_if_empty(["ball", "rod"], 4) and len(sim.objects) == 4
    assert len(sim.objects_in_workspace()) == 4


def test_an_object_that_fell_under_the_table_is_not_in_the_bin(sim):
    sim.drop_objects(["cube"], 2)
    body = next(iter(sim.objects))
    p.resetBasePositionAndOrientation(body, [0.0, -0.5, -0.6], [0, 0, 0, 1], physicsClientId=sim.client)
    assert body not in sim.objects_in_workspace() and len(sim.objects_in_workspace()) == 1


URDF = """<robot name="{name}"><link name="body">
  <inertial><mass value="{mass}"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
  <visual><geometry><box size="0.04 0.04 0.04"/></geometry></visual>{collision}
</link></robot>"""
BOX = '<collision><geometry><box size="0.04 0.04 0.04"/></geometry></collision>'


@pytest.mark.parametrize("text, message", [
    (URDF.format(name="ok", mass=0.1, collision=BOX), None),
    ("<robot name=", "cannot be loaded by PyBullet"),
    (URDF.format(name="m0", mass=0.0, collision=BOX), r"its base link has mass 0.0 kg; every link needs a mass > 0"),
    (URDF.format(name="nc", mass=0.1, collision=""), r"has no <collision> geometry"),
    (URDF.format(name="mesh", mass=0.1, collision=BOX).replace('<box size="0.04 0.04 0.04"/></geometry></visual>',
                                                               '<mesh filename="gone.obj"/></geometry></visual>'),
     "cannot be loaded by PyBullet"),
])
def test_a_urdf_object_the_bin_cannot_hold_is_refused_naming_the_file(tmp_path, text, message):
    from drivers.pybullet.objects import resolve_objects

    path = tmp_path / "object.urdf"
    path.write_text(text)
    if message is None:
        assert resolve_objects([str(path), "cube"]) == [str(path), "cube"]
    else:
        with pytest.raises(ValueError, match=rf"object URDF {path}.*{message}"):
            resolve_objects([str(path)])


TWO_LINKS = """<robot name="dumbbell">
  <link name="base"><inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/>
    </inertial>{box}</link>
  <link name="head"><inertial><mass value="0.3"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/>
    </inertial>{box}</link>
  <joint name="fix" type="fixed"><parent link="base"/><child link="head"/><origin xyz="0.12 0 0"/></joint>
</robot>"""


def test_a_multi_link_objects_centre_of_mass_is_over_all_its_links(sim, tmp_path):
    path = tmp_path / "dumbbell.urdf"
    path.write_text(TWO_LINKS.format(box=BOX))
    body = sim.add_object(str(path), [0.1, -0.5, 0.1], yaw=np.pi / 2)
    base = np.array(p.getBasePositionAndOrientation(body, physicsClientId=sim.client)[0])
    com, _ = sim.object_pose(body)
    # 0.3 kg of the 0.4 kg is 0.12 m along the base's x axis, turned to the base frame's y by the yaw
    np.testing.assert_allclose(com - base, [0.0, 0.09, 0.0], atol=1e-6)
    np.testing.assert_allclose(sim.point_in_object(body, com), 0.0, atol=1e-9)
    np.testing.assert_allclose(sim.point_in_object(body, base), [-0.09, 0.0, 0.0], atol=1e-6)
    sim.remove_object(body)
    assert body not in sim._link_masses


def test_run_settings_refuse_unknown_objects_before_anything_is_built(tmp_path):
    from tossingbot.loop.settings import RunSettings

    with pytest.raises(ValueError, match=r"unknown object or set 'spoon'"):
        RunSettings(objects=["seen", "spoon"])
    (tmp_path / "flat.urdf").write_text(URDF.format(name="nc", mass=0.1, collision=""))
    with pytest.raises(ValueError, match=r"has no <collision> geometry"):
        RunSettings(objects=[str(tmp_path / "flat.urdf")])


def test_bad_commands_are_rejected_and_nothing_moves(sim):
    q0 = np.array(sim.robot.getActualQ())
    for bad in ([np.nan] * 6, [0.0] * 5, [np.inf, 0, 0, 0, 0, 0]):
        with pytest.raises(CommandRejected):
            sim.robot.servoJ(bad, 0, 0, 0.002, 0.05, 300)
    with pytest.raises(CommandRejected, match="lookahead"):
        sim.robot.servoJ(q0.tolist(), 0, 0, 0.002, 0.5, 300)
    with pytest.raises(CommandRejected, match="speed"):
        sim.robot.moveJ(q0, speed=5.0)
    far = [5.0, 0.0, 0.3, 0.0, 3.14, 0.0]  # 5 m away: a real controller refuses it, and so must the simulated one
    with pytest.raises(CommandRejected, match=r"moveL pose \[5.0, 0.0, 0.3, 0.0, 3.14, 0.0\] is out of reach: .* "
                                              r"mm and .* deg from it \(tolerance 1 mm, 0.57 deg\); nothing moved"):
        sim.robot.moveL(far, 0.25, 1.2)
    sim.robot.wait(0.2)
    assert np.max(np.abs(np.array(sim.robot.getActualQ()) - q0)) < 1e-4
    assert not sim.robot.isProtectiveStopped()


def test_limit_violations_trip_a_protective_stop_until_recovery(sim):
    q0 = np.array(sim.robot.getActualQ())
    with pytest.raises(ProtectiveStop, match="beyond its limits"):
        sim.robot.servoJ((q0 + np.array([0, 0, 5.0, 0, 0, 0])).tolist(), 0, 0, 0.002, 0.05, 300)
    assert sim.robot.isProtectiveStopped() and sim.robot.getSafetyMode() == 3
    with pytest.raises(ProtectiveStop):
        sim.robot.moveJ(q0)
    with pytest.raises(CommandRejected, match="5 s"):
        sim.robot.unlockProtectiveStop()
    sim.robot.recover()
    assert not sim.robot.isProtectiveStopped()
    sim.robot.moveJ(q0 + 0.1)
    with pytest.raises(ProtectiveStop, match="needs"):  # a 0.1 rad step in 2 ms = 50 rad/s
        sim.robot.servoJ((q0 + 0.2).tolist(), 0, 0, 0.002, 0.05, 300)


def test_driving_into_the_table_is_a_protective_stop(sim, arm):
    from planning.grasp import top_down_orientation
    from planning.kinematics import ik

    T = np.eye(4)
    T[:3, :3] = top_down_orientation(0.0)
    T[:3, 3] = [0.0, -0.5, sim.spec.table_height - 0.05]  # 5 cm into the table
    q_in = ik(arm, T, seed=np.array(sim.robot.getActualQ()))
    with pytest.raises(ProtectiveStop, match="collision"):
        sim.robot.moveJ(q_in, 0.5, 1.0)
    assert sim.robot.isProtectiveStopped()
    sim.robot.wait(0.3)
    assert np.max(np.abs(sim.robot.getActualQd())) < 1e-2  # holds at rest
    sim.robot.recover()  # as on a UR: after the unlock the arm may back away from the contact that stopped it
    pose = np.array(sim.robot.getActualTCPPose())
    sim.robot.moveL((pose + np.array([0, 0, 0.1, 0, 0, 0])).tolist(), 0.2, 1.0)
    assert not sim.robot.isProtectiveStopped()
    assert sim.robot.getActualTCPPose()[2] == pytest.approx(pose[2] + 0.1, abs=2e-3)


def test_gripper_closes_on_a_cube_and_on_nothing(sim):
    sim.gripper.close()
    assert sim.gripper.width() < 1e-3 and not sim.gripper.is_holding()
    sim.gripper.open()
    assert sim.gripper.width() == pytest.approx(sim.spec.gripper.max_opening, abs=1e-3)
    assert 0 < sim.gripper.actuation_latency < 0.2


def test_the_coupled_fingers_do_not_drift_apart(sim):
    """The fingers' coupling holds their openings equal, not only their speeds: pushed 2.5 cm apart, they close
    together to nothing (not "holding" at a leftover offset) and open together."""
    import pybullet as p

    p.resetJointState(sim.body, sim.link_index["finger_left"], 0.03, physicsClientId=sim.client)
    sim.gripper.close()
    assert max(sim.finger_openings()) < 1e-3 and not sim.gripper.is_holding()
    sim.gripper.open()
    assert sim.finger_openings() == pytest.approx((0.055, 0.055), abs=1e-3)


def test_tool_output_0_drives_the_gripper_like_an_rg2(sim):
    sim.robot.setToolDigitalOut(0, True)
    sim.robot.wait(0.6)
    assert sim.gripper.width() < 1e-3
    sim.robot.setToolDigitalOut(0, False)
    sim.robot.wait(0.6)
    assert sim.gripper.width() > 0.1


def test_camera_projects_where_it_renders(sim):
    cam = sim.cameras["side"]
    K, T = cam.intrinsics.matrix, cam.extrinsics
    ball = sim.add_object("ball", [0.1, -0.45, sim.spec.table_height + 0.02])
    frame = cam.read()
    assert frame.color.shape == (480, 640, 3) and frame.depth.dtype == np.float32
    c = np.linalg.inv(T) @ np.array([0.1, -0.45, sim.spec.table_height + 0.02, 1.0])
    u, v = (K @ (c[:3] / c[2]))[:2]
    # the ball's silhouette (where the depth is shorter than the table behind it) is centred on (u, v)
    sim.remove_object(ball)
    empty = cam.read().depth
    mask = (empty - frame.depth) > 0.01
    vs, us = np.nonzero(mask)
    assert abs(us.mean() - u) < 1.0 and abs(vs.mean() - v) < 1.0
    # metric depth of the table plane at a pixel: ray-plane intersection
    ray = np.linalg.inv(K) @ np.array([320.0, 400.0, 1.0])
    d_world = T[:3, :3] @ ray
    z_expected = (sim.spec.table_height - T[2, 3]) / d_world[2]
    assert empty[400, 320] == pytest.approx(z_expected, abs=1e-3)


def test_depth_noise_is_off_by_default_and_seeded_when_on():
    a, b = build_sim_cell(seed=5, noise=True), build_sim_cell(seed=5, noise=True)
    try:
        da, db = a.cameras["side"].read().depth, b.cameras["side"].read().depth
        np.testing.assert_array_equal(da, db)
        clean = build_sim_cell(seed=5).cameras["side"].read().depth
        diff = (da - clean)[clean > 0]
        assert 0.0005 < diff.std() < 0.01
    finally:
        a.close()
        b.close()


def test_drag_slows_a_falling_ball():
    def fall(cd):
        s = build_sim_cell(seed=0, drag_coefficient=cd)
        try:
            body = s.add_object("ball", [0.6, 0.6, 1.0])
            p.resetBaseVelocity(body, [3.0, 0.0, 3.0], physicsClientId=s.client)  # test-only launch
            s.robot.wait(0.4)
            return s.object_pose(body)[0][0]
        finally:
            s.close()

    assert fall(0.47) < fall(0.0) - 0.005
