"""Nearest-neighbour rotations of heightmaps onto a padded square canvas, and back.

The network sees the heightmap once per gripper orientation (Sec. III-B: 16 orientations, multiples of
22.5 deg, nearest-neighbour sampling, 0-padding; new models use the 8 of them below 180 deg, since theta and
theta + 180 deg are one grasp of the symmetric gripper: ``rotation_angle``, ``symmetric_partner``). These
functions do the resampling with integer index maps (a gather), so the same maps serve the batched and the
per-rotation paths, on any device, and the result is bit-identical between them.

Padding: the canvas outside the heightmap reads ``pad`` (``rotate_to_canvas``): zero by default (the value
after normalisation, what models saved before 2026-12-18 were trained with), or per channel the normalised
value of empty floor (colour 0, height 0), ``tossingbot.learning.model.ModelConfig.pad_values``.

Conventions (heightmap frame)
-----------------------------
A heightmap is an array ``(..., H, W)``: row ``i`` runs along +y and column ``j`` along +x of the
robot base frame (``x = x0 + (j + 0.5) * res``, ``y = y0 + (i + 0.5) * res``). An angle ``theta`` in
the x-y plane is measured from +x towards +y (counter-clockwise seen from above, right-handed about
+z). In array terms the unit direction ``(cos theta, sin theta)`` is ``(d_col, d_row)``.

Rotation ``theta`` maps the heightmap ``I`` to the canvas ``J`` by ``J(u') = I(R(theta) u')``, where
``u = (col, row)`` is measured from the image centre and ``R`` is the usual 2-D rotation matrix:
the canvas shows the scene rotated by ``-theta``. A feature the network finds at canvas pixel ``u'``
along the canvas's +col axis therefore lies at heightmap pixel ``u = R(theta) u'`` along
``(cos theta, sin theta)``. Back-rotation samples ``Y`` (the network output on the canvas) at
``R(-theta) u`` for every heightmap pixel ``u``: output pixel ``(i, j)`` of rotation ``theta`` is the
prediction made where heightmap pixel ``(i, j)`` appeared on the canvas.

Both directions round to the nearest pixel, so for angles that are not multiples of 90 deg the round
trip moves a pixel by at most one pixel in each axis (nearest-neighbour rotation is not invertible);
for multiples of 90 deg it is exact (tested).

Canvas size
-----------
The canvas is the smallest square, side a multiple of ``multiple`` (4, so two stride-2 poolings and
two 2x upsamplings return to the same size), whose side ``N`` satisfies ``N / 2 > r_max``, the
distance from the image centre to the farthest pixel centre: no rotation about the centre crops any
heightmap pixel, and every back-rotation sample falls on the canvas. For 140 x 180: r_max = 113.3 px,
so N = 228 (2.06 x the pixels of the heightmap).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch


def canvas_size(height: int, width: int, multiple: int = 4) -> int:
    """Side (px) of the square canvas on which a (height, width) map rotates about its centre uncropped."""
    r_max = math.hypot((height - 1) / 2.0, (width - 1) / 2.0)
    n = max(height, width, math.floor(2.0 * r_max) + 1)
    return int(math.ceil(n / multiple) * multiple)


FULL_TURN = 2.0 * math.pi  # rad: the span of the paper's 16 rotations (multiples of 22.5 deg over 360 deg)
HALF_TURN = math.pi  # rad: the span that covers every grasp of a symmetric parallel-jaw gripper once


def rotation_angle(index: int, num_rotations: int = 16, span: float = FULL_TURN) -> float:
    """Angle (rad) of rotation ``index`` among ``num_rotations`` equally spaced over ``span`` (rad):
    ``index * span / n``. The paper's 16 over 2 pi are multiples of 22.5 deg; 8 over pi are the same angles
    modulo pi (the same grasps for a symmetric gripper, ``symmetric_partner``)."""
    return span * (index % num_rotations) / num_rotations


def symmetric_partner(index: int, num_rotations: int, span: float = FULL_TURN) -> int | None:
    """The rotation whose angle is ``index``'s + pi (mod 2 pi), or None if the set has none.

    A parallel-jaw gripper is symmetric, and ``planning.grasp.plan_grasp`` executes theta or theta + pi,
    whichever is nearer its IK seed: the two rotations are one physical grasp (same joints, same throw;
    ``tests/test_grasp_symmetry.py``). 16 rotations over 2 pi pair r with r + 8; 8 over pi have no pairs."""
    n = int(num_rotations)
    if n < 1:
        raise ValueError(f"num_rotations must be >= 1, got {num_rotations!r}")
    step = span / n
    k = math.pi / step  # rotations between an angle and its half-turn partner
    if abs(span - FULL_TURN) > 1e-9 or abs(k - round(k)) > 1e-9:
        return None
    return (int(index) + int(round(k))) % n


def _cos_sin(theta: float) -> tuple[float, float]:
    """cos and sin with exact zeros/ones at multiples of 90 deg (so those rotations are exact permutations)."""
    c, s = math.cos(theta), math.sin(theta)
    c, s = (round(c) if abs(c - round(c)) < 1e-12 else c), (round(s) if abs(s - round(s)) < 1e-12 else s)
    return float(c), float(s)


def _sample_index(out_hw: tuple[int, int], in_hw: tuple[int, int], theta: float) -> np.ndarray:
    """Flat source index into an ``in_hw`` map for every pixel of an ``out_hw`` map (both about their centre).

    Output pixel ``u`` (``(col, row)`` from the output centre) takes the input pixel nearest to
    ``R(theta) u`` (from the input centre). Returns int64 ``(out_h * out_w,)``; ``in_h * in_w`` marks
    samples that fall outside the input (they read the padding).
    """
    (oh, ow), (ih, iw) = out_hw, in_hw
    c, s = _cos_sin(theta)
    rows, cols = np.meshgrid(np.arange(oh, dtype=np.float64), np.arange(ow, dtype=np.float64), indexing="ij")
    u = cols - (ow - 1) / 2.0
    v = rows - (oh - 1) / 2.0
    src_col = np.floor(c * u - s * v + (iw - 1) / 2.0 + 0.5).astype(np.int64)
    src_row = np.floor(s * u + c * v + (ih - 1) / 2.0 + 0.5).astype(np.int64)
    inside = (src_row >= 0) & (src_row < ih) & (src_col >= 0) & (src_col < iw)
    flat = np.where(inside, src_row * iw + src_col, ih * iw)
    return flat.reshape(-1)


@dataclass(frozen=True)
class RotationGrid:
    """Index maps for a set of rotations of an (H, W) map onto an N x N canvas and back.

    ``to_canvas``: int64 ``(R, N*N)``, flat heightmap index per canvas pixel (``H*W`` = the padding).
    ``from_canvas``: int64 ``(R, H*W)``, flat canvas index per heightmap pixel (always on the canvas).
    """

    height: int
    width: int
    size: int
    angles: tuple[float, ...]
    to_canvas: torch.Tensor
    from_canvas: torch.Tensor

    @staticmethod
    def build(height: int, width: int, angles: Sequence[float], device: torch.device | str = "cpu",
              multiple: int = 4) -> RotationGrid:
        """Index maps for ``angles`` (rad, heightmap-frame convention of the module docstring)."""
        n = canvas_size(height, width, multiple)
        fwd = np.stack([_sample_index((n, n), (height, width), a) for a in angles])
        bwd = np.stack([_sample_index((height, width), (n, n), -a) for a in angles])
        if (bwd >= n * n).any():
            raise AssertionError("canvas too small: a back-rotation sample fell off the canvas")
        dev = torch.device(device)
        return RotationGrid(height, width, n, tuple(float(a) for a in angles),
                            torch.from_numpy(fwd).to(dev), torch.from_numpy(bwd).to(dev))


def rotate_to_canvas(x: torch.Tensor, grid: RotationGrid, pad: torch.Tensor | None = None) -> torch.Tensor:
    """Rotate maps onto the padded canvas, one copy per rotation of ``grid``.

    ``x``: ``(B, C, H, W)``. ``pad``: ``(C,)`` value per channel of the canvas outside the map (None: 0).
    Returns ``(B, R, C, N, N)``; differentiable in ``x``.
    """
    b, ch, h, w = x.shape
    if (h, w) != (grid.height, grid.width):
        raise ValueError(f"map is {h} x {w}, the rotation grid was built for {grid.height} x {grid.width}")
    if pad is None:
        fill = x.new_zeros(b, ch, 1)
    else:
        if pad.shape != (ch,):
            raise ValueError(f"pad must hold one value per channel ({ch}), got shape {tuple(pad.shape)}")
        fill = pad.to(dtype=x.dtype, device=x.device).view(1, ch, 1).expand(b, ch, 1)
    flat = torch.cat([x.reshape(b, ch, h * w), fill], dim=2)
    out = flat[:, :, grid.to_canvas]  # (B, C, R, N*N)
    n = grid.size
    return out.permute(0, 2, 1, 3).reshape(b, len(grid.angles), ch, n, n)


def rotate_from_canvas(y: torch.Tensor, grid: RotationGrid) -> torch.Tensor:
    """Rotate canvas maps back to the heightmap frame and crop: ``(B, R, C, N, N)`` -> ``(B, R, C, H, W)``."""
    b, r, ch, n, n2 = y.shape
    if (n, n2) != (grid.size, grid.size) or r != len(grid.angles):
        raise ValueError(f"expected (B, {len(grid.angles)}, C, {grid.size}, {grid.size}), got {tuple(y.shape)}")
    idx = grid.from_canvas.view(1, r, 1, -1).expand(b, r, ch, -1)
    out = torch.gather(y.reshape(b, r, ch, n * n), 3, idx)
    return out.reshape(b, r, ch, grid.height, grid.width)
