"""The object sets: the paper's four seen objects, four unseen ones, and any URDF file.

Each object is one rigid body made of primitive shapes with its true centre of mass (PyBullet is given
the mass-weighted centroid of the parts, uniform density). Dimensions in metres.

Seen (Sec. VII-A, in order of difficulty): a 4 cm ball, a 4 cm cube, a 3 cm x 16 cm rod, and a 16 cm hammer
(a 2 cm x 12 cm handle with a 10 x 4 x 2.5 cm head; its centre of mass sits near the head).
Unseen, each chosen for a different way to break the physics-only model:
- ``screwdriver``: a 3.2 cm handle and a 6 mm x 10 cm shaft; the centre of mass is inside the handle,
  so a grasp on the shaft flings the heavy end (the paper's own example of centripetal release).
- ``dumbbell``: two 5 cm balls on a 1.6 cm bar; the graspable bar is thin and the heavy ends make any
  off-centre grasp swing; it rolls in the bin.
- ``bracket``: an L of two 12 x 3 x 1.5 cm plates; its centre of mass lies outside the material, so no
  grasp is at the centre of mass, and it lies flat and low.
- ``disc``: a 9 cm x 1.2 cm puck; only 1.2 cm high, graspable only across its 9 cm diameter (near the
  gripper's 11 cm stroke), and it tumbles in flight.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p

DENSITY = 700.0  # kg/m^3, wood-like


@dataclass(frozen=True)
class Part:
    """A primitive: ``kind`` "box" (half extents) | "sphere" (radius) | "cylinder" (radius, length along
    the part's z), placed at ``offset`` with rotation ``rpy`` in the object frame."""

    kind: str
    dims: tuple[float, ...]
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def volume(self) -> float:
        if self.kind == "box":
            return 8.0 * float(np.prod(self.dims))
        if self.kind == "sphere":
            return 4.0 / 3.0 * np.pi * self.dims[0] ** 3
        return np.pi * self.dims[0] ** 2 * self.dims[1]


@dataclass(frozen=True)
class ObjectShape:
    """A named object made of parts; ``drag_area`` (m^2) is its mean frontal area for optional drag."""

    name: str
    parts: tuple[Part, ...]
    drag_area: float

    @property
    def mass(self) -> float:
        return DENSITY * sum(pt.volume for pt in self.parts)

    @property
    def center_of_mass(self) -> np.ndarray:
        w = np.array([pt.volume for pt in self.parts])
        return (w[:, None] * np.array([pt.offset for pt in self.parts])).sum(axis=0) / w.sum()


_Y = (np.pi / 2, 0.0, 0.0)  # cylinder axis along y
_X = (0.0, np.pi / 2, 0.0)  # cylinder axis along x

SHAPES: dict[str, ObjectShape] = {
    "ball": ObjectShape("ball", (Part("sphere", (0.02,)),), np.pi * 0.02**2),
    "cube": ObjectShape("cube", (Part("box", (0.02, 0.02, 0.02)),), 0.04 * 0.04),
    "rod": ObjectShape("rod", (Part("cylinder", (0.015, 0.16), rpy=_X),), 0.03 * 0.16 * 0.7),
    "hammer": ObjectShape("hammer", (Part("cylinder", (0.01, 0.12), offset=(0.06, 0, 0), rpy=_X),
                                     Part("box", (0.02, 0.05, 0.0125), offset=(0.14, 0, 0))), 0.004),
    "screwdriver": ObjectShape("screwdriver", (Part("cylinder", (0.016, 0.10), offset=(0.05, 0, 0), rpy=_X),
                                               Part("cylinder", (0.003, 0.10), offset=(0.15, 0, 0), rpy=_X)), 0.0035),
    "dumbbell": ObjectShape("dumbbell", (Part("sphere", (0.025,), offset=(-0.06, 0, 0)),
                                         Part("cylinder", (0.008, 0.10), rpy=_X),
                                         Part("sphere", (0.025,), offset=(0.06, 0, 0))), 0.0055),
    "bracket": ObjectShape("bracket", (Part("box", (0.06, 0.015, 0.0075), offset=(0.06, 0, 0)),
                                       Part("box", (0.015, 0.06, 0.0075), offset=(0.0, 0.06, 0))), 0.004),
    "disc": ObjectShape("disc", (Part("cylinder", (0.045, 0.012)),), 0.004),
}

OBJECT_SETS: dict[str, tuple[str, ...]] = {
    "seen": ("ball", "cube", "rod", "hammer"),
    "unseen": ("screwdriver", "dumbbell", "bracket", "disc"),
    "balls": ("ball",), "cubes": ("cube",), "rods": ("rod",), "hammers": ("hammer",),
    **{name: (name,) for name in ("ball", "cube", "rod", "hammer", "screwdriver", "dumbbell", "bracket", "disc")},
}


def resolve_objects(names: list[str] | tuple[str, ...]) -> list[str]:
    """Expand named sets and URDF paths into a list of object names / URDF paths; a URDF must load as an object
    the gripper can pick (``check_object_urdf``)."""
    out: list[str] = []
    for n in names:
        if n in OBJECT_SETS:
            out.extend(OBJECT_SETS[n])
        elif str(n).endswith(".urdf"):
            if not Path(n).exists():
                raise ValueError(f"object URDF {n} does not exist")
            check_object_urdf(str(n))
            out.append(str(n))
        else:
            raise ValueError(f"unknown object or set {n!r}; known: {sorted(OBJECT_SETS)} or a .urdf path")
    return out




_CHECKED_URDFS: set[tuple[str, int, int]] = set()  # (resolved path, mtime ns, size) of URDFs that passed


def check_object_urdf(path: str) -> None:
    """Refuse (``ValueError`` naming the file) a URDF that is not an object the bin can hold: one PyBullet cannot
    load (not URDF, a mesh missing), with a link of mass <= 0 (kg; Bullet makes a massless base static, so it
    would hang where it was dropped), or with no collision geometry (it would fall through the table). Loaded
    once in a private DIRECT client; a file that passed is not loaded again until it changes."""
    f = Path(path).resolve()
    st = f.stat()
    key = (str(f), st.st_mtime_ns, st.st_size)
    if key in _CHECKED_URDFS:
        return
    client = p.connect(p.DIRECT)
    try:
        try:
            body = p.loadURDF(str(f), physicsClientId=client)
        except p.error:
            raise ValueError(f"object URDF {path} cannot be loaded by PyBullet (not valid URDF, or a mesh it names "
                             f"is missing)") from None
        links = range(-1, p.getNumJoints(body, physicsClientId=client))
        for link in links:
            mass = p.getDynamicsInfo(body, link, physicsClientId=client)[0]
            if not mass > 0:
                name = "its base link" if link < 0 else \
                    f"link {p.getJointInfo(body, link, physicsClientId=client)[12].decode()!r}"
                raise ValueError(f"object URDF {path}: {name} has mass {mass} kg; every link needs a mass > 0 kg "
                                 f"(a massless base is static in PyBullet: it would hang where it was dropped)")
        if not any(p.getCollisionShapeData(body, link, physicsClientId=client) for link in links):
            raise ValueError(f"object URDF {path} has no <collision> geometry: it would fall through the table and "
                             f"the fingers could not hold it")
    finally:
        p.disconnect(client)
    _CHECKED_URDFS.add(key)


def create_object(client: int, name: str, position, orientation, rgba, friction: float = 1.0,
                  sleep_threshold: float | None = None) -> int:
    """Create one object (a named shape or a URDF path) and return its body id.

    ``sleep_threshold`` ((m/s)^2 + (rad/s)^2): if given, the object may fall asleep once its squared speed stays
    below it for Bullet's 2 s (``SimCellSpec.object_sleeping``); None (the default) keeps it always awake.
    """
    if name.endswith(".urdf"):
        body = p.loadURDF(name, position, orientation, physicsClientId=client)
    else:
        shape = SHAPES[name]
        com = shape.center_of_mass
        kinds = {"box": p.GEOM_BOX, "sphere": p.GEOM_SPHERE, "cylinder": p.GEOM_CYLINDER}
        ptypes = [kinds[pt.kind] for pt in shape.parts]
        half = [list(pt.dims) if pt.kind == "box" else [0, 0, 0] for pt in shape.parts]
        radii = [pt.dims[0] if pt.kind != "box" else 0 for pt in shape.parts]
        lengths = [pt.dims[1] if pt.kind == "cylinder" else 0 for pt in shape.parts]
        offs = [list(np.asarray(pt.offset) - com) for pt in shape.parts]  # link frame at the centre of mass
        orns = [p.getQuaternionFromEuler(pt.rpy) for pt in shape.parts]
        col = p.createCollisionShapeArray(ptypes, radii=radii, halfExtents=half, lengths=lengths,
                                          collisionFramePositions=offs, collisionFrameOrientations=orns,
                                          physicsClientId=client)
        vis = p.createVisualShapeArray(ptypes, radii=radii, halfExtents=half, lengths=lengths,
                                       rgbaColors=[rgba] * len(ptypes), visualFramePositions=offs,
                                       visualFrameOrientations=orns, physicsClientId=client)
        body = p.createMultiBody(baseMass=shape.mass, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis,
                                 basePosition=position, baseOrientation=orientation, physicsClientId=client)
        p.changeVisualShape(body, -1, rgbaColor=rgba, physicsClientId=client)
    for link in range(-1, p.getNumJoints(body, physicsClientId=client)):
        p.changeDynamics(body, link, lateralFriction=friction, rollingFriction=1e-4, spinningFriction=1e-4,
                         restitution=0.1, linearDamping=0.0, angularDamping=0.0, physicsClientId=client)
    if sleep_threshold is not None:  # sleeping is a property of the whole multibody (link -1 addresses it)
        p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_ENABLE_SLEEPING,
                         sleepThreshold=float(sleep_threshold), physicsClientId=client)
    return body


def object_half_height(name: str) -> float:
    """Half the smallest extent of a named object (m): how high its centre rests when lying flat."""
    if name.endswith(".urdf"):
        return 0.05
    ext = []
    for pt in SHAPES[name].parts:
        if pt.kind == "box":
            ext.append(pt.dims[2])
        elif pt.kind == "sphere":
            ext.append(pt.dims[0])
        else:
            ext.append(pt.dims[0] if pt.rpy != (0.0, 0.0, 0.0) else pt.dims[1] / 2)
    return float(max(ext))
