"""The whole simulated cell: one PyBullet client with the scene, the UR5 + gripper, cameras and objects."""

from __future__ import annotations

import numpy as np
import pybullet as p

from drivers.pybullet.assets import robot_urdf
from drivers.pybullet.camera import RenderMirror, SceneState, SimCamera
from drivers.pybullet.gripper import SimGripper
from drivers.pybullet.objects import SHAPES, create_object, object_half_height, resolve_objects
from drivers.pybullet.robot import SimRobot
from drivers.pybullet.scene import box_index_at, build_scene
from drivers.pybullet.spec import SimCellSpec

ARM_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
              "wrist_1_joint", "wrist_2_joint", "wrist_3_joint")
# links whose contact with the static scene is a collision (everything from the upper arm out)
COLLIDING_LINKS = ("upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link", "ee_link",
                   "gripper_body", "finger_left", "finger_right")
AIR_DENSITY = 1.2  # kg/m^3
DROP_MARGIN = 0.12  # m kept free between dropped objects and the workspace edge
BELOW_TABLE = 0.05  # m: an object this far below the table top has fallen through it (not in the bin any more)


def _load_arm(client: int, spec: SimCellSpec) -> int:
    """The UR5 + gripper (+ plate) body, base at the origin turned by pi about z."""
    return p.loadURDF(str(robot_urdf(spec.gripper, plate=spec.plate)), [0, 0, 0],
                      p.getQuaternionFromEuler([0, 0, np.pi]), useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE,
                      physicsClientId=client)


def _texture_plate(client: int, spec: SimCellSpec, body: int, link: int) -> None:
    """The calibration board's image on the plate's face."""
    tex = p.loadTexture(str(spec.plate.texture), physicsClientId=client)
    p.changeVisualShape(body, link, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1], physicsClientId=client)


class SimCell:
    """The simulated TossingBot cell.

    Args:
        spec: the cell description.
        noise: enable the cameras' depth/colour noise model.
        drag_coefficient: quadratic aerodynamic drag coefficient C_d of the objects (0 = off, as in the paper's
            simulator); the force is -0.5 rho C_d A |v| v with each object's frontal area A.
    """

    def __init__(self, spec: SimCellSpec, noise: bool = False, drag_coefficient: float = 0.0):
        if not (np.isfinite(drag_coefficient) and drag_coefficient >= 0):
            raise ValueError(f"drag_coefficient must be finite and >= 0, got {drag_coefficient!r}")
        self.spec = spec
        self.rng = np.random.default_rng(spec.seed)
        self.client = c = p.connect(p.DIRECT)
        p.resetSimulation(physicsClientId=c)
        p.setPhysicsEngineParameter(fixedTimeStep=spec.dt / spec.substeps, numSolverIterations=spec.solver_iterations,
                                    deterministicOverlappingPairs=1, physicsClientId=c)
        p.setGravity(0, 0, -spec.gravity, physicsClientId=c)
        self.scene = build_scene(c, spec)
        self.body = _load_arm(c, spec)
        names = {p.getJointInfo(self.body, j, physicsClientId=c)[1].decode(): j
                 for j in range(p.getNumJoints(self.body, physicsClientId=c))}
        links = {p.getJointInfo(self.body, j, physicsClientId=c)[12].decode(): j
                 for j in range(p.getNumJoints(self.body, physicsClientId=c))}
        self.link_index = links
        joints = [names[n] for n in ARM_JOINTS]
        for link in range(-1, p.getNumJoints(self.body, physicsClientId=c)):
            p.changeDynamics(self.body, link, linearDamping=0.0, angularDamping=0.0, physicsClientId=c)
        for f in ("finger_left", "finger_right"):
            p.changeDynamics(self.body, links[f], lateralFriction=spec.gripper.friction,
                             spinningFriction=spec.gripper.spinning_friction, physicsClientId=c)
        for j, q in zip(joints, spec.home, strict=True):
            p.resetJointState(self.body, j, q, physicsClientId=c)
        fingers = (names["finger_left_joint"], names["finger_right_joint"])
        for j in fingers:
            p.resetJointState(self.body, j, spec.gripper.max_opening / 2, physicsClientId=c)
        for base_link in (-1, links["base_link"], links["shoulder_link"]):
            p.setCollisionFilterPair(self.body, self.scene["riser"][0], base_link, -1, 0, physicsClientId=c)
        self.objects: dict[int, str] = {}
        self._link_masses: dict[int, np.ndarray] = {}  # kg of the base and each link, for multi-link objects only
        self.drag_coefficient = float(drag_coefficient)
        if spec.plate is not None:  # the calibration board: its image on the plate's face; it collides like the arm
            _texture_plate(c, spec, self.body, links["calibration_plate"])
        colliding = [*COLLIDING_LINKS, *(("calibration_plate",) if spec.plate is not None else ())]
        self.robot = SimRobot(c, self.body, spec, joints, links["tcp"], [links[n] for n in colliding],
                              self._static_bodies)
        self.gripper = SimGripper(c, self.body, fingers, spec.gripper, self.robot)
        movable = [j for j in range(p.getNumJoints(self.body, physicsClientId=c))
                   if p.getJointInfo(self.body, j, physicsClientId=c)[2] != p.JOINT_FIXED]
        # the render-only copy for lazy frames (camera.snapshot()); its client starts on the first render
        self.mirror = RenderMirror(self._build_mirror, movable, create_object)
        self.cameras = {cs.name: SimCamera(c, cs, self.robot.getTimestamp, self.rng, noise, mirror=self.mirror,
                                           capture=self.scene_state) for cs in spec.cameras}
        if self.drag_coefficient > 0:
            self.robot.add_pre_substep_hook(self._apply_drag)
        self._tool_do0 = False
        self.robot.add_pre_period_hook(self._tool_io)

    def _tool_io(self, t: float) -> None:
        """The RG2 wiring of the real cell: tool digital output 0 high closes the fingers, low opens them;
        tool digital input 0 is the gripper's grip-detected signal (closed and stopped on an object)."""
        level = self.robot.getToolDigitalOutState(0)
        if level != self._tool_do0:
            self._tool_do0 = level
            (self.gripper.close if level else self.gripper.open)(blocking=False)
        self.robot.set_digital_input("tool", 0, self.gripper.is_holding())

    # ---------------------------------------------------------------- scene
    def _static_bodies(self) -> list[int]:
        return [b for ids in self.scene.values() for b in ids]

    def _build_mirror(self, client: int) -> int:
        """The static scene and the arm in the render mirror's ``client``: the visible bodies of ``__init__``,
        created by the same calls in the same order. Returns the arm's body id there."""
        build_scene(client, self.spec)
        body = _load_arm(client, self.spec)
        if self.spec.plate is not None:
            _texture_plate(client, self.spec, body, self.link_index["calibration_plate"])
        return body

    def scene_state(self) -> SceneState:
        """What a lazy frame records (``SimCamera.snapshot``): the arm's joint positions and every object's pose
        now, read from the physics client without changing it."""
        return self.mirror.capture(self.client, self.body, self.objects)

    def _apply_drag(self) -> None:
        for body, name in self.objects.items():
            v = np.array(p.getBaseVelocity(body, physicsClientId=self.client)[0])
            speed = float(np.linalg.norm(v))
            if speed > 1e-6:
                area = SHAPES[name].drag_area if name in SHAPES else 0.003
                f = -0.5 * AIR_DENSITY * self.drag_coefficient * area * speed * v
                pos = p.getBasePositionAndOrientation(body, physicsClientId=self.client)[0]
                p.applyExternalForce(body, -1, f.tolist(), pos, p.WORLD_FRAME, physicsClientId=self.client)

    def random_color(self) -> list[float]:
        return [*self.rng.uniform(0.1, 1.0, 3).tolist(), 1.0]

    def add_object(self, name: str, position, yaw: float = 0.0, orientation=None) -> int:
        """Create one object at ``position`` (its centre of mass, m) with a random colour."""
        quat = orientation if orientation is not None else p.getQuaternionFromEuler((0, 0, yaw))
        rgba = self.random_color()
        spec = self.spec
        body = create_object(self.client, name, list(position), quat, rgba,
                             sleep_threshold=spec.sleep_threshold if spec.object_sleeping else None)
        self.objects[body] = name
        n_links = p.getNumJoints(body, physicsClientId=self.client)
        if n_links:  # a multi-link URDF: its centre of mass is over every link, not the base link's
            self._link_masses[body] = np.array([p.getDynamicsInfo(body, k, physicsClientId=self.client)[0]
                                                for k in range(-1, n_links)])
        self.mirror.object_added(body, name, list(position), quat, rgba)
        return body

    def remove_object(self, body: int) -> None:
        p.removeBody(body, physicsClientId=self.client)
        self._link_masses.pop(body, None)
        if self.objects.pop(body, None) is not None:
            self.mirror.object_removed(body)
        if self.spec.object_sleeping:  # an object resting on the removed one must not stay asleep in mid-air
            self.wake_objects()

    def wake_objects(self) -> None:
        """Wake every sleeping object (``SimCellSpec.object_sleeping``): each is simulated again and may fall
        asleep again after Bullet's 2 s below ``sleep_threshold``. Does nothing to awake ones."""
        for b in self.objects:
            p.changeDynamics(b, -1, activationState=p.ACTIVATION_STATE_WAKE_UP, physicsClientId=self.client)

    def clear_objects(self) -> None:
        for body in list(self.objects):
            self.remove_object(body)

    def drop_objects(self, names, n: int = 12, settle: float = 1.5, region=None) -> list[int]:
        """Drop ``n`` randomly coloured copies drawn from ``names`` (sets or URDF paths) into the workspace.

        ``region`` ((x0, x1), (y0, y1)) defaults to the workspace less a margin. The cell then runs
        ``settle`` seconds so the objects come to rest.
        """
        pool = resolve_objects(list(names))
        wx, wy = self.spec.workspace_x, self.spec.workspace_y
        (x0, x1), (y0, y1) = region or ((wx[0] + DROP_MARGIN, wx[1] - DROP_MARGIN),
                                        (wy[0] + DROP_MARGIN, wy[1] - DROP_MARGIN))
        bodies = []
        for i in range(n):
            name = pool[int(self.rng.integers(len(pool)))]
            pos = [self.rng.uniform(x0, x1), self.rng.uniform(y0, y1), self.spec.table_height + 0.08 + 0.03 * i]
            orn = p.getQuaternionFromEuler(self.rng.uniform(-np.pi, np.pi, 3).tolist())
            bodies.append(self.add_object(name, pos, orientation=orn))
        self.robot.wait(settle)
        return bodies

    def refill_if_empty(self, names, n: int = 12) -> bool:
        """The paper's reset: when no object is left in the workspace, remove the thrown ones and drop ``n``
        fresh copies. Returns True if it refilled."""
        if self.objects_in_workspace():
            return False
        self.clear_objects()
        self.drop_objects(names, n)
        return True

    def place_object(self, name: str, xy, yaw: float = 0.0, settle: float = 0.5) -> int:
        """Put one object lying flat at ``xy`` on the table and let it settle."""
        z = self.spec.table_height + object_half_height(name) + 0.002
        body = self.add_object(name, [xy[0], xy[1], z], yaw=yaw)
        self.robot.wait(settle)
        return body

    def object_pose(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        """(position of the centre of mass (m), quaternion xyzw) in the base frame. The orientation is the base
        link's; for a multi-link URDF the position is the centre of mass of all its links."""
        pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
        masses = self._link_masses.get(body)
        if masses is not None:
            coms = [pos] + [s[0] for s in p.getLinkStates(body, list(range(len(masses) - 1)),
                                                          computeForwardKinematics=True,
                                                          physicsClientId=self.client)]
            pos = masses @ np.array(coms) / masses.sum()
        return np.array(pos), np.array(quat)

    def object_rotation(self, body: int) -> np.ndarray:
        """3x3 rotation of the object frame in the base frame (its x axis is the long axis of the seen objects)."""
        return np.array(p.getMatrixFromQuaternion(self.object_pose(body)[1])).reshape(3, 3)

    def object_frame(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        """(centre of mass (3,), m; rotation (3, 3)) of the object in the base frame now: ``object_pose`` with the
        rotation as a matrix (``object_rotation``)."""
        pos, quat = self.object_pose(body)
        return pos, np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)

    def point_in_object(self, body: int, point, frame: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """A base-frame point (m) in the object's own frame: the frame its shape's parts are given in
        (``objects.SHAPES``; the body frame sits at the centre of mass, offset from it by ``center_of_mass``); for
        a URDF object, its centre of mass (of all links) in its base link's orientation. ``frame``: the object's
        (centre of mass (3,), m; rotation (3, 3)) at some earlier moment (``object_frame``), else now."""
        pos, rot = self.object_frame(body) if frame is None else frame
        local = np.asarray(rot).T @ (np.asarray(point, dtype=float) - np.asarray(pos))
        name = self.objects[body]
        return local + (SHAPES[name].center_of_mass if name in SHAPES else 0.0)

    def object_aabb(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        """The object's axis-aligned bounding box in the base frame: (min corner, max corner), m."""
        lo, hi = p.getAABB(body, physicsClientId=self.client)
        return np.array(lo), np.array(hi)

    def object_velocity(self, body: int) -> np.ndarray:
        return np.array(p.getBaseVelocity(body, physicsClientId=self.client)[0])

    def objects_in_workspace(self) -> list[int]:
        """The objects over the workspace's floor and not under the table (one that fell through it is gone)."""
        (x0, x1), (y0, y1) = self.spec.workspace_x, self.spec.workspace_y
        z0 = self.spec.table_height - BELOW_TABLE
        out = []
        for b in self.objects:
            x, y, z = self.object_pose(b)[0]
            if x0 <= x <= x1 and y0 <= y <= y1 and z >= z0:
                out.append(b)
        return out

    def box_of(self, point) -> int | None:
        """Simulator truth: the box whose footprint contains ``point`` (x, y), else None."""
        return box_index_at(self.spec.boxes, point)

    def finger_openings(self) -> tuple[float, float]:
        """Each finger's distance from the TCP's closing line (m): (left, right); equal for coupled fingers."""
        joints = [self.link_index["finger_left"], self.link_index["finger_right"]]
        return tuple(float(s[0]) for s in p.getJointStates(self.body, joints, physicsClientId=self.client))

    def in_contact_with_gripper(self, body: int) -> bool:
        fingers = (self.link_index["finger_left"], self.link_index["finger_right"])
        return any(cp[3] in fingers for cp in p.getContactPoints(bodyA=self.body, bodyB=body,
                                                                   physicsClientId=self.client))

    def close(self) -> None:
        self.mirror.close()
        if p.isConnected(self.client):
            p.disconnect(self.client)

    def __enter__(self) -> SimCell:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
