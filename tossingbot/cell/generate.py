"""Random valid cells (``tossingbot make-cell``): a seeded layout of N boxes and an overhead camera that sees
them, everything else copied from ``configs/sim.toml``; each one passes ``tossingbot.cell.validation``.

Frames and units: the robot base frame (z up), metres, radians.

A layout: the boxes stand in one or two rows (rings about the base axis) centred on a random azimuth on the
side of the table away from the bin (``AZIMUTH_RANGE``): a single ring at ``SINGLE_RING`` m from the base
axis, or an inner ring at ``INNER_RING`` m (the UR5's throw passes 5 cm or more short of its walls at the
near end) and an outer one a box length and a random gap (``RING_GAP``) further out, at most ``MAX_RING`` m
(the release speed keeps about a 10 % margin there). Along a ring the boxes are a random gap apart
(``GAP``); each is jittered off its slot in radius and yaw, its 25 cm side roughly along the throw (radial),
as in the shipped cells, where landing errors are largest. The overhead camera then looks straight down at
the middle of the openings, from the least height (plus a random ``CAMERA_SLACK``) that fits every opening
``PIXEL_MARGIN`` px inside its image, the image's long side along the rows. A draw that breaks a rule of
``validation`` (table edge, depth, floor visibility, ...) or the generator's stricter ``PIXEL_MARGIN`` and
``FLOOR_VISIBLE`` is drawn again from the same generator: one seed, one cell.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tossingbot.cell.config import DEFAULT_CELL, Boxes, Cell, box_opening_corners, load_cell
from tossingbot.cell.validation import CellReport, max_tracking_depth, validate_cell

MAX_BOXES = 12  # a random box count is drawn from 1..MAX_BOXES
RING_BOXES = 7  # boxes on one ring at most; a layout has one or two rings
AZIMUTH_RANGE = (-0.30, math.pi + 0.30)  # rad: the layout's middle azimuth (the bin lies between -2.8 and -0.3 rad)
INNER_RING = (0.98, 1.12)  # m from the base axis, the inner ring's radius (of two)
SINGLE_RING = (0.98, 1.40)  # m, the radius of a single ring
RING_GAP = (0.03, 0.09)  # m between the walls of the two rings' boxes (the outer ring = inner + 0.27 m + gap)
MAX_RING = 1.45  # m: the outer ring's radius at most (release speed margin about 10 % at 1.48 m)
GAP = (0.03, 0.12)  # m between neighbouring boxes' walls along a ring
RADIAL_JITTER = 0.02  # m, uniform +- off the ring
YAW_JITTER = math.radians(8.0)  # rad, uniform +- off radial
CAMERA_HEIGHT_MIN = 1.45  # m above the box tops: not lower (the arm's follow-through stays far below)
CAMERA_SLACK = (0.0, 0.08)  # m added to the least height that fits
PIXEL_MARGIN = 20.0  # px from every opening to the image border (validation asks for 10)
FLOOR_VISIBLE = 0.5  # fraction of every box floor the overhead camera must see (validation asks for 0.4)
ATTEMPTS = 400  # draws before giving up


@dataclass(frozen=True)
class Layout:
    """A drawn cell: box targets (n x 3, m) and yaws (n, rad), the overhead camera's position, look-at and up
    (m), and the attempt that gave it."""

    targets: np.ndarray
    yaw: np.ndarray
    camera_position: np.ndarray
    camera_look_at: np.ndarray
    camera_up: np.ndarray
    attempt: int


def _rings(n: int, rng: np.random.Generator) -> list[int]:
    """How many boxes on the inner and the outer ring."""
    if n <= 3 or (n <= 6 and rng.random() < 0.4):
        return [n]
    inner = int(rng.integers((n + 1) // 2, min(n - 1, RING_BOXES) + 1))
    return [inner, n - inner]


def _draw_boxes(n: int, cell: Cell, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float] | None:
    """One draw of ``n`` box targets and yaws around a random azimuth (None: the outer ring would be too far)."""
    b = cell.boxes
    length, width = b.size[0] + 2 * b.wall, b.size[1] + 2 * b.wall
    top = cell.table_height + b.size[2]
    centre = float(rng.uniform(*AZIMUTH_RANGE))
    counts = _rings(n, rng)
    r = float(rng.uniform(*(INNER_RING if len(counts) > 1 else SINGLE_RING)))
    targets, yaws = [], []
    for ring, count in enumerate(counts):
        if ring:
            r += length + float(rng.uniform(*RING_GAP))
            if r > MAX_RING:
                return None
        gaps = rng.uniform(*GAP, size=max(count - 1, 0))
        # azimuths of the slots: neighbours' walls GAP apart on the chord at this radius (plus jitter room)
        steps = [2 * math.asin(min((width + 2 * RADIAL_JITTER * math.sin(YAW_JITTER) + g) / (2 * r), 1.0))
                 for g in gaps]
        span = float(np.sum(steps))
        offset = float(rng.uniform(-0.5, 0.5)) * (steps[0] if steps else 0.0)
        az = centre - span / 2 + offset + np.concatenate([[0.0], np.cumsum(steps)])
        for a in az:
            rho = r + float(rng.uniform(-RADIAL_JITTER, RADIAL_JITTER))
            targets.append([rho * math.cos(a), rho * math.sin(a), top])
            yaws.append(float(a + rng.uniform(-YAW_JITTER, YAW_JITTER)))
    return np.array(targets), np.array(yaws), centre


def _camera(cell: Cell, targets: np.ndarray, yaws: np.ndarray, centre: float,
            rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """An overhead camera looking straight down, its image's u axis along the rows (tangential at ``centre``),
    at the least height that fits every opening ``PIXEL_MARGIN`` px inside (None: not below the tracking depth)."""
    cam = cell.cameras["overhead"]
    boxes = Boxes(cell.boxes.size, cell.boxes.wall, targets, yaws)
    corners = np.vstack([box_opening_corners(boxes, k) for k in range(len(targets))])
    ex = np.array([-math.sin(centre), math.cos(centre)])  # image u (right) in the base xy plane
    ey = np.array([math.cos(centre), math.sin(centre)])  # image v (down) = radially outward: the base at the top
    a, c = corners @ ex, corners @ ey
    mid = ex * (a.max() + a.min()) / 2 + ey * (c.max() + c.min()) / 2
    half_u, half_v = (a.max() - a.min()) / 2, (c.max() - c.min()) / 2
    # a point at lateral offset x and depth h projects at cx + fx x / h: fit both sides of both axes
    need = max(cam.fx * half_u / (min(cam.cx, cam.width - 1 - cam.cx) - PIXEL_MARGIN),
               cam.fy * half_v / (min(cam.cy, cam.height - 1 - cam.cy) - PIXEL_MARGIN))
    top = float(targets[0, 2])
    h = max(need, CAMERA_HEIGHT_MIN) + float(rng.uniform(*CAMERA_SLACK))
    if h + (top - cell.table_height) > max_tracking_depth() - 0.01:
        return None
    position = np.array([mid[0], mid[1], top + h])
    look_at = np.array([mid[0], mid[1], cell.table_height])
    up = np.array([-ey[0], -ey[1], 0.0])  # image up = towards the base
    return position, look_at, up


def draw_layout(cell: Cell, n_boxes: int, seed: int) -> tuple[Layout, CellReport]:
    """The first draw from ``default_rng(seed)`` whose cell passes ``validate_cell`` with the generator's stricter
    ``PIXEL_MARGIN`` and ``FLOOR_VISIBLE``; ``ValueError`` after ``ATTEMPTS`` draws."""
    from tossingbot.cell.arm import cell_arm

    if isinstance(n_boxes, bool) or not (isinstance(n_boxes, int) and 1 <= n_boxes <= 2 * RING_BOXES):
        raise ValueError(f"a generated cell has 1 to {2 * RING_BOXES} boxes (two rings of at most {RING_BOXES}), "
                         f"got {n_boxes!r}")
    rng = np.random.default_rng(seed)
    arm = cell_arm(cell)
    last = "no draw fitted"
    for attempt in range(ATTEMPTS):
        drawn = _draw_boxes(n_boxes, cell, rng)
        if drawn is None:
            last = "the outer ring would lie beyond the speed margin"
            continue
        targets, yaws, centre = drawn
        cam = _camera(cell, targets, yaws, centre, rng)
        if cam is None:
            last = "the overhead camera would have to stand beyond the tracking depth"
            continue
        layout = Layout(targets, yaws, *cam, attempt=attempt)
        candidate = apply_layout(cell, layout)
        rep = validate_cell(candidate, simulated=True, arm=arm)
        strict = [k for k, r in enumerate(rep.boxes) if "overhead" in r and (
            r["overhead"]["pixel_margin"] < PIXEL_MARGIN or r["overhead"].get("floor_visible", 0) < FLOOR_VISIBLE)]
        if rep.ok and not strict:
            return layout, rep
        last = rep.errors[0] if rep.errors else f"boxes {strict} below the generator's view margins"
    raise ValueError(f"no valid layout of {n_boxes} boxes in {ATTEMPTS} draws from seed {seed} (last: {last})")


def apply_layout(cell: Cell, layout: Layout) -> Cell:
    """``cell`` with the layout's boxes and overhead camera (a ``Cell`` in memory, for validation)."""
    from dataclasses import replace

    cams = dict(cell.cameras)
    cams["overhead"] = replace(cams["overhead"], position=layout.camera_position, look_at=layout.camera_look_at,
                               up=layout.camera_up)
    return replace(cell, boxes=Boxes(cell.boxes.size, cell.boxes.wall, layout.targets, layout.yaw), cameras=cams)


def _array(rows: np.ndarray) -> str:
    return "[\n" + "".join(f"  [{r[0]:.4f}, {r[1]:.4f}, {r[2]:.4f}],\n" for r in rows) + "]"


def _vector(v) -> str:
    return "[" + ", ".join(f"{x:.4f}" for x in v) + "]"


def _replace_once(text: str, pattern: str, new: str, what: str) -> str:
    out, n = re.subn(pattern, lambda _m: new, text, count=1, flags=re.MULTILINE | re.DOTALL)
    if n != 1:
        raise ValueError(f"{DEFAULT_CELL}: cannot find {what} to replace")
    return out


def cell_text(layout: Layout, seed: int, rep: CellReport, base: str | Path = DEFAULT_CELL) -> str:
    """The TOML text of the generated cell: ``base`` with the name, the boxes and the overhead camera's pose
    replaced, under a header saying how it was made."""
    base = Path(base)
    text = base.read_text()
    body = text[text.index("\nname = ") + 1:]
    n = len(layout.targets)
    name = f"generated-s{seed}-n{n}"
    body = _replace_once(body, r'^name = "[^"]*"', f'name = "{name}"', "the name")
    body = _replace_once(body, r"^targets = \[.*?^\]", "targets = " + _array(layout.targets), "boxes.targets")
    body = _replace_once(body, r"^yaw = \[[^\]]*\]", "yaw = " + _vector(layout.yaw), "boxes.yaw")
    head, sep, tail = body.partition("[cameras.overhead]")
    if not sep:
        raise ValueError(f"{base}: no [cameras.overhead] to replace")
    for key, value in (("position", layout.camera_position), ("look_at", layout.camera_look_at),
                       ("up", layout.camera_up)):
        tail = _replace_once(tail, rf"^{key} = \[[^\]]*\]", f"{key} = {_vector(value)}", f"cameras.overhead.{key}")
    dist = [r["distance"] for r in rep.boxes]
    margins = [r["speed_margin"] for r in rep.boxes]
    px = [r["overhead"]["pixel_margin"] for r in rep.boxes]
    header = (f"# A generated cell (`tossingbot make-cell --seed {seed} --boxes {n}`): {base.name} with its boxes and\n"
              f"# its overhead camera's pose drawn at random (tossingbot/cell/generate.py); everything else is\n"
              f"# {base.name}'s. Units: metres, radians, seconds. Frame: the robot base frame.\n"
              f"#\n"
              f"# {n} box{'es' if n > 1 else ''}, {min(dist):.3f} to {max(dist):.3f} m from the base axis; speed "
              f"margin {min(margins):.1%} (farthest) to {max(margins):.1%};\n"
              f"# the overhead camera {layout.camera_position[2] - layout.camera_look_at[2]:.2f} m above the table, "
              f"looking straight down; every opening at least {min(px):.0f} px inside its image.\n"
              f"# `tossingbot check-cell` on this file prints every figure.\n\n")
    return header + head + sep + tail


def make_cell(seed: int, n_boxes: int | None = None, out: str | Path | None = None,
              base: str | Path = DEFAULT_CELL) -> tuple[Cell, CellReport, str]:
    """A random valid cell: ``n_boxes`` boxes (None: drawn from 1..``MAX_BOXES`` by the seed). Writes it to ``out``
    when given and returns (the cell loaded back from its text, its validation report, the text)."""
    import tempfile

    base = Path(base)
    cell = load_cell(base)
    if n_boxes is None:
        n_boxes = int(np.random.default_rng([seed, 1]).integers(1, MAX_BOXES + 1))
    layout, rep = draw_layout(cell, n_boxes, seed)
    text = cell_text(layout, seed, rep, base)
    path = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="tossingbot-cell-")) / f"cell-s{seed}.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    written = load_cell(path)  # what the file says is what is validated
    rep = validate_cell(written, simulated=True)
    if not rep.ok:
        path.unlink()
        raise ValueError(f"the generated cell (seed {seed}) does not validate once written: {rep.errors}")
    return written, rep, text
