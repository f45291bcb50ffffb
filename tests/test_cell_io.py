"""The cell IO contract (``tossingbot.cell.io.CellIO``), its two implementations, and the keyed factories of
``tossingbot.cell``: drivers by name, UR grippers and cameras by type, gripper geometries by the cell file's name.

Nothing here connects to a robot: ``URCellIO`` is checked as a class.
"""

from __future__ import annotations

import inspect
from types import SimpleNamespace

import numpy as np
import pytest

from drivers.pybullet.spec import RELEASE_OPENING, GripperSpec
from planning.tool import GRIPPER_GEOMETRIES, GripperGeometry, gripper_geometry
from tossingbot.cell.config import DEFAULT_CELL, ConfigError, load_cell
from tossingbot.cell.drivers import CELL_IO_DRIVERS, build_cell_io, cell_io_driver
from tossingbot.cell.io import CellIO, Truth, grasp_aim
from tossingbot.cell.sim_io import SimCellIO, sim_cell_of
from tossingbot.cell.ur_config import CAMERA_SOURCES, UR_GRIPPER_DRIVERS
from tossingbot.cell.ur_io import CAMERA_PROVIDERS, UR_GRIPPER_BUILDERS, URCellIO, build_cameras, build_gripper


def protocol_members(proto) -> tuple[set[str], set[str], set[str]]:
    """(data attributes, properties, methods) a Protocol class declares itself."""
    own = {n: v for n, v in vars(proto).items() if not n.startswith("_")}
    props = {n for n, v in own.items() if isinstance(v, property)}
    methods = {n for n, v in own.items() if inspect.isfunction(v)}
    return set(proto.__annotations__), props, methods


def class_annotations(cls) -> set[str]:
    return {n for c in cls.__mro__ for n in getattr(c, "__annotations__", {})}


def contract_gaps(cls, proto=CellIO) -> list[str]:
    """What ``cls`` (a class, not an instance) lacks of ``proto``: each missing member, or a method whose
    parameters differ."""
    data, props, methods = protocol_members(proto)
    gaps = [f"attribute {n}" for n in sorted(data) if n not in class_annotations(cls) and not hasattr(cls, n)]
    for n in sorted(props):
        if not hasattr(cls, n):
            gaps.append(f"property {n}")
            continue
        want = inspect.signature(getattr(proto, n).fget).return_annotation
        v = inspect.getattr_static(cls, n)
        if not isinstance(v, property) and type(v).__name__ != want:
            gaps.append(f"property {n}: a class attribute {v!r}, not a {want}")
    for n in sorted(methods):
        impl = getattr(cls, n, None)
        if not callable(impl):
            gaps.append(f"method {n}")
            continue
        have, want = (list(inspect.signature(f).parameters) for f in (impl, getattr(proto, n)))
        if have != want:
            gaps.append(f"method {n}: parameters {have}, not {want}")
    return gaps


def test_the_contract_states_what_the_loop_uses():
    data, props, methods = protocol_members(CellIO)
    assert data == {"robot", "gripper", "side", "overhead", "side_pose"}
    assert props == {"realtime", "frames_in_control_loop", "has_truth", "stall_periods"}
    assert methods == {"now", "wait", "reset_if_empty", "will_reset", "note_grasp", "grasp_object", "note_aim",
                       "grasp_aim", "settle", "at_rest", "stop_reason", "truth", "close"}


@pytest.mark.parametrize("cls", [SimCellIO, URCellIO])
def test_both_cell_ios_implement_every_member(cls):
    assert contract_gaps(cls) == []


def test_the_structural_check_finds_a_missing_member():
    class NoSettle(SimCellIO):
        settle = None  # not callable

    class BadWait(SimCellIO):
        def wait(self, s, blocking=True) -> None: ...

    class StringRealtime(SimCellIO):
        realtime = "no"

    assert contract_gaps(NoSettle) == ["method settle"]
    assert contract_gaps(BadWait) == ["method wait: parameters ['self', 's', 'blocking'], not ['self', 'seconds']"]
    assert contract_gaps(StringRealtime) == ["property realtime: a class attribute 'no', not a bool"]


def test_the_flags_say_how_each_cell_streams():
    assert (SimCellIO.realtime, SimCellIO.frames_in_control_loop) == (False, True)
    assert (URCellIO.realtime, URCellIO.frames_in_control_loop) == (True, False)
    assert SimCellIO.has_truth is True and isinstance(inspect.getattr_static(URCellIO, "has_truth"), property)
    assert isinstance(inspect.getattr_static(URCellIO, "stall_periods"), property)  # [driver.ur] stall_periods


def test_a_simulated_cell_is_a_cell_io_with_the_planners_gripper_latency():
    cell = load_cell()
    io = SimCellIO(cell, seed=0, objects=["ball"], n_objects=1)
    try:
        assert isinstance(io, CellIO)
        assert sim_cell_of(io, "a test") is io.sim_cell
        # the loop throws with the simulated gripper's latency; it is the planners' (plan-throw, the benches)
        assert io.gripper.actuation_latency == gripper_geometry(cell.gripper).open_latency == 0.065
        assert io.stop_reason() is None and isinstance(io.truth(), Truth)
        np.testing.assert_array_equal(io.side_pose, io.side.extrinsics)  # no calibration: the simulator's truth
    finally:
        io.close()


def test_the_truth_names_what_a_grasp_went_for_held_or_not():
    """``grasp_object``: the object whose bounding box lies nearest the grasp point in x-y (within AIM_RADIUS),
    so a mix's failed grasps count against the object they went for (per-object grasp success)."""
    from drivers.pybullet.bin import AIM_RADIUS

    io = SimCellIO(load_cell(), seed=0, objects=["ball"], n_objects=1)
    try:
        sim = io.sim_cell
        sim.clear_objects()
        sim.place_object("rod", (1.52, 0.0))  # 16 cm long along x
        sim.place_object("cube", (1.52, 0.10))  # 4 cm
        assert io.grasp_object([1.58, 0.0, 0.5]) == "rod"  # on the rod's end, 7 cm from the cube's box
        assert io.grasp_object([1.52, 0.06, 0.0]) == "cube"  # 2 cm from the cube, 4.5 cm from the rod
        assert io.grasp_object([1.52, 0.12 + AIM_RADIUS + 0.01, 0.0]) is None  # nothing within AIM_RADIUS
    finally:
        io.close()


def test_the_truth_says_where_on_its_object_a_grasp_went_as_it_lay_before():
    """``note_aim`` then ``grasp_aim``: the grasp point in the object's frame as it lay at ``note_aim`` (a grasp
    that pushed it does not move the answer) and the closing direction against its long axis."""
    import pybullet as p

    from drivers.pybullet.objects import SHAPES

    io = SimCellIO(load_cell(), seed=0, objects=["ball"], n_objects=1)
    try:
        sim = io.sim_cell
        sim.clear_objects()
        yaw = 0.7
        body = sim.place_object("hammer", (1.52, 0.0), yaw=yaw)
        com, rot = sim.object_frame(body)
        yaw = float(np.arctan2(rot[1, 0], rot[0, 0]))  # as it settled
        head = np.array([0.14, 0.03, 0.0])  # on the head, 3 cm to one side (the hammer's parts frame)
        point = com + rot @ (head - SHAPES["hammer"].center_of_mass)
        io.note_aim()
        pushed = p.getQuaternionFromEuler([0, 0, yaw + 0.3])
        p.resetBasePositionAndOrientation(body, com + np.array([0.03, 0.03, 0.0]), pushed,
                                          physicsClientId=sim.client)  # the grasp pushed it
        aim = io.grasp_aim(point, yaw + np.pi / 2 + np.pi)  # across the long axis, the wrist the other way round
        np.testing.assert_allclose(aim.in_object, head, atol=1e-6)
        assert aim.angle == pytest.approx(np.pi / 2) and abs(aim.x_axis_z) < 0.05
        assert io.grasp_aim(com + np.array([0.0, 0.3, 0.0]), yaw) is None  # no object within reach of the point
        io.note_aim()  # now the pushed pose counts
        assert not np.allclose(io.grasp_aim(point, yaw).in_object, head, atol=0.01)
    finally:
        io.close()
    assert URCellIO.grasp_aim(None, [0, 0, 0], 0.0) is None  # a real cell cannot tell


def test_a_grasp_aims_angle_is_its_closing_direction_against_the_long_axis_modulo_a_half_turn():
    flat = np.eye(3)
    assert grasp_aim([0, 0, 0], flat, 0.0).angle == 0.0
    assert grasp_aim([0, 0, 0], flat, np.pi).angle == 0.0  # the same two fingers, swapped
    assert grasp_aim([0, 0, 0], flat, -np.pi / 4).angle == pytest.approx(3 * np.pi / 4)
    standing = np.array([[0.0, 1, 0], [0, 0, 1], [1, 0, 0]])  # columns: x axis straight up
    assert grasp_aim([0, 0, 0], standing, 0.0).x_axis_z == pytest.approx(1.0)


def test_a_thrown_object_rolling_on_the_table_is_final_for_its_box_before_it_rests():
    """``at_rest(since, box_only=True)``: a ball rolling on the table outside the boxes can enter no box (final
    at once); one rolling inside a box, or asked for its rest point, is awaited as before."""
    import pybullet as p

    cell = load_cell()
    io = SimCellIO(cell, seed=0, objects=["ball"], n_objects=1)
    try:
        sim = io.sim_cell
        ball = sim.add_object("ball", [1.52, 0.0, cell.table_height + 0.04])
        io.held = ball
        since = io.now()
        io.wait(0.3)
        for xy, box_only, final in (((1.52, 0.0), True, True), ((1.52, 0.0), False, False),
                                    (cell.boxes.targets[7, :2], True, False)):
            z = cell.table_height + 0.04
            p.resetBasePositionAndOrientation(ball, [*xy, z], [0, 0, 0, 1], physicsClientId=sim.client)
            p.resetBaseVelocity(ball, [0.5, 0, 0], [0, 0, 0], physicsClientId=sim.client)
            assert sim.box_of([*xy, z]) == (None if final or not box_only else 7)
            assert io.at_rest(since, box_only) == final, (xy, box_only)
        p.resetBasePositionAndOrientation(ball, [1.52, 0.0, cell.table_height - 3.0], [0, 0, 0, 1],
                                          physicsClientId=sim.client)  # fell off the table
        p.resetBaseVelocity(ball, [0, 0, -5.0], [0, 0, 0], physicsClientId=sim.client)
        assert io.at_rest(since, box_only=True) and not io.at_rest(since)
        assert not io.at_rest(io.now(), box_only=True)  # never before SETTLE_MIN
    finally:
        io.close()


def test_the_truth_says_where_the_thrown_object_came_down_through_the_box_tops():
    """``Truth.crossing_point``: the first downward crossing of the boxes' top height after the grasp, on the
    ballistic path (a ball let go 0.3 m above a box, moving 0.2 m/s sideways), once the gripper is commanded
    open: a fall while it is commanded closed (in a throw, the backswing in the fingers) is not one."""
    import pybullet as p

    cell = load_cell()
    io = SimCellIO(cell, seed=0, objects=["ball"], n_objects=1)
    try:
        sim = io.sim_cell
        top, (x0, y0) = float(cell.boxes.targets[7, 2]), cell.boxes.targets[7, :2]
        ball = sim.add_object("ball", [x0, y0, top + 0.3])
        io.held = ball
        io.gripper.close(blocking=False)
        io.wait(0.5)
        assert io.truth().crossing_point is None and io.truth().rest_point[2] < top  # fell while "holding"
        p.resetBasePositionAndOrientation(ball, [x0, y0, top + 0.3], [0, 0, 0, 1], physicsClientId=sim.client)
        io.gripper.open(blocking=False)
        io.wait(0.01)
        assert io.truth().crossing_point is None  # not yet down through the top
        p.resetBaseVelocity(ball, [0.2, 0, 0], [0, 0, 0], physicsClientId=sim.client)
        io.wait(1.0)
        truth = io.truth()
        t = np.sqrt(2 * 0.3 / cell.release.gravity)
        np.testing.assert_allclose(truth.crossing_point, [x0 + 0.2 * t, y0, top], atol=2e-3)
        assert truth.box == 7 and truth.rest_point[2] < top
    finally:
        io.close()


def test_only_the_simulated_cell_has_a_simulator():
    with pytest.raises(TypeError, match=r"--video x.mp4 needs the simulator \(driver 'sim'\); this cell is a "
                                        r"SimpleNamespace"):
        sim_cell_of(SimpleNamespace(), "--video x.mp4")


def test_the_simulated_gripper_opens_with_the_geometrys_latency():
    g = GripperGeometry(name="slow", open_latency=0.2)
    spec = GripperSpec.from_geometry(g, finger_speed=0.1)
    assert spec.open_latency == pytest.approx(0.2, abs=1e-15)
    assert spec.command_delay == pytest.approx(0.2 - RELEASE_OPENING / 2 / 0.1)
    assert (spec.tcp_offset, spec.max_opening) == (g.tcp_offset, g.max_opening)
    with pytest.raises(ValueError, match=r"GripperGeometry 'fast': open_latency = 0.005 s is below the 0.01 s"):
        GripperSpec.from_geometry(GripperGeometry(name="fast", open_latency=0.005))


# ------------------------------------------------------------------------------------------ keyed factories
def test_an_unknown_gripper_in_the_cell_file_names_the_known_ones(tmp_path):
    text = DEFAULT_CELL.read_text()
    assert text.count('name = "rg2"') == 1
    path = tmp_path / "cell.toml"
    path.write_text(text.replace('name = "rg2"', 'name = "2f85"'))
    known = ", ".join(sorted(GRIPPER_GEOMETRIES))
    with pytest.raises(ConfigError, match=rf"cell.toml: 'gripper.name': unknown gripper '2f85'; known: {known}$"):
        load_cell(path)


def test_gripper_geometry_names_the_known_ones():
    assert gripper_geometry("rg2") is GRIPPER_GEOMETRIES["rg2"]
    with pytest.raises(ValueError, match=r"^unknown gripper 'robotiq'; known: rg2$"):
        gripper_geometry("robotiq")


def test_an_unknown_driver_names_the_known_ones():
    from tossingbot.loop.settings import RunSettings

    assert set(CELL_IO_DRIVERS) == {"sim", "ur"} and CELL_IO_DRIVERS["sim"].simulated
    with pytest.raises(ValueError, match=r"^driver 'kuka' must be one of sim, ur$"):
        cell_io_driver("kuka")
    with pytest.raises(ValueError, match=r"^driver 'kuka' must be one of sim, ur$"):
        build_cell_io("kuka", load_cell(), seed=0, objects=["ball"], n_objects=1)
    with pytest.raises(ValueError, match=r"^driver 'kuka' must be one of sim, ur$"):
        RunSettings(driver="kuka")


def test_the_ur_driver_checks_its_settings_before_connecting(tmp_path):
    check = cell_io_driver("ur").check
    with pytest.raises(ValueError, match="driver 'ur' needs the side camera's calibration file"):
        check(DEFAULT_CELL, None)
    with pytest.raises(ValueError, match=r"calibration file '.*nope.json' \(RunSettings.calibration\) does not exist"):
        check(DEFAULT_CELL, str(tmp_path / "nope.json"))
    cell_io_driver("sim").check(DEFAULT_CELL, None)  # the simulator needs nothing more


def test_the_ur_factories_are_keyed_by_the_names_the_config_accepts():
    assert tuple(UR_GRIPPER_BUILDERS) == UR_GRIPPER_DRIVERS
    assert tuple(CAMERA_PROVIDERS) == CAMERA_SOURCES


def test_an_unknown_ur_gripper_or_camera_type_names_the_known_ones():
    with pytest.raises(ValueError, match=r"^\[driver.ur\] gripper = '2f85' has no UR driver; known: rg2, robotiq$"):
        build_gripper(SimpleNamespace(gripper="2f85"), robot=None)
    with pytest.raises(ValueError, match=r"^\[driver.ur\] cameras = 'kinect' is not a camera source; known: "
                                         r"realsense, ursim$"):
        build_cameras(load_cell(), SimpleNamespace(cameras="kinect"), None, ["ball"], 1)
