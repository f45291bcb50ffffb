"""``GraspSpace``: the grasps the loop may choose among on a heightmap, (R, H, W) = the model's rotations x the
heightmap's pixels: where the grasp point sits below a pixel's surface, which grasps the primitive can execute
(within the arm's top-down reach, the open fingers clear of the bin walls and, as an option, of the objects under
them) and which failed and are not to be chosen again (until the scene changes, or as an option until the heightmap
around them does)."""

from __future__ import annotations

import numpy as np

from planning.grasp import fingers_inside_walls, top_down_reach
from planning.kinematics import ArmModel
from planning.tool import gripper_geometry
from tossingbot.cell.config import Cell
from tossingbot.loop.config import LoopConfig
from tossingbot.perception.heightmap import HeightmapSpec, pixel_to_point

REACH_SPAN = 0.30  # m above the bin floor over which top-down grasps must be reachable (grasp .. pre-grasp)
REACH_MARGIN = 0.005  # m kept inside the top-down reach


def moved_pixels(before: np.ndarray, after: np.ndarray, cfg: LoopConfig) -> int:
    """How many cells moved by more than ``scene_change_height`` (m) between two heightmaps (or patches) of one
    shape."""
    return int(np.count_nonzero(np.abs(after - before) > cfg.scene_change_height))


def scene_changed(before: np.ndarray, after: np.ndarray, cfg: LoopConfig) -> bool:
    """Whether the scene changed between two heightmaps (m): more than ``scene_change_pixels`` moved."""
    return moved_pixels(before, after, cfg) > cfg.scene_change_pixels


def grasp_height(surface, depth: float, lowest: float):
    """The grasp point's height (m above the bin floor) under a surface ``surface`` m high: ``depth`` below it,
    no lower than ``lowest`` (the fingertips off the floor). Numbers or arrays."""
    return np.maximum(np.asarray(surface) - depth, lowest)


def pad_offsets(theta: float, resolution: float, gripper) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
    """The heightmap cells (row, column offsets from the grasp pixel) under each open finger pad of a grasp closing
    along ``theta`` (rad about the base z axis; rows along base y, columns along base x) on a heightmap of
    ``resolution`` m per cell: the pads lie ``max_opening / 2`` to that plus ``finger_thickness`` out along the
    closing axis, ``finger_depth`` wide across it (``planning.tool.GripperGeometry``), sampled at half a cell."""
    def samples(lo: float, hi: float) -> np.ndarray:  # lo..hi, both ends in, no more than half a cell apart
        return np.linspace(lo, hi, max(2, int(np.ceil((hi - lo) / (resolution / 2))) + 1))

    a0 = gripper.max_opening / 2
    along = samples(a0, a0 + gripper.finger_thickness)
    across = samples(-gripper.finger_depth / 2, gripper.finger_depth / 2)
    d, w = (v.ravel() for v in np.meshgrid(along, across))
    c, s = np.cos(theta), np.sin(theta)
    pads = []
    for sign in (1.0, -1.0):
        x, y = sign * d * c - w * s, sign * d * s + w * c
        pads.append(sorted(set(zip(np.rint(y / resolution).astype(int).tolist(),
                                   np.rint(x / resolution).astype(int).tolist(), strict=True))))
    return pads[0], pads[1]


def shifted_max(height: np.ndarray, offsets: list[tuple[int, int]]) -> np.ndarray:
    """(H, W): at each cell, the highest of ``height`` (H, W) at that cell plus each (row, column) offset; cells
    beyond the heightmap's edge count as the floor (0: the bin walls are ``fingers_inside_walls``' business)."""
    rows, cols = height.shape
    out = np.zeros_like(height)
    for di, dj in offsets:
        i0, i1, j0, j1 = max(0, -di), min(rows, rows - di), max(0, -dj), min(cols, cols - dj)
        if i0 < i1 and j0 < j1:
            np.maximum(out[i0:i1, j0:j1], height[i0 + di:i1 + di, j0 + dj:j1 + dj], out=out[i0:i1, j0:j1])
    return out


def finger_pads_clear(height: np.ndarray, grasp_points: np.ndarray, thetas: np.ndarray, resolution: float,
                      gripper, tolerance: float, pads: list | None = None) -> np.ndarray:
    """(R, H, W): which grasps bring neither open finger pad down on something: the heightmap ``height`` (H, W, m
    above the bin floor) under both pads (``pad_offsets``; ``pads``, one pair per angle, where already computed) is
    no higher than the grasp's fingertip height ``grasp_points`` (H, W, m above the floor) plus ``tolerance`` (m),
    for each closing angle of ``thetas`` (R,)."""
    if pads is None:
        pads = [pad_offsets(float(theta), resolution, gripper) for theta in thetas]
    out = np.empty((len(thetas), *height.shape), dtype=bool)
    limit = grasp_points + tolerance
    for r, (first, second) in enumerate(pads):
        out[r] = (shifted_max(height, first) <= limit) & (shifted_max(height, second) <= limit)
    return out


class GraspSpace:
    """The grasps of one cell and model: ``thetas`` (R,) the gripper angle (rad) of each rotation; with
    ``paired_rotations`` rotations whose angles differ by pi are one grasp (a model trained with
    ``TrainerConfig.pair_rotations``), so a failed grasp rules out both on the same scene."""

    def __init__(self, cell: Cell, arm: ArmModel, spec: HeightmapSpec, cfg: LoopConfig, thetas: np.ndarray,
                 paired_rotations: bool = False):
        self.cell, self.cfg, self.spec = cell, cfg, spec
        self.gripper = gripper_geometry(cell.gripper)
        self.thetas = np.asarray(thetas, dtype=float)
        n = len(self.thetas)
        half_turn = np.abs(np.angle(np.exp(1j * (self.thetas[None, :] - self.thetas[:, None] - np.pi)))) < 1e-9
        self.same_grasp = [[r, *np.flatnonzero(half_turn[r]).tolist()] if paired_rotations else [r]
                           for r in range(n)]  # the rotations one grasp at r occupies
        self.pads = [pad_offsets(float(t), spec.resolution, self.gripper) for t in self.thetas]  # per rotation
        rows, cols = np.indices(cell.workspace.shape)
        self.pixel_xy = pixel_to_point(spec, rows, cols)[..., :2]  # (H, W, 2) m, base frame
        # top-down reach over every height the grasp primitive visits (grasp, lift, pre-grasp), less a margin
        z_b = cell.workspace.z_bottom
        reach = min(top_down_reach(arm, z, cell.grasp_seed) for z in np.linspace(z_b, z_b + REACH_SPAN, 7))
        self.reachable = np.linalg.norm(self.pixel_xy, axis=-1) <= reach - REACH_MARGIN
        self.failed_here: list[tuple[int, int, int]] = []  # (rotation, row, col) failed and still ruled out
        self._failed_height: np.ndarray | None = None  # "scene": the heightmap those failures were tried on
        self._failed_patches: list[np.ndarray] = []  # "local": the heightmap around each of failed_here, as tried
        # px: with failed_grasps "local", the heightmap this far around a failed grasp (its open fingers' reach)
        # decides whether it may be tried again
        self.patch_radius = int(np.ceil((self.gripper.max_opening / 2 + self.gripper.finger_thickness)
                                        / spec.resolution))

    def grasp_points(self, height: np.ndarray) -> np.ndarray:
        """(H, W) grasp heights (m above the bin floor): ``grasp_depth`` below the surface, >= ``min_grasp_height``."""
        return grasp_height(height, self.cfg.grasp_depth, self.cfg.min_grasp_height)

    def position(self, height: np.ndarray, row: int, col: int) -> np.ndarray:
        """The grasp point (m, base frame) of pixel (row, col) on ``height``."""
        z = float(self.grasp_points(height)[row, col])
        return np.asarray(pixel_to_point(self.spec, row, col, z), dtype=float)

    def feasible(self, height: np.ndarray) -> np.ndarray:
        """(R, H, W): grasps the primitive can execute: within the arm's top-down reach, the open fingers
        clear of the bin walls (the others would fail to plan, or hit a wall and stop the robot); with
        ``LoopConfig.finger_landing`` "clear", also neither open finger pad coming down on something
        (``finger_pads_clear``)."""
        ws, cfg = self.cell.workspace, self.cfg
        points = self.grasp_points(height)
        clear = fingers_inside_walls(self.pixel_xy[..., 0], self.pixel_xy[..., 1], ws.z_bottom + points, self.thetas,
                                     ws.x, ws.y, ws.z_bottom + ws.wall_height, self.gripper, cfg.wall_margin)
        if cfg.finger_landing == "clear":
            clear &= finger_pads_clear(height, points, self.thetas, self.spec.resolution, self.gripper,
                                       cfg.finger_landing_tolerance, pads=self.pads)
        return clear & self.reachable

    def graspable(self, height: np.ndarray, feasible: np.ndarray | None = None) -> bool:
        """Whether some executable grasp (``feasible``, any rotation; computed if not given) lies on a pixel
        higher than ``explore_min_height``: something in the bin the primitive can reach."""
        feasible = self.feasible(height) if feasible is None else feasible
        return bool((feasible & (height > self.cfg.explore_min_height)[None]).any())

    def untried(self, height: np.ndarray) -> np.ndarray:
        """(R, H, W): False near grasps that failed and are still ruled out on ``height``: with
        ``LoopConfig.failed_grasps`` "scene", those tried since the scene last changed anywhere; with "local", those
        whose surroundings (``patch_radius``) have not changed since they were tried."""
        cfg = self.cfg
        mask = np.ones((len(self.thetas), *height.shape), dtype=bool)
        if cfg.failed_grasps == "local":
            kept = [(f, p) for f, p in zip(self.failed_here, self._failed_patches, strict=True)
                    if not self._patch_changed(p, height, f[1], f[2])]
            self.failed_here, self._failed_patches = [f for f, _ in kept], [p for _, p in kept]
        elif self._failed_height is None or scene_changed(self._failed_height, height, cfg):
            self.failed_here, self._failed_height = [], None
            return mask
        d = cfg.retry_radius
        for r, i, j in self.failed_here:
            mask[self.same_grasp[r], max(i - d, 0):i + d + 1, max(j - d, 0):j + d + 1] = False
        return mask

    def note_failure(self, rotation: int, row: int, col: int, height: np.ndarray) -> None:
        """The grasp (rotation, row, col) tried on ``height`` failed: ``untried`` rules it out while it may."""
        self.failed_here.append((rotation, row, col))
        if self.cfg.failed_grasps == "local":
            self._failed_patches.append(self._patch(height, row, col).copy())
        elif self._failed_height is None:
            self._failed_height = height

    def _patch(self, height: np.ndarray, row: int, col: int) -> np.ndarray:
        """The cells of ``height`` within ``patch_radius`` (a square) of (row, col), clipped to the heightmap."""
        k = self.patch_radius
        return height[max(row - k, 0):row + k + 1, max(col - k, 0):col + k + 1]

    def _patch_changed(self, before: np.ndarray, height: np.ndarray, row: int, col: int) -> bool:
        """Whether more than ``local_change_pixels`` cells around (row, col) moved by more than
        ``scene_change_height`` between ``before`` (that patch as it was) and ``height``."""
        return moved_pixels(before, self._patch(height, row, col), self.cfg) > self.cfg.local_change_pixels
