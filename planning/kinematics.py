"""UR5 kinematics: Pinocchio model from example-robot-data plus the gripper TCP.

Frames: every pose here is in the robot base frame, the UR controller's ``base`` frame (URDF link
``base``; it is the URDF root ``base_link`` turned by pi about z), so FK matches ur_rtde's
``getActualTCPPose`` for a controller configured with the same TCP. Poses are 4x4 homogeneous
transforms (metres); joint vectors are 6 radians in the order of ``JOINT_NAMES``.

IK: the closed form of the UR's spherical-wrist-free geometry (all 8 branches; Hawkins, "Analytic
inverse kinematics for the Universal Robots UR-5/UR-10 arms", 2013) gives candidates, each refined by
damped least squares on the Pinocchio model to machine precision, then each joint is wrapped by
multiples of 2 pi to the value nearest the seed that lies inside the joint limits.

Threads: Pinocchio's rule is one ``pin.Data`` (scratch space) per thread. An ``ArmModel`` shares its
immutable ``pin.Model`` and hands every thread its own ``pin.Data`` (``ArmModel.data``, created on the
thread's first call), so the cached ``load_ur5()`` arm may be used from several threads at once.
"""

from __future__ import annotations

import functools
import importlib.metadata
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from planning.errors import InvalidInput, Unreachable
from planning.tool import RG2, GripperGeometry, tcp_in_tool0

JOINT_NAMES = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
               "wrist_1_joint", "wrist_2_joint", "wrist_3_joint")

# UR5 (CB3) Denavit-Hartenberg parameters, metres (Universal Robots' published table).
UR5_DH_D = np.array([0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823])
UR5_DH_A = np.array([0.0, -0.425, -0.39225, 0.0, 0.0, 0.0])
UR5_DH_ALPHA = np.array([np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0])


def ur5_urdf_path(joint_limited: bool = False) -> Path:
    """Locate the UR5 URDF shipped by the ``example-robot-data`` distribution (via package metadata)."""
    name = "ur5_joint_limited_robot.urdf" if joint_limited else "ur5_robot.urdf"
    dist = importlib.metadata.distribution("example-robot-data")
    for f in dist.files or ():
        if f.name == name and "ur_description" in str(f):
            return Path(dist.locate_file(f))
    raise FileNotFoundError(f"{name} not found in the example-robot-data distribution ({dist.version})")


@dataclass(frozen=True, eq=False)
class ArmModel:
    """A loaded arm: Pinocchio model, frame ids, the base transform and joint limits.

    Build it with :func:`load_ur5`; pass it to the functions of this module. The model is never written
    after loading; the scratch ``data`` is per thread (see :attr:`data`).
    """

    model: pin.Model
    tcp_frame: int
    base_in_world: np.ndarray  # 4x4: URDF base frame in the Pinocchio world (= base_link)
    world_in_base: np.ndarray  # its inverse
    q_min: np.ndarray  # rad
    q_max: np.ndarray  # rad
    gripper: GripperGeometry
    tcp_in_tool0: np.ndarray  # 4x4
    _local: threading.local = field(default_factory=threading.local, init=False, repr=False)

    @property
    def data(self) -> pin.Data:
        """This thread's Pinocchio scratch data for ``model`` (created on the thread's first use, then reused)."""
        try:
            return self._local.data
        except AttributeError:
            d = self._local.data = self.model.createData()
            return d


@functools.lru_cache(maxsize=8)
def load_ur5(gripper: GripperGeometry = RG2) -> ArmModel:
    """Load the UR5 with a TCP frame ``tcp`` at ``gripper.tcp_offset`` along tool0 z."""
    model = pin.buildModelFromUrdf(str(ur5_urdf_path()))
    tool0 = model.getFrameId("tool0")
    T_tcp = tcp_in_tool0(gripper)
    f0 = model.frames[tool0]
    placement = f0.placement * pin.SE3(T_tcp[:3, :3], T_tcp[:3, 3])
    tcp = model.addFrame(pin.Frame("tcp", f0.parentJoint, tool0, placement, pin.FrameType.OP_FRAME))
    data = model.createData()
    q0 = pin.neutral(model)
    pin.framesForwardKinematics(model, data, q0)
    base = data.oMf[model.getFrameId("base")].homogeneous.copy()
    return ArmModel(model=model, tcp_frame=tcp, base_in_world=base,
                    world_in_base=np.linalg.inv(base),
                    q_min=np.array(model.lowerPositionLimit), q_max=np.array(model.upperPositionLimit),
                    gripper=gripper, tcp_in_tool0=T_tcp)


def _check_q(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape != (6,):
        raise InvalidInput(f"joint vector must have shape (6,), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise InvalidInput(f"joint vector must be finite, got {q.tolist()}")
    return q


def fk(arm: ArmModel, q: np.ndarray) -> np.ndarray:
    """TCP pose in the base frame (4x4) for joint angles ``q`` (rad)."""
    q = _check_q(q)
    data = arm.data
    pin.framesForwardKinematics(arm.model, data, q)
    return _base_from_world(arm) @ data.oMf[arm.tcp_frame].homogeneous


def fk_frames(arm: ArmModel, q: np.ndarray, frames: tuple[str, ...]) -> np.ndarray:
    """Positions (k, 3) in the base frame of the named URDF frames, e.g. ``("wrist_1_link", "tcp")``."""
    q = _check_q(q)
    data = arm.data
    pin.framesForwardKinematics(arm.model, data, q)
    Tb = _base_from_world(arm)
    out = np.empty((len(frames), 3))
    for i, name in enumerate(frames):
        fid = arm.model.getFrameId(name)
        if fid >= arm.model.nframes:
            raise InvalidInput(f"unknown frame {name!r}")
        out[i] = Tb[:3, :3] @ data.oMf[fid].translation + Tb[:3, 3]
    return out


def jacobian(arm: ArmModel, q: np.ndarray) -> np.ndarray:
    """TCP Jacobian (6x6): rows [v; w] of the TCP's linear and angular velocity in base-frame axes.

    Pinocchio's LOCAL_WORLD_ALIGNED convention (velocity of the TCP origin), rotated into the base frame.
    """
    q = _check_q(q)
    J = pin.computeFrameJacobian(arm.model, arm.data, q, arm.tcp_frame, pin.LOCAL_WORLD_ALIGNED)
    R = _base_from_world(arm)[:3, :3]
    out = np.empty((6, 6))
    out[:3] = R @ J[:3]
    out[3:] = R @ J[3:]
    return out


def tcp_velocity(arm: ArmModel, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """Linear velocity (3,) of the TCP in the base frame (m/s) for joint velocities ``qd`` (rad/s)."""
    return jacobian(arm, q)[:3] @ np.asarray(qd, dtype=float)


def _base_from_world(arm: ArmModel) -> np.ndarray:
    return arm.world_in_base


# ----------------------------------------------------------------------------------------------------
# Inverse kinematics
# ----------------------------------------------------------------------------------------------------

def _dh_transform(theta: float, i: int) -> np.ndarray:
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = np.cos(UR5_DH_ALPHA[i]), np.sin(UR5_DH_ALPHA[i])
    return np.array([[ct, -st * ca, st * sa, UR5_DH_A[i] * ct],
                     [st, ct * ca, -ct * sa, UR5_DH_A[i] * st],
                     [0.0, sa, ca, UR5_DH_D[i]],
                     [0.0, 0.0, 0.0, 1.0]])


def analytic_ik_flange(T: np.ndarray) -> np.ndarray:
    """All closed-form IK branches (k <= 8, k x 6, each joint in (-pi, pi]) for a flange pose.

    ``T`` is the pose of the DH flange (= URDF ``tool0``) in the base frame. Where the wrist is singular
    (sin q5 = 0) q6 is indeterminate and set to 0. Returns an empty array when the pose is out of reach.
    """
    d4, d6 = UR5_DH_D[3], UR5_DH_D[5]
    a2, a3 = UR5_DH_A[1], UR5_DH_A[2]
    p = T[:3, 3]
    p5 = p - d6 * T[:3, 2]  # origin of the wrist-2 joint frame
    r5 = np.hypot(p5[0], p5[1])
    sols = []
    if r5 < d4 - 1e-12:
        return np.empty((0, 6))
    Ti = _rigid_inv(T)
    phi = np.arccos(np.clip(d4 / r5, -1.0, 1.0))
    psi = np.arctan2(p5[1], p5[0])
    for q1 in (psi + phi + np.pi / 2, psi - phi + np.pi / 2):
        s1, c1 = np.sin(q1), np.cos(q1)
        c5 = (p[0] * s1 - p[1] * c1 - d4) / d6
        if abs(c5) > 1.0 + 1e-9:
            continue
        a5 = np.arccos(np.clip(c5, -1.0, 1.0))
        for q5 in (a5, -a5):
            s5 = np.sin(q5)
            if abs(s5) < 1e-9:
                q6 = 0.0
            else:
                q6 = np.arctan2((-Ti[1, 0] * s1 + Ti[1, 1] * c1) / s5, (Ti[0, 0] * s1 - Ti[0, 1] * c1) / s5)
            T01 = _dh_transform(q1, 0)
            T45 = _dh_transform(q5, 4)
            T56 = _dh_transform(q6, 5)
            T14 = _rigid_inv(T01) @ T @ _rigid_inv(T45 @ T56)
            p13 = T14 @ np.array([0.0, -d4, 0.0, 1.0]) - np.array([0.0, 0.0, 0.0, 1.0])
            n13 = np.linalg.norm(p13[:3])
            c3 = (n13 ** 2 - a2 ** 2 - a3 ** 2) / (2 * a2 * a3)
            if abs(c3) > 1.0 + 1e-9:
                continue
            a3c = np.arccos(np.clip(c3, -1.0, 1.0))
            for q3 in (a3c, -a3c):
                q2 = -np.arctan2(p13[1], -p13[0]) + np.arcsin(np.clip(a3 * np.sin(q3) / n13, -1.0, 1.0))
                T12 = _dh_transform(q2, 1)
                T23 = _dh_transform(q3, 2)
                T34 = _rigid_inv(T12 @ T23) @ T14
                q4 = np.arctan2(T34[1, 0], T34[0, 0])
                sols.append([q1, q2, q3, q4, q5, q6])
    if not sols:
        return np.empty((0, 6))
    return np.angle(np.exp(1j * np.array(sols)))  # wrap to (-pi, pi]


def dh_fk_flange(q: np.ndarray) -> np.ndarray:
    """Flange pose from the DH table (base frame); used to cross-check the URDF."""
    T = np.eye(4)
    for i in range(6):
        T = T @ _dh_transform(q[i], i)
    return T


def pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(position error in m, rotation error in rad) between two poses."""
    dp = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    R = T_a[:3, :3].T @ T_b[:3, :3]
    # atan2 form: accurate near zero, where arccos((tr R - 1) / 2) loses half the digits
    s = 0.5 * np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    ang = float(np.arctan2(s, 0.5 * (np.trace(R) - 1.0)))
    return dp, ang


def _refine(arm: ArmModel, T_target: np.ndarray, q: np.ndarray, iters: int = 20,
            damping: float = 1e-9, tol: float = 1e-12) -> tuple[np.ndarray, float, float]:
    """Damped least-squares Newton steps on the Pinocchio model towards ``T_target`` (base frame)."""
    Tw = arm.base_in_world @ T_target
    oMtarget = pin.SE3(Tw[:3, :3], Tw[:3, 3])
    q = q.copy()
    model, data = arm.model, arm.data
    for _ in range(iters):
        pin.framesForwardKinematics(model, data, q)
        err = pin.log6(data.oMf[arm.tcp_frame].actInv(oMtarget)).vector  # local frame error
        if np.dot(err, err) < tol * tol:
            break
        J = pin.computeFrameJacobian(model, data, q, arm.tcp_frame, pin.LOCAL)
        Jl = pin.Jlog6(data.oMf[arm.tcp_frame].actInv(oMtarget))
        A = Jl @ J
        dq = np.linalg.solve(A.T @ A + damping * np.eye(6), A.T @ err)
        q += dq
    pin.framesForwardKinematics(model, data, q)
    T = _base_from_world(arm) @ data.oMf[arm.tcp_frame].homogeneous
    dp, dr = pose_error(T, T_target)
    return q, dp, dr


def _rigid_inv(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def wrap_to_limits(cands: np.ndarray, seed: np.ndarray, q_min: np.ndarray, q_max: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Shift each joint of each candidate (k x 6) by a multiple of 2 pi to the value nearest ``seed``
    inside [q_min, q_max]. Returns (wrapped k x 6, valid mask k): invalid where no shift fits."""
    k0 = np.round((seed - cands) / (2 * np.pi))
    opts = cands[None] + 2 * np.pi * (k0[None] + np.array([-1.0, 0.0, 1.0])[:, None, None])  # 3 x k x 6
    inside = (opts >= q_min - 1e-12) & (opts <= q_max + 1e-12)
    dist = np.where(inside, np.abs(opts - seed), np.inf)
    pick = np.argmin(dist, axis=0)
    wrapped = np.take_along_axis(opts, pick[None], axis=0)[0]
    valid = np.all(np.isfinite(np.take_along_axis(dist, pick[None], axis=0)[0]), axis=1)
    return wrapped, valid


def _prepare(arm: ArmModel, T_tcp: np.ndarray, seed: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    T_tcp = np.asarray(T_tcp, dtype=float)
    if T_tcp.shape != (4, 4) or not np.all(np.isfinite(T_tcp)):
        raise InvalidInput(f"target pose must be a finite 4x4 matrix, got shape {T_tcp.shape}")
    seed = np.zeros(6) if seed is None else _check_q(seed)
    cands = analytic_ik_flange(T_tcp @ _rigid_inv(arm.tcp_in_tool0))
    if len(cands) == 0:
        return cands, seed
    wrapped, valid = wrap_to_limits(cands, seed, arm.q_min, arm.q_max)
    wrapped = wrapped[valid]
    return wrapped[np.argsort(np.linalg.norm(wrapped - seed, axis=1))], seed


def ik_all(arm: ArmModel, T_tcp: np.ndarray, seed: np.ndarray | None = None,
           pos_tol: float = 1e-9, rot_tol: float = 1e-9) -> np.ndarray:
    """All IK branches (k x 6, k <= 8) of a TCP pose (base frame) inside the joint limits.

    Each joint is wrapped to the value nearest ``seed`` (default zeros); rows are sorted by distance to
    the seed. Returns an empty (0, 6) array if the pose is unreachable.
    """
    cands, seed = _prepare(arm, T_tcp, seed)
    out: list[np.ndarray] = []
    for c in cands:
        q, dp, dr = _refine(arm, T_tcp, c)
        if dp > pos_tol or dr > rot_tol:
            continue
        if any(np.max(np.abs(q - o)) < 1e-6 for o in out):
            continue  # the same branch twice (at a wrist or shoulder singularity)
        out.append(q)
    return np.array(out) if out else np.empty((0, 6))


def ik(arm: ArmModel, T_tcp: np.ndarray, seed: np.ndarray | None = None,
       pos_tol: float = 1e-9, rot_tol: float = 1e-9) -> np.ndarray:
    """The IK branch nearest ``seed`` (rad, inside the joint limits) for a TCP pose in the base frame.

    Raises:
        Unreachable: no branch reaches the pose within ``pos_tol`` m / ``rot_tol`` rad inside the limits.
    """
    cands, seed = _prepare(arm, T_tcp, seed)
    for c in cands:  # nearest first; the closed form is exact, so the first one nearly always verifies
        q, dp, dr = _refine(arm, T_tcp, c)
        if dp <= pos_tol and dr <= rot_tol and np.all(q >= arm.q_min) and np.all(q <= arm.q_max):
            return q
    p = np.asarray(T_tcp)[:3, 3]
    raise Unreachable(
        f"no IK solution inside the joint limits for TCP position {np.round(p, 4).tolist()} m "
        f"({np.linalg.norm(p):.3f} m from the base origin; the UR5 reaches about 0.85 m to the flange, "
        f"{0.85 + arm.gripper.tcp_offset:.3f} m to this TCP at most)")
