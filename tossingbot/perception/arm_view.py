"""Whether the arm is out of the side camera's view of the bin: when the next heightmap may be captured.

A heightmap (``tossingbot.perception.heightmap``) keeps every point the camera sees inside the workspace's
footprint, at any height, so the arm spoils it where it stands in the workspace column or between the camera and
that column, inside the camera's field of view. That region is inside the convex hull of the camera's centre and
the column (the footprint from the bin floor up to ``top``), cut by the four planes of the field of view (the
image's edges): one convex set, given by its face planes; the arm is out of view when no point of it lies within
``radius`` of it. The arm
is sampled along its kinematic chain (``ARM_FRAMES``, from ``planning.kinematics.fk_frames``) every ``spacing``
m; ``radius`` covers the links' and the gripper's thickness around that chain with a margin, and a point is
taken to be near the hull when it is within ``radius`` of every one of the hull's face planes (a superset of
the true neighbourhood: the test errs towards "in view"). An object in the fingers is covered by a sphere of
``HELD_REACH`` around the TCP. ``tests/test_arm_view.py`` checks the test against renders of the simulated cell
with and without the arm.
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.spatial import ConvexHull

from planning.kinematics import ArmModel, fk_frames

HELD_REACH = 0.27  # m from the TCP that a held object may reach: the seen and unseen objects are up to 0.2 m long
#                    (screwdriver, hammer) and grasped anywhere, plus their thickness and a margin
ARM_FRAMES = ("shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link",
              "tool0", "tcp")
ARM_RADIUS = 0.10  # m around the frames' chain: the UR5's links and joint housings (up to about 0.075 m), the
#                    gripper's fingers; renders of 20 throws and returns had no false "clear" down to 0.08
SPACING = 0.04  # m between samples along the chain
COLUMN_TOP = 1.2  # m (base z): above anything the arm reaches
STRIDE = 5  # control periods between the checked samples of a trajectory near its exit from view
COARSE = 25  # ... and elsewhere


class BinView:
    """The side camera's view of the bin (see the module docstring): ``clear(q)`` says whether the arm at joint
    angles ``q`` (rad) is out of it, ``exit_tick(q)`` from which sample on a trajectory stays out of it.

    Args:
        arm: the arm model (``planning.kinematics``).
        camera_pose: the side camera's camera-to-base pose (4x4, m; OpenCV camera frame: z forward, x right,
            y down), e.g. ``CellIO.side_pose``.
        intrinsics: its ``CameraIntrinsics`` (width, height, fx, fy, cx, cy in px), or None: no field of view
            (every direction from the camera counts as seen).
        x, y: the workspace's footprint (m); z_bottom: the bin floor (m).
    """

    def __init__(self, arm: ArmModel, camera_pose, intrinsics, x, y, z_bottom: float, radius: float = ARM_RADIUS,
                 spacing: float = SPACING, top: float = COLUMN_TOP):
        T = np.asarray(camera_pose, dtype=float).reshape(4, 4)
        c = T[:3, 3]
        corners = np.array([[xi, yi, zi] for xi in x for yi in y for zi in (z_bottom, top)], dtype=float)
        planes = [ConvexHull(np.vstack([c, corners])).equations]  # (m, 4): n . p + d <= 0 inside, |n| = 1
        if intrinsics is not None:
            k = intrinsics
            rays = [T[:3, :3] @ np.array([(u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0])
                    for u, v in ((0, 0), (k.width, 0), (k.width, k.height), (0, k.height))]  # the image's corners
            for i in range(4):
                n = np.cross(rays[i], rays[(i + 1) % 4])
                n /= np.linalg.norm(n)
                if n @ rays[(i + 2) % 4] > 0:  # outward: away from the opposite corner's ray
                    n = -n
                planes.append(np.append(n, -n @ c)[None])
        self.planes = np.vstack(planes)
        self.arm, self.radius, self.spacing = arm, float(radius), float(spacing)

    def _near(self, points: np.ndarray, radius) -> np.ndarray:
        """Per point (n, 3): within ``radius`` (scalar or (n,)) of every face plane of the view."""
        d = points @ self.planes[:, :3].T + self.planes[:, 3]
        return np.all(d <= np.reshape(radius, (-1, 1)), axis=1)

    def points(self, q) -> np.ndarray:
        """(n, 3) samples of the arm at ``q`` along ``ARM_FRAMES`` (m, base frame)."""
        frames = fk_frames(self.arm, np.asarray(q, dtype=float), ARM_FRAMES)
        out = [frames[:1]]
        for a, b in itertools.pairwise(frames):
            n = max(int(np.ceil(np.linalg.norm(b - a) / self.spacing)), 1)
            out.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
        return np.vstack(out)

    def clear(self, q, holding: bool = False) -> bool:
        """Whether the arm at ``q`` is out of view (no sample within ``radius`` of the view's hull); ``holding``:
        also no point within ``HELD_REACH`` of the TCP (an object in the fingers)."""
        pts = self.points(q)
        if self._near(pts, self.radius).any():
            return False
        return not (holding and self._near(pts[-1:], HELD_REACH).any())

    def first_clear_tick(self, q_traj, held_until: int = 0, stride: int = STRIDE, coarse: int = COARSE) -> int | None:
        """The first sample index of ``q_traj`` ((T, 6) rad) at which the arm is out of view, or None; samples
        before ``held_until`` count with an object in the fingers (``clear(holding=True)``). Searched every
        ``coarse`` samples (and at the last one), then back from the first clear one every ``stride``: the index
        returned is a checked one; a clear spell shorter than ``coarse`` samples may be missed."""
        q_traj = np.asarray(q_traj, dtype=float)
        last = len(q_traj) - 1

        def clear(k: int) -> bool:
            return self.clear(q_traj[k], holding=k < held_until)

        prev = -1
        for k in [*range(0, last + 1, coarse), last] if last >= 0 else []:
            if clear(k):
                first = k
                for j in range(k - stride, prev, -stride):
                    if not clear(j):
                        break
                    first = j
                return first
            prev = k
        return None

    def exit_tick(self, q_traj, stride: int = STRIDE, coarse: int = COARSE) -> int | None:
        """The first sample index of ``q_traj`` ((T, 6) rad) from which the arm stays out of view to the end, or
        None if it is in view at the end. Searched backwards from the end every ``coarse`` samples to the last
        one in view, then forwards from there every ``stride`` samples: the index returned is a checked one, at
        most ``stride`` samples after the true exit (a trajectory's arm moves smoothly: no excursion into view
        shorter than ``coarse`` samples is looked for)."""
        q_traj = np.asarray(q_traj, dtype=float)
        last = len(q_traj) - 1
        if last < 0 or not self.clear(q_traj[last]):
            return None
        exit_k = last
        for k in range(last - last % coarse, -1, -coarse):
            if not self.clear(q_traj[k]):
                for j in range(k + stride, exit_k, stride):
                    if self.clear(q_traj[j]):
                        return j
                return exit_k
            exit_k = k
        return exit_k
