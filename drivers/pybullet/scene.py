"""The static scene: table, robot riser, low walls around the picking workspace, bottomless target boxes.

All bodies are static (mass 0). Frame: robot base frame; metres.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from drivers.pybullet.spec import BoxSpec, SimCellSpec

TABLE_SIZE = (3.0, 3.0, 0.05)  # m
TABLE_CENTER_XY = (0.3, 0.0)  # m, the table top's middle in the base frame (its top is at spec.table_height)
RISER_RADIUS = 0.085  # m
BIN_WALL_THICKNESS = 0.01  # m


def _static_box(client: int, half, pos, yaw: float = 0.0, rgba=(0.7, 0.7, 0.7, 1.0)) -> int:
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=client)
    return p.createMultiBody(0.0, col, vis, pos, p.getQuaternionFromEuler((0, 0, yaw)), physicsClientId=client)


def _walls(client: int, cx: float, cy: float, yaw: float, inner_l: float, inner_w: float, height: float,
           wall: float, z0: float, rgba) -> int:
    """Four walls around an inner rectangle (inner_l along yaw, inner_w across), as one static body."""
    hl, hw, hh, t = inner_l / 2, inner_w / 2, height / 2, wall / 2
    half = [[hl + wall, t, hh], [hl + wall, t, hh], [t, hw, hh], [t, hw, hh]]
    offs = [[0, hw + t, 0], [0, -hw - t, 0], [hl + t, 0, 0], [-hl - t, 0, 0]]
    kinds = [p.GEOM_BOX] * 4
    col = p.createCollisionShapeArray(kinds, halfExtents=half, collisionFramePositions=offs, physicsClientId=client)
    vis = p.createVisualShapeArray(kinds, halfExtents=half, visualFramePositions=offs, rgbaColors=[rgba] * 4,
                                   physicsClientId=client)
    return p.createMultiBody(0.0, col, vis, [cx, cy, z0 + hh], p.getQuaternionFromEuler((0, 0, yaw)),
                             physicsClientId=client)


def build_scene(client: int, spec: SimCellSpec) -> dict[str, list[int]]:
    """Create the static bodies; returns their ids by kind (table, riser, bin, boxes)."""
    z = spec.table_height
    table = _static_box(client, [s / 2 for s in TABLE_SIZE], [*TABLE_CENTER_XY, z - TABLE_SIZE[2] / 2],
                        rgba=(0.55, 0.45, 0.35, 1.0))
    riser_col = p.createCollisionShape(p.GEOM_CYLINDER, radius=RISER_RADIUS, height=-z, physicsClientId=client)
    riser_vis = p.createVisualShape(p.GEOM_CYLINDER, radius=RISER_RADIUS, length=-z, rgbaColor=(0.3, 0.3, 0.3, 1),
                                    physicsClientId=client)
    riser = p.createMultiBody(0.0, riser_col, riser_vis, [0, 0, z / 2], physicsClientId=client)
    out = {"table": [table], "riser": [riser], "bin": [], "boxes": []}
    if spec.bin_wall_height > 0:
        (x0, x1), (y0, y1) = spec.workspace_x, spec.workspace_y
        out["bin"].append(_walls(client, (x0 + x1) / 2, (y0 + y1) / 2, 0.0, x1 - x0, y1 - y0, spec.bin_wall_height,
                                 BIN_WALL_THICKNESS, z, (0.4, 0.4, 0.5, 1.0)))
    for b in spec.boxes:
        out["boxes"].append(_walls(client, b.x, b.y, b.yaw, b.length, b.width, b.height, b.wall, z,
                                   (0.85, 0.85, 0.9, 1.0)))
    for ids in out.values():
        for body in ids:
            p.changeDynamics(body, -1, lateralFriction=0.6, restitution=0.1, physicsClientId=client)
    return out


def box_index_at(boxes: tuple[BoxSpec, ...], point) -> int | None:
    """Index of the box whose opening footprint contains ``point``'s (x, y), else None."""
    x, y = float(point[0]), float(point[1])
    for k, b in enumerate(boxes):
        c, s = np.cos(b.yaw), np.sin(b.yaw)
        u = c * (x - b.x) + s * (y - b.y)
        v = -s * (x - b.x) + c * (y - b.y)
        if abs(u) <= b.length / 2 and abs(v) <= b.width / 2:
            return k
    return None
