"""Landing tracking from the overhead RGB-D camera (Sec. VI): where did the thrown object come to rest?

"After each throw, we approximate the object's actual landing location p-hat using a calibrated overhead
RGB-D camera to detect which bin it landed in (i.e. detect visual changes in the landing zone before and
after the throw)." ``LandingTracker.observe(before, after, during)`` does that from images only; no
simulator truth is used (``tossingbot.bench.landing``, ``tossingbot bench landing``, compares it with the
simulator's truth).

Why this module is longer than the others (~510 lines): it is one algorithm, its thresholds and the account of
why each threshold has its value; about a third of it is this documentation. Splitting the steps below into
modules would separate each rule from the reason it is written so.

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
   fall (``during_times``: every 50 ms from 0.5 x the planned flight time after the release to 1 s after
   0.8 x it) are searched from the last to the first for a new object inside a box opening below its rim (which excludes
   the arm and the object in flight; ``min_pixels_during``, as it is often half hidden); the last one seen
   gives the box (``Landing.source == "during"``). A region overlapping pixels where an older
   object was seen moving in any of these frames is that object (one that rocks can show only its risen
   part in some frames, with nothing vanished to explain it), not the thrown one. Without ``during`` frames
   such a landing is "not seen" (box None).
6. p_hat, the estimated landing point for the residual label. In a box: (rest x, rest y, box-top z).
   Elsewhere: (rest x, rest y, table height), or the visible top if the object rests high (on a rim).
   Against the object's true rest position it is 0.5 cm median, 1.4-2.8 cm p90 (``tossingbot bench landing``,
   200 throws); as an estimate of where the object crossed the target height it is off by how far the object bounced
   and rolled (about 10 cm median in a box, biased outward along the throw by ~4 cm on average, also
   measured there), so the paper's box-resolution estimate, the landed box's target
   ``cell.boxes.targets[box]``, is closer to the crossing (about 6 cm median).
   ``tossingbot.learning.labels.label_point`` chooses which of the two a throw's label uses (the box's target
   by default; a run.json without the setting, from before 2026-12-13, uses the rest point).
7. The crossing (``LandingTracker.crossing``): where the object came down through the target height, read from
   the fall frames instead of from where it slid to. From the frame nearest the planned flight time, forward
   (at most ``CROSSING_SEARCH`` frames) to the first frame that sees a new object (step 1-2's change, anywhere
   outside the picking workspace) with its visible top at or below the height, back while the frame before
   also does; the (x, y) is interpolated linearly in z between that frame's object and the previous frame's
   (above), or is that frame's when the previous one does not see it (above the ceiling). None when the first
   frame already sees it low (it came down before any frame, and may have slid since) or no frame sees it low.
   The visible top crosses a little before the centre of mass does (by about its half-height over the
   descent's slope). ``tossingbot bench landing`` measures it against the simulator's true crossing;
   ``LabelRules.off_box_label`` "crossing" labels off-box throws there, ``landing_estimate`` "crossing" every
   throw it finds.
"""

from __future__ import annotations

import math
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
        """A tracker for a ``tossingbot.cell.config.Cell`` and its overhead ``RGBDCamera`` (calibrated: extrinsics
        known). The picking workspace is ignored."""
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

    def crossing(self, before, during: Sequence, times, height: float, flight_time: float) -> np.ndarray | None:
        """Where the thrown object crossed ``height`` (m, base frame; the target box's top) descending, from the
        frames ``during`` the fall (``times``: s after the release, one per frame), or None if no frame sees it
        near that height outside the picking workspace (module docstring, step 7).

        ``flight_time``: the planned flight's time to ``height`` (s, ``flight_time``); the search starts at the
        frame nearest it and renders only the frames it looks at (the simulator's lazy frames)."""
        t = np.asarray(times, dtype=float)
        if len(t) != len(during):
            raise ValueError(f"{len(during)} frames during the fall but {len(t)} times")
        if len(t) == 0:
            return None
        seen: dict[int, np.ndarray | None] = {}

        def at(k: int) -> np.ndarray | None:  # the object's visible top in frame k, or None (not in view)
            if k not in seen:
                d = self._detect(before, during[k], in_box_only=False)
                seen[k] = d.new[0].median.astype(float) if d.new else None
            return seen[k]

        def low(k: int) -> bool:  # seen at or below the height
            p = at(k)
            return p is not None and p[2] <= height

        k = int(np.argmin(np.abs(t - flight_time)))
        last = min(len(t) - 1, k + CROSSING_SEARCH)
        while k < last and not low(k):  # on to the first frame that sees it low
            k += 1
        if not low(k):
            return None
        while k > 0 and low(k - 1):  # back, if it came down earlier than planned
            k -= 1
        if k == 0:  # low in the first frame: it came down before any frame saw it (it may have slid since)
            return None
        below, above = at(k), at(k - 1)
        if above is None:  # the frame before did not see it (above the ceiling, 0.15 m over the box tops): this one
            xy = below[:2]
        else:
            a = (above[2] - height) / (above[2] - below[2])
            xy = above[:2] + a * (below[:2] - above[:2])
        return np.array([xy[0], xy[1], height])


# ----------------------------------------------------------------------------------------------------
# When to capture the ``during`` frames
# ----------------------------------------------------------------------------------------------------

DURING_PERIOD = 0.05  # s between frames during the fall (the D415 streams at 30-90 fps; the simulator renders)
DURING_WINDOW = 1.0  # s of frames after DURING_LEAD x the planned flight time after the release
DURING_LEAD = 0.8
# the first frame, at this fraction of the planned flight time: a throw that falls short crosses the target height
# early, and ``LandingTracker.crossing`` needs a frame that sees it above that height first
DURING_FIRST = 0.5
CROSSING_SEARCH = 8  # frames past the planned crossing that ``LandingTracker.crossing`` looks at, at most


def flight_time(release_position, release_velocity, target_height: float, g: float = 9.81) -> float:
    """Time (s) from the release until a ballistic flight descends through ``target_height`` (m, base frame)."""
    z0, vz = float(np.asarray(release_position)[2]), float(np.asarray(release_velocity)[2])
    disc = vz * vz + 2.0 * g * (z0 - target_height)
    if disc < 0:
        raise ValueError(f"a release at z = {z0:.3f} m with vz = {vz:.3f} m/s never reaches z = {target_height} m")
    return (vz + math.sqrt(disc)) / g


def during_times(release_position, release_velocity, target_height: float, g: float = 9.81,
                 period: float = DURING_PERIOD, window: float = DURING_WINDOW, lead: float = DURING_LEAD,
                 first: float = DURING_FIRST) -> np.ndarray:
    """Times after the release (s) at which to capture ``during`` frames for ``LandingTracker.observe`` and
    ``LandingTracker.crossing``: every ``period`` s from ``first`` x the planned flight time to ``window`` s after
    ``lead`` x it (the frames before 2026-12-19 began at ``lead`` x it)."""
    t = flight_time(release_position, release_velocity, target_height, g)
    return first * t + np.arange(0.0, (lead - first) * t + window + 1e-9, period)
