"""Landing tracking from the overhead RGB-D camera (Sec. VI): where did the thrown object come to rest?

"After each throw, we approximate the object's actual landing location p-hat using a calibrated overhead
RGB-D camera to detect which bin it landed in (i.e. detect visual changes in the landing zone before and
after the throw)." ``LandingTracker.observe(before, after, during)`` does that from images only; no
simulator truth is used (``landing_accuracy`` compares it with the simulator's truth).

Method (frames: robot base frame, metres; camera frame OpenCV):

1. Change. The per-pixel depth difference and colour difference (sum of |dR|, |dG|, |dB|) between the two
   images are median-filtered over ``smooth`` x ``smooth`` pixels (noise down by about ``smooth`` / 1.25,
   and no leak of a change across a depth edge, as a mean filter would). A pixel *appeared* if its depth
   came nearer by more than ``depth_change``, or its colour changed by more than ``color_change`` while its
   depth did not recede (colour catches objects too thin for depth, e.g. a 1.2 cm disc under D415 noise). It
   *vanished* if its depth receded by more than ``depth_change`` (an older object moved away). With the
   simulator's D415 model (sigma = 1.5 mm x z^2: 4.9 mm at the 1.8 m table) a depth difference has sigma
   6.9 mm per pixel and about 1.7 mm after the 5 x 5 median, so 8 mm is 4.7 sigma (and a lone outlier does
   not survive step 2's opening); colour noise (sigma 2 per channel) gives a channel-sum difference of about
   7 against the 36 threshold.
2. Region of interest. Changed pixels are back-projected; those whose point (before or after) is higher than
   ``ceiling`` above the box tops (the arm), lower than ``floor_margin`` under the table, or inside
   ``ignore_xy`` (the picking workspace) are dropped. A 3 x 3 opening removes speckle; 8-connected regions
   smaller than ``min_pixels`` are dropped.
3. Moved objects. An appeared region whose median colour matches a vanished region's within ``move_radius``
   (chromaticity within ``color_match``, brightness within ``brightness_ratio``: a moved object is lit
   differently) is an older object that was knocked or rolled, not the thrown one; so is one around which
   (within ``shift_radius`` px) something vanished and the before image shows an object of its colour (it
   shifted or rocked a little; "object" = not on the known static scene, the table plane and the box walls).
   Either way the appeared area must not exceed ``area_ratio`` x the vanished area: a moved object uncovers
   about as much as it covers, so a larger region also holds something new. Moved regions are skipped.
   The largest remaining appeared region is the thrown object.
4. Decision. Its rest point is the median of its points (x, y: its centre seen from above; z: its visible
   top). It is in box k if that (x, y) is inside box k's opening footprint (the rectangle the simulator's
   truth uses) and that z is below the box top by ``rim_margin``, or, when that z is higher, if at least
   ``hang_fraction`` of its points lie inside the opening ``hang_depth`` below the rim (an object hanging
   over the rim into the box, as opposed to one bridging the opening); otherwise it landed elsewhere in view.
5. Hidden landings. The 20 cm walls hide a strip of floor along the camera-side walls of boxes far from
   the camera's axis (up to ~8 cm for the simulated cell's boxes 0, 5, 6, 11), and a ball that rolls into it
   leaves no trace in the final image. If the final image shows no new object, the frames ``during`` the
   fall (``during_times``: every 50 ms for 1 s from 0.8 x the planned flight time after the release) are
   searched from the last to the first for a new object inside a box opening below its rim (which excludes
   the arm and the object in flight; ``min_pixels_during``, as it is often half hidden); the last one seen
   gives the box (``Landing.source == "during"``). A region overlapping pixels where an older
   object was seen moving in any of these frames is that object (one that rocks can show only its risen
   part in some frames, with nothing vanished to explain it), not the thrown one. Without ``during`` frames
   such a landing is "not seen" (box None).
6. p_hat, the estimated landing point for the residual label. In a box: (rest x, rest y, box-top z).
   Elsewhere: (rest x, rest y, table height), or the visible top if the object rests high (on a rim).
   Against the object's true rest position it is 0.5 cm median, 1.4-2.8 cm p90 (``landing_accuracy``, 200 throws);
   as an estimate of where the object crossed the target height it is off by how far the object bounced
   and rolled (about 10 cm median in a box, biased outward along the throw by ~4 cm on average, also
   measured there), so the paper's box-resolution estimate, the landed box's target
   ``cell.boxes.targets[box]``, is closer to the crossing (about 6 cm median). ``label_point`` chooses which
   of the two a throw's residual label uses (the box's target by default, since session 6).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from tossingbot.perception.heightmap import backproject


@dataclass(frozen=True)
class LandingThresholds:
    """Change-detection thresholds (chosen for D415-like noise; see the module docstring).

    Attributes:
        depth_change: m a (smoothed) pixel must come nearer (recede) to count as appeared (vanished).
        color_change: summed |dR| + |dG| + |dB| (0-255 scale, smoothed) to count as changed.
        recede_tolerance: m a colour-changed pixel's depth may recede and still count as appeared.
        smooth: px, median-filter size (1, 3 or 5) applied to the depth and colour differences.
        min_pixels: px, smallest connected region accepted as an object.
        min_pixels_during: px, the same inside a box in a frame during the fall (a falling object is often
            partly hidden by the walls: the 4 cm ball shows ~150 px whole, 20-40 px half hidden).
        ceiling: m above the box tops: changed points higher than this (the arm) are ignored.
        floor_margin: m below the table: points lower than this are ignored as outliers.
        rim_margin: m the rest point's visible top must be below a box top to count as inside it.
        hang_depth, hang_fraction: an object whose rest point is over an opening but not below its rim is
            still in the box if at least ``hang_fraction`` of its points are inside the opening and
            ``hang_depth`` m below the rim (it hangs over the rim into the box).
        color_match: chromaticity difference (r and g over r + g + b) under which an appeared and a vanished
            region are one moved object, if their brightness differs by less than ``brightness_ratio``.
        move_radius: m, farthest an older object is taken to have moved between the two images.
        shift_radius, shift_fraction: px, int; an appeared region is also an older object that shifted or
            rocked if, within ``shift_radius`` of it, something vanished and the before image shows object
            pixels (not the table or a box wall, to ``static_tolerance`` m) of its colour, at least
            ``shift_fraction`` of its size.
        area_ratio: a moved object's appeared region is at most ``area_ratio`` x what vanished (+ min_pixels);
            a larger one holds something new (the thrown object touching a moved one).
    """

    depth_change: float = 0.008
    color_change: float = 36.0
    recede_tolerance: float = 0.008
    smooth: int = 5
    min_pixels: int = 40
    min_pixels_during: int = 20
    ceiling: float = 0.15
    floor_margin: float = 0.05
    rim_margin: float = 0.005
    hang_depth: float = 0.02
    hang_fraction: float = 0.15
    color_match: float = 0.03
    brightness_ratio: float = 1.6
    move_radius: float = 0.5
    shift_radius: int = 8
    area_ratio: float = 1.25
    shift_fraction: float = 0.25
    static_tolerance: float = 0.015

    def __post_init__(self) -> None:
        for k in ("depth_change", "color_change", "recede_tolerance", "ceiling", "floor_margin", "rim_margin",
                  "hang_depth", "hang_fraction", "color_match", "brightness_ratio", "move_radius", "shift_fraction",
                  "static_tolerance", "area_ratio"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"LandingThresholds.{k} = {v!r} must be finite and >= 0")
        if self.smooth not in (1, 3, 5):
            raise ValueError(f"LandingThresholds.smooth = {self.smooth!r} must be 1, 3 or 5 (px, median filter)")
        if not (isinstance(self.shift_radius, int) and self.shift_radius >= 0):
            raise ValueError(f"LandingThresholds.shift_radius = {self.shift_radius!r} must be an integer >= 0 (px)")
        if self.brightness_ratio < 1:
            raise ValueError(f"LandingThresholds.brightness_ratio = {self.brightness_ratio!r} must be >= 1")
        for k in ("min_pixels", "min_pixels_during"):
            v = getattr(self, k)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"LandingThresholds.{k} = {v!r} must be an integer >= 1 (px)")


@dataclass(frozen=True)
class Landing:
    """One tracked landing.

    Attributes:
        box: index of the box the object is in, or None (landed elsewhere in view, or not seen).
        p_hat: estimated landing point (3,), base frame, m (see the module docstring); None if not seen.
        changed_pixels: appeared pixels in the region of interest of the final image (after speckle removal).
        rest_point: median of the object's observed points (3,), m (z = its visible top); None if not seen.
        object_pixels: pixels of the region taken as the thrown object (0 if not seen).
        moved_regions: appeared regions explained as older objects that moved (final image).
        source: "after" (the final image), "during" (a frame during the fall), or None (not seen).
    """

    box: int | None
    p_hat: np.ndarray | None
    changed_pixels: int
    rest_point: np.ndarray | None = None
    object_pixels: int = 0
    moved_regions: int = 0
    source: str | None = None

    @property
    def seen(self) -> bool:
        return self.p_hat is not None

    def to_dict(self) -> dict:
        return {"box": self.box, "p_hat": None if self.p_hat is None else self.p_hat.tolist(),
                "changed_pixels": self.changed_pixels,
                "rest_point": None if self.rest_point is None else self.rest_point.tolist(),
                "object_pixels": self.object_pixels, "moved_regions": self.moved_regions, "source": self.source}


LANDING_ESTIMATES = ("box", "rest")


def check_landing_estimate(estimate: str) -> None:
    if estimate not in LANDING_ESTIMATES:
        raise ValueError(f"landing_estimate must be one of {LANDING_ESTIMATES}, got {estimate!r}")


def label_point(landing: Landing, targets: np.ndarray, estimate: str = "box") -> np.ndarray | None:
    """The landing point p-hat a throw's residual label is computed at (base frame, m), or None if not seen.

    ``estimate`` "box": a landing in box k is placed at that box's target ``targets[k]``, the paper's estimate
    ("detect which bin it landed in", Sec. VI), and ``landing.p_hat`` elsewhere. "rest": ``landing.p_hat``
    everywhere, the object's rest point. In a box the rest point lies past where the object came down by how far
    it bounced and slid (biased outward along the throw, ``landing_accuracy``), so rest-point labels of hits ask
    for slower throws than the hits had: a residual trained on them drifts short (docs/RESULTS.md, session 6).
    """
    check_landing_estimate(estimate)
    if landing.p_hat is None:
        return None
    if estimate == "box" and landing.box is not None:
        return np.asarray(targets, dtype=float)[landing.box].copy()
    return np.asarray(landing.p_hat, dtype=float).copy()


@dataclass(frozen=True)
class _Region:
    """A connected change region: its pixel count, flat pixel indices, base-frame points (n x 3, m), median
    point and median colour."""

    pixels: int
    index: np.ndarray
    points: np.ndarray
    median: np.ndarray
    color: np.ndarray


def _regions(mask: np.ndarray, points: np.ndarray, color: np.ndarray, min_pixels: int) -> list[_Region]:
    _, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    out = []
    flat = labels.reshape(-1)
    for k in np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] >= min_pixels) + 1:
        idx = np.flatnonzero(flat == k)
        pts = points.reshape(-1, 3)[idx]
        out.append(_Region(len(idx), idx, pts, np.median(pts, axis=0), np.median(color.reshape(-1, 3)[idx], axis=0)))
    return out


@dataclass(frozen=True)
class _Detection:
    """The change regions of one image pair: new (unexplained) regions, largest first, and moved older objects."""

    new: list[_Region]
    moved: list[_Region]
    changed_pixels: int


class LandingTracker:
    """Which box did the thrown object land in, and where, from overhead images before and after a throw.

    Args:
        targets: (n, 3) box target points p (the middle of each top opening), base frame, m.
        yaws: (n,) box yaws about z (rad); a box's ``size[0]`` side lies along its yaw.
        size: (length, width, height) of the openings (m), e.g. (0.25, 0.15, 0.20).
        table_height: z of the table the boxes stand on (m).
        intrinsics: the overhead camera's ``CameraIntrinsics`` or 3x3 matrix (px).
        cam_to_base: the overhead camera's 4x4 camera-to-base pose (OpenCV camera frame).
        thresholds: change-detection thresholds.
        ignore_xy: ((x0, x1), (y0, y1)) region (m) whose changes are ignored (the picking workspace), or None.
        wall: the boxes' wall thickness (m), outside the openings.
    """

    def __init__(self, targets, yaws, size, table_height: float, intrinsics, cam_to_base,
                 thresholds: LandingThresholds | None = None, ignore_xy=None, wall: float = 0.01):
        t = np.asarray(targets, dtype=float)
        y = np.asarray(yaws, dtype=float).reshape(-1)
        if t.ndim != 2 or t.shape[1] != 3 or len(t) == 0 or not np.all(np.isfinite(t)):
            raise ValueError(f"targets must be a non-empty finite (n, 3) array (m), got shape {t.shape}")
        if y.shape != (len(t),) or not np.all(np.isfinite(y)):
            raise ValueError(f"yaws must be {len(t)} finite angles (rad), got shape {y.shape}")
        sz = tuple(float(v) for v in size)
        if len(sz) != 3 or not all(math.isfinite(v) and v > 0 for v in sz):
            raise ValueError(f"size must be (length, width, height) > 0 (m), got {size!r}")
        if not math.isfinite(table_height):
            raise ValueError(f"table_height must be finite (m), got {table_height!r}")
        if not (math.isfinite(wall) and wall >= 0):
            raise ValueError(f"wall must be a finite thickness >= 0 (m), got {wall!r}")
        self.targets, self.yaws, self.size, self.table_height = t, y, sz, float(table_height)
        self.wall = float(wall)
        self.intrinsics, self.cam_to_base = intrinsics, np.asarray(cam_to_base, dtype=float)
        backproject(np.zeros((1, 1), np.float32), intrinsics, self.cam_to_base)  # validates both
        self.thresholds = thresholds or LandingThresholds()
        self.ignore_xy = None if ignore_xy is None else tuple(tuple(float(v) for v in r) for r in ignore_xy)
        self.top = float(t[:, 2].max())

    @classmethod
    def from_cell(cls, cell, camera, thresholds: LandingThresholds | None = None) -> LandingTracker:
        """A tracker for a ``tossingbot.cell.config.Cell`` and its overhead ``RGBDCamera`` (calibrated: extrinsics known).
        The picking workspace is ignored."""
        pose = camera.extrinsics
        if pose is None:
            raise ValueError("the overhead camera has no extrinsics (camera-to-base pose); calibrate it first")
        ws = cell.workspace
        return cls(cell.boxes.targets, cell.boxes.yaw, cell.boxes.size, cell.table_height, camera.intrinsics, pose,
                   thresholds, ignore_xy=(ws.x, ws.y), wall=cell.boxes.wall)

    # ------------------------------------------------------------------------------------------------
    def boxes_at(self, points) -> np.ndarray:
        """Per point (..., >= 2) the index of the box whose opening footprint contains its (x, y), else -1."""
        p = np.asarray(points, dtype=float)
        d = p[..., None, :2] - self.targets[:, :2]
        c, s = np.cos(self.yaws), np.sin(self.yaws)
        u, v = c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]
        inside = (np.abs(u) <= self.size[0] / 2) & (np.abs(v) <= self.size[1] / 2)
        return np.where(inside.any(axis=-1), np.argmax(inside, axis=-1), -1)

    def box_at(self, point) -> int | None:
        """The box whose opening footprint contains ``point``'s (x, y), else None (as the simulator's truth)."""
        k = int(self.boxes_at(np.asarray(point, dtype=float)[:2]))
        return None if k < 0 else k

    def change_masks(self, before, after) -> dict[str, np.ndarray]:
        """Per-pixel masks and data of one image pair: ``appeared``, ``vanished`` (in the region of interest,
        speckle removed), ``points_after``/``points_before`` (H x W x 3, m), ``color_after``/``color_before``
        (H x W x 3 uint8)."""
        th = self.thresholds
        db, da = np.asarray(before.depth, dtype=np.float32), np.asarray(after.depth, dtype=np.float32)
        if db.shape != da.shape or db.ndim != 2:
            raise ValueError(f"before/after depth must be equal H x W images, got {db.shape} and {da.shape}")
        cb, ca = np.asarray(before.color), np.asarray(after.color)
        if cb.shape != (*db.shape, 3) or ca.shape != cb.shape:
            raise ValueError(f"before/after colour must be H x W x 3 matching depth {db.shape}, got {cb.shape}, "
                             f"{ca.shape}")
        pa, va = backproject(da, self.intrinsics, self.cam_to_base)
        pb, vb = backproject(db, self.intrinsics, self.cam_to_base)
        both = va & vb
        # median-filtered differences: noise down by ~smooth / 1.25, and, unlike a mean, no leak of a change
        # across a depth edge into the unchanged pixels around it
        diff = np.where(both, db - da, 0.0).astype(np.float32)  # > 0: nearer now
        dcol = np.abs(ca.astype(np.int16) - cb.astype(np.int16)).sum(axis=2).astype(np.float32)
        if th.smooth > 1:
            diff, dcol = cv2.medianBlur(diff, th.smooth), cv2.medianBlur(dcol, th.smooth)
        ok = both
        appeared = ok & ((diff > th.depth_change) | ((dcol > th.color_change) & (diff > -th.recede_tolerance)))
        vanished = ok & (diff < -th.depth_change)
        z_hi, z_lo = self.top + th.ceiling, self.table_height - th.floor_margin
        for mask, pts in ((appeared, pa), (vanished, pb)):
            mask &= (pa[..., 2] < z_hi) & (pb[..., 2] < z_hi) & (pts[..., 2] > z_lo)
            if self.ignore_xy is not None:
                (x0, x1), (y0, y1) = self.ignore_xy
                mask &= ~((pts[..., 0] >= x0) & (pts[..., 0] <= x1) & (pts[..., 1] >= y0) & (pts[..., 1] <= y1))
        kernel = np.ones((3, 3), np.uint8)
        appeared = cv2.morphologyEx(appeared.astype(np.uint8), cv2.MORPH_OPEN, kernel) > 0
        vanished = cv2.morphologyEx(vanished.astype(np.uint8), cv2.MORPH_OPEN, kernel) > 0
        return {"appeared": appeared, "vanished": vanished, "points_after": pa, "points_before": pb,
                "color_after": ca, "color_before": cb, "valid_before": vb}

    def static_scene(self, points: np.ndarray) -> np.ndarray:
        """Per point (..., 3) (m, base frame): does it lie on the known static scene, the table plane or a
        box's walls (within ``static_tolerance``)? The rest are objects (or the arm)."""
        tol = self.thresholds.static_tolerance
        p = np.asarray(points, dtype=float)
        z = p[..., 2]
        table = np.abs(z - self.table_height) < tol
        d = p[..., None, :2] - self.targets[:, :2]
        c, s = np.cos(self.yaws), np.sin(self.yaws)
        u, v = np.abs(c * d[..., 0] + s * d[..., 1]), np.abs(-s * d[..., 0] + c * d[..., 1])
        hl, hw = self.size[0] / 2, self.size[1] / 2
        in_slab = (u <= hl + self.wall + tol) & (v <= hw + self.wall + tol) & ((u >= hl - tol) | (v >= hw - tol))
        return table | (in_slab.any(axis=-1) & (z <= self.top + tol))

    def _moved(self, region: _Region, vanished: list[_Region], m: dict) -> bool:
        """Is ``region`` an older object that moved? Either a vanished region nearby has its colour (it moved
        away from there), or the before image shows an object of its colour right around it (it shifted or
        rocked a little). Colours are compared by chromaticity (r, g over r + g + b) and loosely by
        brightness, since a moved object is lit differently."""
        th = self.thresholds

        def chroma(c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            c = np.asarray(c, dtype=float) + 1.0
            total = c.sum(axis=-1)
            return c[..., :2] / total[..., None], total

        def explained_by(vanished_pixels: int) -> bool:  # a moved object leaves about as much as it covers
            return region.pixels <= th.area_ratio * vanished_pixels + th.min_pixels

        ca, sa = chroma(region.color)
        for v in vanished:
            cv, sv = chroma(v.color)
            if (np.abs(ca - cv).max() <= th.color_match and 1 / th.brightness_ratio <= sa / sv <= th.brightness_ratio
                    and np.linalg.norm(region.median[:2] - v.median[:2]) <= th.move_radius
                    and explained_by(v.pixels)):
                return True
        if th.shift_radius <= 0:
            return False
        h, w = m["color_before"].shape[:2]
        mask = np.zeros(h * w, np.uint8)
        mask[region.index] = 1
        r = th.shift_radius
        near = cv2.dilate(mask.reshape(h, w), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
        idx = np.flatnonzero(near.reshape(-1))
        n_vanished = int(m["vanished"].reshape(-1)[idx].sum())
        if n_vanished == 0 or not explained_by(n_vanished):
            return False  # nothing left from around it: a new object (perhaps on an older one of its colour)
        idx = idx[m["valid_before"].reshape(-1)[idx]]
        idx = idx[~self.static_scene(m["points_before"].reshape(-1, 3)[idx])]
        if len(idx) == 0:
            return False
        cb, sb = chroma(m["color_before"].reshape(-1, 3)[idx])
        same = (np.abs(cb - ca).max(axis=-1) <= th.color_match) & (sb / sa <= th.brightness_ratio) \
            & (sa / sb <= th.brightness_ratio)
        return int(same.sum()) >= max(th.min_pixels // 2, th.shift_fraction * region.pixels)

    def _detect(self, before, after, in_box_only: bool) -> _Detection:
        """The appeared regions of one image pair, split into new ones and older objects that moved."""
        th = self.thresholds
        m = self.change_masks(before, after)
        appeared = m["appeared"]
        if in_box_only:  # during the fall: only what is inside an opening, below its rim
            idx = np.flatnonzero(appeared)
            pts = m["points_after"].reshape(-1, 3)[idx]
            k = self.boxes_at(pts)
            keep = (k >= 0) & (pts[:, 2] < self.targets[np.maximum(k, 0), 2] - th.rim_margin)
            appeared = np.zeros_like(appeared)
            appeared.reshape(-1)[idx[keep]] = True
        n_changed = int(appeared.sum())
        min_pixels = th.min_pixels_during if in_box_only else th.min_pixels
        if n_changed < min_pixels:
            return _Detection([], [], n_changed)
        regions = _regions(appeared, m["points_after"], m["color_after"], min_pixels)
        if not regions:
            return _Detection([], [], n_changed)
        gone = _regions(m["vanished"], m["points_before"], m["color_before"], max(1, th.min_pixels // 2))
        moved = [self._moved(r, gone, m) for r in regions]
        new = sorted((r for r, mv in zip(regions, moved, strict=True) if not mv), key=lambda r: -r.pixels)
        return _Detection(new, [r for r, mv in zip(regions, moved, strict=True) if mv], n_changed)

    def _landing(self, region: _Region, n_changed: int, moved: int, source: str) -> Landing:
        th = self.thresholds
        rest = region.median.astype(float)
        box = self.box_at(rest)
        if box is not None and rest[2] > self.targets[box, 2] - th.rim_margin:
            # high over the opening: hanging over the rim into the box (part of it deep inside), or bridging
            # the opening on the rims / lying on a pile above it (nothing deep inside): not in the box
            pts = region.points
            deep = (self.boxes_at(pts) == box) & (pts[:, 2] < self.targets[box, 2] - th.hang_depth)
            if deep.mean() < th.hang_fraction:
                box = None
        if box is not None:
            p_hat = np.array([rest[0], rest[1], self.targets[box, 2]])
        elif rest[2] < self.top - th.rim_margin:
            p_hat = np.array([rest[0], rest[1], self.table_height])
        else:
            p_hat = rest.copy()
        return Landing(box, p_hat, n_changed, rest, region.pixels, moved, source)

    def observe(self, before, after, during: Sequence = ()) -> Landing:
        """Track one throw.

        Args:
            before: ``RGBDFrame`` captured before the throw.
            after: ``RGBDFrame`` captured once the object came to rest, the arm out of view of the landing zone.
            during: optional frames captured after the release while the object falls (oldest first); they
                are only used when ``after`` shows no new object (see the module docstring, step 5).
        """
        final = self._detect(before, after, in_box_only=False)
        n_moved = len(final.moved)
        if final.new:
            return self._landing(final.new[0], final.changed_pixels, n_moved, "after")
        if not during:
            return Landing(None, None, final.changed_pixels, moved_regions=n_moved)
        # Pixels where an older object was seen moving in any frame: what is seen there is that object (it may
        # rock, and in some frames show only its risen part, with nothing vanished to explain it).
        h, w = np.asarray(after.depth).shape
        moving = np.zeros(h * w, dtype=bool)
        dets = []
        for frame in during:
            d = self._detect(before, frame, in_box_only=True)
            dets.append(d)
            for r in d.moved:
                moving[r.index] = True
        for r in final.moved:
            moving[r.index] = True
        for d in reversed(dets):  # the last frame that saw the thrown object inside a box
            for r in d.new:
                if moving[r.index].any():
                    continue
                land = self._landing(r, final.changed_pixels, n_moved, "during")
                if land.box is not None:
                    return land
        return Landing(None, None, final.changed_pixels, moved_regions=n_moved)
# ----------------------------------------------------------------------------------------------------
# When to capture the ``during`` frames
# ----------------------------------------------------------------------------------------------------

DURING_PERIOD = 0.05  # s between frames during the fall (the D415 streams at 30-90 fps; the simulator renders)
DURING_WINDOW = 1.0  # s of frames, from DURING_LEAD x the planned flight time after the release
DURING_LEAD = 0.8


def flight_time(release_position, release_velocity, target_height: float, g: float = 9.81) -> float:
    """Time (s) from the release until a ballistic flight descends through ``target_height`` (m, base frame)."""
    z0, vz = float(np.asarray(release_position)[2]), float(np.asarray(release_velocity)[2])
    disc = vz * vz + 2.0 * g * (z0 - target_height)
    if disc < 0:
        raise ValueError(f"a release at z = {z0:.3f} m with vz = {vz:.3f} m/s never reaches z = {target_height} m")
    return (vz + math.sqrt(disc)) / g


def during_times(release_position, release_velocity, target_height: float, g: float = 9.81,
                 period: float = DURING_PERIOD, window: float = DURING_WINDOW, lead: float = DURING_LEAD) -> np.ndarray:
    """Times after the release (s) at which to capture ``during`` frames for ``LandingTracker.observe``."""
    t0 = lead * flight_time(release_position, release_velocity, target_height, g)
    return t0 + np.arange(0.0, window + 1e-9, period)


# ----------------------------------------------------------------------------------------------------
# Evaluation against the simulator's truth (imports the simulator lazily; the tracker itself does not)
# ----------------------------------------------------------------------------------------------------

REST_SPEED = 5e-3  # m/s: every object slower than this = at rest
REST_TIMEOUT = 4.0  # s of simulated time after the release to wait for rest


def _at_rest(sim) -> bool:
    return all(np.linalg.norm(sim.object_velocity(b)) < REST_SPEED for b in sim.objects)


def scripted_throw(sim, cell, arm, name: str, aim, rng, capture_during: bool = True) -> dict | None:
    """One scripted grasp-and-throw of a fresh ``name`` object at ``aim`` (m) in ``sim`` (a ``SimCell``),
    capturing the overhead frames for tracking (``tossingbot.bench.single_throw``'s steps, plus the cameras).

    Returns None if the grasp or the throw could not be executed (the cell is then unusable if the arm
    stopped), else a dict: ``body``, ``before``/``after`` frames, ``during`` frames, ``crossing`` (the true
    crossing of the aim height, or None), ``rest`` (true rest position) and ``truth_box``.
    """
    from planning.grasp import plan_grasp
    from planning.throw import plan_throw
    from tossingbot.bench.single_throw import GRASP_REGION, execute, grasp_angle

    cam = sim.cameras["overhead"]
    ws = cell.workspace
    centre = np.array([(ws.x[0] + ws.x[1]) / 2, (ws.y[0] + ws.y[1]) / 2])
    body = sim.place_object(name, centre + rng.uniform(-GRASP_REGION, GRASP_REGION, 2),
                            yaw=float(rng.uniform(-np.pi, np.pi)))
    com, _ = sim.object_pose(body)
    grasp = plan_grasp(arm, cell.limits, np.array(sim.robot.getActualQ()), com, grasp_angle(sim, body),
                       dt=cell.dt, close_time=arm.gripper.close_time, ik_seed=getattr(cell, "grasp_seed", None))
    execute(sim, cell, grasp.trajectory, {"gripper_close_command": lambda: sim.gripper.close(blocking=False)})
    sim.robot.wait(0.1)
    if not (sim.gripper.is_holding() and sim.in_contact_with_gripper(body)):
        sim.remove_object(body)
        sim.gripper.open()
        sim.robot.moveJ(cell.home)
        return None
    before = cam.read()
    plan = plan_throw(arm, cell.limits, aim, cell.release.c_d, cell.release.c_h, np.array(sim.robot.getActualQ()),
                      dt=cell.dt, release_latency=arm.gripper.open_latency, g=cell.release.gravity)
    k_rel = plan.trajectory.events["release"]
    times = during_times(plan.release.position, plan.release.velocity, float(aim[2]), cell.release.gravity)
    state = {"prev": sim.object_pose(body)[0], "cross": None, "t_rel": None, "next": 0}
    during = []

    def after_tick(k: int) -> None:
        pos = sim.object_pose(body)[0]
        if k >= k_rel:
            if state["t_rel"] is None:
                state["t_rel"] = sim.robot.time
            prev = state["prev"]
            if state["cross"] is None and prev[2] > aim[2] >= pos[2]:
                a = (prev[2] - aim[2]) / (prev[2] - pos[2])
                state["cross"] = prev + a * (pos - prev)
            if capture_during and state["next"] < len(times) \
                    and sim.robot.time - state["t_rel"] >= times[state["next"]] - 1e-9:
                during.append(cam.read())
                state["next"] += 1
        state["prev"] = pos

    execute(sim, cell, plan.trajectory, {"gripper_open_command": lambda: sim.gripper.open(blocking=False)},
            after_tick=after_tick)
    t_end = sim.robot.time + REST_TIMEOUT
    while sim.robot.time < t_end:
        sim.robot.step_period()
        after_tick(k_rel)
        done_capturing = not capture_during or state["next"] >= len(times)
        if done_capturing and state["cross"] is not None and round(sim.robot.time / cell.dt) % 25 == 0 \
                and _at_rest(sim):
            break
    sim.robot.moveJ(cell.home, speed=3.0, acceleration=6.0)  # the arm out of the overhead camera's view
    t_end = sim.robot.time + 1.0
    while sim.robot.time < t_end and not _at_rest(sim):
        sim.robot.wait(0.05)
    after = cam.read()
    rest = sim.object_pose(body)[0]
    inside = sim.box_of(rest)
    truth = inside if (inside is not None and rest[2] < cell.boxes.targets[inside, 2]) else None
    return {"body": body, "before": before, "after": after, "during": during, "crossing": state["cross"],
            "rest": rest, "truth_box": truth}


def _during_hits(tracker: LandingTracker, shot: dict) -> list[int]:
    """Indices of the during frames in which the object is seen inside a box (a diagnostic of the frame rate)."""
    hits = []
    for i, frame in enumerate(shot["during"]):
        d = tracker._detect(shot["before"], frame, in_box_only=True)
        if d.new and tracker._landing(d.new[0], 0, 0, "during").box is not None:
            hits.append(i)
    return hits


def landing_accuracy(cell, n_throws: int, seed: int = 0, noise: bool = False, objects=("seen",),
                     aim_spread: float = 0.10, throws_per_cell: int = 12, thresholds: LandingThresholds | None = None,
                     capture_during: bool = True, first_cell: int = 0, progress=None, inspect=None) -> dict:
    """Real scripted throws in the simulator, tracked from the overhead camera, scored against the truth.

    Each throw (``scripted_throw``): one object drawn from ``objects`` is placed in the bin, grasped top-down
    at its centre of mass and thrown physics-only at a random box's target moved by a uniform offset of up to
    ``aim_spread`` m in x and y (so that some throws miss: rims, the table, other boxes). The overhead frame
    "before" is read after the grasp (the arm over the bin); "during" frames every ``DURING_PERIOD`` s for
    ``DURING_WINDOW`` s from ``DURING_LEAD`` x the flight time after the release; "after" once the objects are
    at rest and the arm is back home. Thrown objects stay where they land, so later throws land among earlier
    ones; every ``throws_per_cell`` throws a fresh cell starts. Truth: the simulator's box of the object's rest
    position (below the box top), as ``single_throw`` scores a throw. Cell c (0, 1, ...) draws from its own
    generator (seed, c), so ``first_cell`` replays the tail of a longer run. ``progress(k, n, row)`` and
    ``inspect(row, shot)`` (the frames; see ``scripted_throw``) are called after every throw.

    Returns a dict: ``box_accuracy`` (fraction of throws whose tracked box == truth; with the during frames),
    ``box_accuracy_after_only`` (the final image only), counts, the errors of p_hat against the true rest point
    and against the true crossing of the target height, and every throw.
    """
    from drivers.pybullet.cell import SimCell
    from drivers.pybullet.objects import resolve_objects
    from tossingbot.cell.arm import cell_arm
    from tossingbot.cell.sim_spec import sim_spec

    if n_throws < 1:
        raise ValueError(f"n_throws must be >= 1, got {n_throws}")
    arm = cell_arm(cell)
    pool = resolve_objects(list(objects))
    rows: list[dict] = []
    sim, tracker, rng, n_cells, in_cell, skipped = None, None, None, first_cell, 0, 0
    t0 = time.perf_counter()
    try:
        while len(rows) < n_throws:
            if sim is None or in_cell >= throws_per_cell:
                if sim is not None:
                    sim.close()
                sim = SimCell(sim_spec(cell, seed * 1000 + n_cells), noise=noise)
                rng = np.random.default_rng([seed, n_cells])
                tracker = LandingTracker.from_cell(cell, sim.cameras["overhead"], thresholds)
                n_cells, in_cell = n_cells + 1, 0
            name = pool[int(rng.integers(len(pool)))]
            box = int(rng.integers(len(cell.boxes.targets)))
            aim = cell.boxes.targets[box] + np.array([*rng.uniform(-aim_spread, aim_spread, 2), 0.0])
            try:
                shot = scripted_throw(sim, cell, arm, name, aim, rng, capture_during)
            except Exception:  # a protective stop or an unplannable aim: not a landing to score
                shot = None
                sim.close()
                sim = None
            if shot is None:
                skipped += 1
                continue
            in_cell += 1
            t1 = time.perf_counter()
            land = tracker.observe(shot["before"], shot["after"], shot["during"])
            dt_obs = time.perf_counter() - t1
            land_after = tracker.observe(shot["before"], shot["after"]) if land.source == "during" else land
            rest, crossing, truth = shot["rest"], shot["crossing"], shot["truth_box"]
            row = {"cell": n_cells - 1, "object": name, "aimed_box": box, "truth_box": truth,
                   "tracked_box": land.box, "correct": land.box == truth,
                   "tracked_box_after_only": land_after.box, "correct_after_only": land_after.box == truth,
                   "rest_point": rest.tolist(), "crossing_point": None if crossing is None else crossing.tolist(),
                   "n_during": len(shot["during"]), "observe_s": dt_obs,
                   "during_hits": _during_hits(tracker, shot) if land.source == "during" else None,
                   **{("tracked_" + k if k == "rest_point" else k): v for k, v in land.to_dict().items() if k != "box"}}
            if land.p_hat is not None:
                row["p_hat_rest_error"] = float(np.linalg.norm(land.p_hat[:2] - rest[:2]))
                if crossing is not None:
                    row["p_hat_crossing_error"] = float(np.linalg.norm(land.p_hat[:2] - crossing[:2]))
                    if land.box is not None:
                        row["target_crossing_error"] = float(np.linalg.norm(cell.boxes.targets[land.box, :2]
                                                                            - crossing[:2]))
            rows.append(row)
            if progress is not None:
                progress(len(rows), n_throws, row)
            if inspect is not None:
                inspect(row, shot)
    finally:
        if sim is not None:
            sim.close()

    def stats(key: str, where) -> dict | None:
        v = np.array([r[key] for r in rows if key in r and where(r)])
        if len(v) == 0:
            return None
        return {"n": len(v), "median_m": float(np.median(v)), "p90_m": float(np.percentile(v, 90)),
                "max_m": float(v.max())}

    def in_box(r) -> bool:
        return r["correct"] and r["truth_box"] is not None

    def elsewhere(r) -> bool:
        return r["correct"] and r["truth_box"] is None and r["p_hat"] is not None

    boxed = [r for r in rows if r["truth_box"] is not None]
    return {
        "bench": "landing", "n_throws": len(rows), "skipped": skipped, "seed": seed, "noise": noise,
        "objects": list(objects), "aim_spread_m": aim_spread, "throws_per_cell": throws_per_cell,
        "capture_during": capture_during,
        "box_accuracy": float(np.mean([r["correct"] for r in rows])),
        "box_accuracy_after_only": float(np.mean([r["correct_after_only"] for r in rows])),
        "correct": int(sum(r["correct"] for r in rows)),
        "truth_in_a_box": len(boxed), "truth_in_a_box_correct": int(sum(r["correct"] for r in boxed)),
        "truth_elsewhere": len(rows) - len(boxed),
        "from_during_frames": int(sum(r["source"] == "during" for r in rows)),
        "not_seen": int(sum(r["p_hat"] is None for r in rows)),
        "p_hat_vs_rest_in_box": stats("p_hat_rest_error", in_box),
        "p_hat_vs_rest_elsewhere": stats("p_hat_rest_error", elsewhere),
        "p_hat_vs_crossing_in_box": stats("p_hat_crossing_error", in_box),
        "box_target_vs_crossing": stats("target_crossing_error", in_box),
        "observe_s_median": float(np.median([r["observe_s"] for r in rows])),
        "wall_s": time.perf_counter() - t0,
        "throws": rows,
    }


def print_report(rep: dict) -> None:
    """Human-readable summary of a ``landing_accuracy`` report."""
    def cm(s: dict | None) -> str:
        return "-" if s is None else f"median {s['median_m'] * 100:.1f} cm, p90 {s['p90_m'] * 100:.1f} cm (n {s['n']})"

    print(f"landing tracking vs simulator truth: {rep['n_throws']} scripted throws of {rep['objects']} (seed "
          f"{rep['seed']}, camera noise {'on' if rep['noise'] else 'off'}, aim spread {rep['aim_spread_m']} m)")
    print(f"  box == truth: {rep['correct']}/{rep['n_throws']} = {rep['box_accuracy']:.1%} "
          f"(final image only: {rep['box_accuracy_after_only']:.1%}); truth in a box {rep['truth_in_a_box']} "
          f"({rep['truth_in_a_box_correct']} right), elsewhere {rep['truth_elsewhere']}; "
          f"found in the during frames {rep['from_during_frames']}, not seen {rep['not_seen']}")
    print(f"  p_hat vs true rest point: in a box {cm(rep['p_hat_vs_rest_in_box'])}; "
          f"elsewhere {cm(rep['p_hat_vs_rest_elsewhere'])}")
    print(f"  vs the true crossing of the target height (in a box): p_hat {cm(rep['p_hat_vs_crossing_in_box'])}; "
          f"box target {cm(rep['box_target_vs_crossing'])}")
    print(f"  observe() median {rep['observe_s_median'] * 1e3:.0f} ms; wall {rep['wall_s']:.0f} s")
    for r in rep["throws"]:
        if not r["correct"]:
            print(f"    wrong: {r['object']} aimed at box {r['aimed_box']}: truth {r['truth_box']}, tracked "
                  f"{r['tracked_box']} ({r['source']}), rest {np.round(r['rest_point'], 3).tolist()}")


def main(argv: list[str] | None = None) -> int:
    import argparse
    import json
    from pathlib import Path

    from tossingbot.cell.config import DEFAULT_CELL, load_cell

    ap = argparse.ArgumentParser(prog="python -m tossingbot.perception.landing",
                                 description="landing tracking accuracy against the simulator's truth")
    ap.add_argument("--cell", default=str(DEFAULT_CELL))
    ap.add_argument("--throws", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--noise", action="store_true", help="camera noise model on")
    ap.add_argument("--objects", nargs="+", default=["seen"])
    ap.add_argument("--aim-spread", type=float, default=0.10, help="m, uniform aim offset in x and y")
    ap.add_argument("--no-during", action="store_true", help="do not capture frames during the fall")
    ap.add_argument("--json", default=None, help="write the report here")
    args = ap.parse_args(argv)

    def progress(k: int, n: int, row: dict) -> None:
        print(f"\r{k}/{n} throws", end="", flush=True)

    rep = landing_accuracy(load_cell(args.cell), args.throws, args.seed, args.noise, tuple(args.objects),
                           args.aim_spread, capture_during=not args.no_during, progress=progress)
    print()
    print_report(rep)
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(rep, indent=1))
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
