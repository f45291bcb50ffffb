import sys
import threading

import numpy as np
import pinocchio as pin
import pytest

from planning.errors import InvalidInput, Unreachable
from planning.kinematics import (
    dh_fk_flange,
    fk,
    ik,
    ik_all,
    jacobian,
    load_ur5,
    pose_error,
    ur5_urdf_path,
)
from planning.tool import RG2, GripperGeometry, tcp_in_tool0


def random_q(rng, arm, n):
    return rng.uniform(arm.q_min, arm.q_max, size=(n, 6))


def test_urdf_is_found_through_package_metadata():
    p = ur5_urdf_path()
    assert p.name == "ur5_robot.urdf" and p.exists()


def test_dh_table_matches_the_urdf(arm, rng):
    tool0 = arm.model.getFrameId("tool0")
    for q in random_q(rng, arm, 200):
        pin.framesForwardKinematics(arm.model, arm.data, q)
        T_urdf = arm.world_in_base @ arm.data.oMf[tool0].homogeneous
        dp, dr = pose_error(T_urdf, dh_fk_flange(q))
        assert dp < 1e-9 and dr < 1e-9  # the URDF writes pi/2 as 1.57079632679


def test_tcp_is_the_gripper_offset_along_tool0_z(arm, rng):
    tool0 = arm.model.getFrameId("tool0")
    for q in random_q(rng, arm, 20):
        pin.framesForwardKinematics(arm.model, arm.data, q)
        T_tool0 = arm.world_in_base @ arm.data.oMf[tool0].homogeneous
        np.testing.assert_allclose(fk(arm, q), T_tool0 @ tcp_in_tool0(RG2), atol=1e-12)
    assert tcp_in_tool0(RG2)[2, 3] == RG2.tcp_offset


def test_base_frame_is_the_ur_controller_base(arm):
    # UR's zero pose in the controller base frame: flange at (a2 + a3, -(d4 + d6), d1 - d5), tool z along -y
    T = fk(arm, np.zeros(6))
    np.testing.assert_allclose(T[:3, 3], [-0.81725, -0.19145 - RG2.tcp_offset, 0.089159 - 0.09465], atol=1e-9)
    np.testing.assert_allclose(T[:3, 2], [0, -1, 0], atol=1e-9)


def test_jacobian_matches_finite_differences(arm, rng):
    for q in random_q(rng, arm, 10):
        J = jacobian(arm, q)
        qd = rng.normal(size=6)
        h = 1e-7
        T1, T0 = fk(arm, q + h * qd), fk(arm, q - h * qd)
        v_fd = (T1[:3, 3] - T0[:3, 3]) / (2 * h)
        dR = (T1[:3, :3] - T0[:3, :3]) / (2 * h) @ fk(arm, q)[:3, :3].T
        w_fd = np.array([dR[2, 1], dR[0, 2], dR[1, 0]])
        np.testing.assert_allclose(J[:3] @ qd, v_fd, atol=1e-6)
        np.testing.assert_allclose(J[3:] @ qd, w_fd, atol=1e-6)


def test_ik_round_trips_10000_random_reachable_poses(arm):
    rng = np.random.default_rng(2024)
    worst_p = worst_r = 0.0
    for q in random_q(rng, arm, 10_000):
        T = fk(arm, q)
        q_ik = ik(arm, T)  # no seed: any branch
        dp, dr = pose_error(fk(arm, q_ik), T)
        worst_p, worst_r = max(worst_p, dp), max(worst_r, dr)
        assert np.all(q_ik >= arm.q_min) and np.all(q_ik <= arm.q_max)
    assert worst_p < 1e-6 and worst_r < 1e-6


def test_ik_with_the_generating_seed_returns_the_same_configuration(arm, rng):
    for q in random_q(rng, arm, 300):
        np.testing.assert_allclose(ik(arm, fk(arm, q), seed=q), q, atol=1e-7)


def test_ik_all_returns_eight_distinct_verified_branches_for_a_generic_pose(arm):
    q = np.array([0.3, -1.2, 1.4, -1.0, 1.1, 0.4])
    T = fk(arm, q)
    sols = ik_all(arm, T, seed=q)
    assert len(sols) == 8
    for s in sols:
        dp, dr = pose_error(fk(arm, s), T)
        assert dp < 1e-9 and dr < 1e-9
    # sorted nearest-first; the first is the generator
    np.testing.assert_allclose(sols[0], q, atol=1e-7)
    d = np.linalg.norm(sols - q, axis=1)
    assert np.all(np.diff(d) >= -1e-12)


def test_ik_respects_tighter_joint_limits(arm):
    # the nearest-to-seed wrap must stay inside the limits: elbow is limited to +-pi
    q = np.array([0.3, -1.2, 3.0, -1.0, 1.1, 0.4])
    q_ik = ik(arm, fk(arm, q), seed=np.array([0, 0, 6.0, 0, 0, 0]))
    assert -np.pi <= q_ik[2] <= np.pi


def test_unreachable_pose_raises_with_the_distance(arm):
    T = np.eye(4)
    T[:3, 3] = [1.5, 0.2, 0.1]
    with pytest.raises(Unreachable, match=r"1\.5\d* m from the base origin"):
        ik(arm, T)
    assert len(ik_all(arm, T)) == 0


@pytest.mark.parametrize("bad", [np.full((4, 4), np.nan), np.eye(3)])
def test_bad_pose_input_raises(arm, bad):
    with pytest.raises(InvalidInput):
        ik(arm, bad)


def test_nan_joint_vector_raises(arm):
    with pytest.raises(InvalidInput, match="finite"):
        fk(arm, np.array([0, np.nan, 0, 0, 0, 0]))


def test_gripper_geometry_validates():
    with pytest.raises(ValueError, match="tcp_offset"):
        GripperGeometry(tcp_offset=float("nan"))
    with pytest.raises(ValueError, match="must equal tcp_offset"):
        GripperGeometry(tcp_offset=0.3)


def test_fk_and_jacobian_from_two_threads_on_the_cached_arm_match_sequential_calls():
    """Pinocchio's rule is one Data per thread: the cached arm hands each thread its own, so concurrent
    fk/jacobian calls give exactly the sequential answers (a shared Data mixes them up)."""
    arm = load_ur5()
    assert arm is load_ur5()  # the shared, cached model
    qs = np.random.default_rng(11).uniform(arm.q_min, arm.q_max, size=(300, 6))
    want = [(fk(arm, q), jacobian(arm, q)) for q in qs]
    got: dict[str, list] = {}
    datas: dict[str, pin.Data] = {}
    start = threading.Barrier(2)

    def work(name: str, order) -> None:
        start.wait()
        out = [None] * len(qs)
        for _ in range(3):
            for i in order:
                out[i] = (fk(arm, qs[i]), jacobian(arm, qs[i]))
        got[name] = out
        datas[name] = arm.data  # kept alive past the thread's end

    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads as often as possible: between the FK and the read of its frames
    try:
        threads = [threading.Thread(target=work, args=("forward", range(len(qs)))),
                   threading.Thread(target=work, args=("backward", range(len(qs) - 1, -1, -1)))]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
    finally:
        sys.setswitchinterval(old)
    assert set(got) == {"forward", "backward"}
    for name, out in got.items():
        for i, ((T, J), (T0, J0)) in enumerate(zip(out, want, strict=True)):
            np.testing.assert_array_equal(T, T0, err_msg=f"{name} thread, fk of sample {i}")
            np.testing.assert_array_equal(J, J0, err_msg=f"{name} thread, jacobian of sample {i}")
    mine = arm.data
    assert datas["forward"] is not datas["backward"] and mine is not datas["forward"] and mine is not datas["backward"]
