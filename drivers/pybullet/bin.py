"""The simulated cell's resets and throw truth, in one place for every user of a ``SimCell``.

The loop's simulated cell IO (``tossingbot.cell.sim_io.SimCellIO``) and the UR emulator's sim service
(``drivers.ursim.sim_service``) both refill the bin and report where a thrown object came to rest; they call
these functions so the two agree.

- ``refill_bin``: the paper's reset: when no object is left in the picking workspace (or always, with
  ``force``), remove every object and drop ``n`` fresh ones.
- ``held_object``: the object the fingers touch now (the one a grasp picked).
- ``grasped_object`` (``grasped_object_name``: its name): the object a grasp went for, held or not (the held
  one, else the nearest to the grasp point): per-object grasp success in a mix of objects.
- ``resting_box``: which box an object lies in: the box whose footprint holds its centre of mass
  (``SimCell.box_of``), counted only below the box tops (an object on a rim, on another box's wall or still
  in the air above an opening is in no box).

Units: m. Frame: the robot base frame (z up).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from drivers.pybullet.cell import SimCell
from drivers.pybullet.spec import SimCellSpec


def refill_bin(cell: SimCell, objects: Sequence[str], n: int, force: bool = False) -> bool:
    """Refill the bin with ``n`` objects drawn from ``objects`` (set names or URDF paths) when no object is left
    in the workspace, or always with ``force`` (after removing every object either way). Simulated time
    passes while they settle. Returns True if it refilled."""
    if force:
        cell.clear_objects()
        cell.drop_objects(objects, n)
        return True
    return cell.refill_if_empty(objects, n)


def held_object(cell: SimCell) -> int | None:
    """The body id of an object in contact with either finger now (the lowest id if several), else None."""
    held = [b for b in cell.objects if cell.in_contact_with_gripper(b)]
    return held[0] if held else None


#: How far (m, in x-y) from a failed grasp's point an object's bounding box may lie for the grasp to be charged
#: to it; farther, the grasp went for no object (None).
AIM_RADIUS = 0.05


def grasped_object(cell: SimCell, point, radius: float = AIM_RADIUS) -> int | None:
    """The body id of the object a grasp at ``point`` (x, y[, z], m, base frame) went for, by the simulator's
    truth: the one the fingers touch (``held_object``), else the one whose axis-aligned bounding box lies nearest
    ``point`` in x-y, if within ``radius`` m (of boxes that contain it, the one whose centre of mass is nearest);
    None when none is that near."""
    held = held_object(cell)
    if held is not None:
        return held
    xy = np.asarray(point, dtype=float)[:2]
    best, best_key = None, None
    for b in cell.objects:
        lo, hi = cell.object_aabb(b)
        gap = float(np.linalg.norm(np.maximum(0.0, np.maximum(lo[:2] - xy, xy - hi[:2]))))
        key = (gap, float(np.linalg.norm(cell.object_pose(b)[0][:2] - xy)))
        if gap <= radius and (best_key is None or key < best_key):
            best, best_key = b, key
    return best


def grasped_object_name(cell: SimCell, point, radius: float = AIM_RADIUS) -> str | None:
    """The object name (``cell.objects``) of ``grasped_object(cell, point, radius)``; None when it is None."""
    body = grasped_object(cell, point, radius)
    return None if body is None else cell.objects[body]


def box_top(spec: SimCellSpec) -> float:
    """z (m, base frame) of the box openings: the table top plus the first box's height; -inf without boxes."""
    return spec.table_height + spec.boxes[0].height if spec.boxes else -np.inf


def resting_box(cell: SimCell, position, top: float | None = None) -> int | None:
    """The box holding an object whose centre of mass is at ``position`` (x, y, z in m, base frame): the box whose
    footprint contains (x, y), if z is below ``top`` (m, base z; default ``box_top(cell.spec)``), else None."""
    top = box_top(cell.spec) if top is None else top
    return cell.box_of(position) if position[2] < top else None


def rest_truth(cell: SimCell, body: int | None, top: float | None = None) -> tuple[int | None, np.ndarray] | None:
    """Where ``body`` lies now: (``resting_box`` of its centre of mass, that position (3,) in m, base frame);
    None when ``body`` is None or no longer in the cell."""
    if body is None or body not in cell.objects:
        return None
    pos, _ = cell.object_pose(body)
    return resting_box(cell, pos, top), pos
