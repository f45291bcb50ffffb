"""``--finger-landing clear``: grasps whose open finger pads would come down on an object are not executable."""

import numpy as np
import pytest

from planning.tool import RG2
from tossingbot.cell.arm import cell_arm
from tossingbot.cell.config import load_cell
from tossingbot.loop.config import LoopConfig
from tossingbot.loop.grasp_space import GraspSpace, finger_pads_clear, grasp_height, pad_offsets
from tossingbot.perception.heightmap import HeightmapSpec

RES = 0.005  # m per heightmap cell, as configs/sim.toml


def bar_heightmap(shape=(140, 180), row=70, cols=(60, 84), height=0.02) -> np.ndarray:
    """A 12 cm x 1 cm bar, ``height`` m high, along the heightmap's columns (base x), on an empty floor."""
    h = np.zeros(shape)
    h[row:row + 2, cols[0]:cols[1]] = height
    return h


def test_the_pads_lie_half_the_opening_out_along_the_closing_axis_mirrored():
    first, second = pad_offsets(0.0, RES, RG2)  # closing along base x: along the columns
    cols = sorted({j for _, j in first})
    rows = sorted({i for i, _ in first})
    # 5.5-6.3 cm out (11-12.6 cells), 2.2 cm deep across (+-2.2 cells)
    assert cols[0] == 11 and cols[-1] == 13 and rows == [-2, -1, 0, 1, 2]
    assert sorted(second) == sorted((-i, -j) for i, j in first)
    turned, _ = pad_offsets(np.pi / 2, RES, RG2)  # closing along base y: along the rows
    assert sorted({i for i, _ in turned})[0] == 11 and sorted({j for _, j in turned}) == [-2, -1, 0, 1, 2]


def test_a_grasp_across_a_bar_is_clear_and_one_along_it_is_not():
    h = bar_heightmap()
    z = grasp_height(h, 0.02, 0.012)
    clear = finger_pads_clear(h, z, np.array([0.0, np.pi / 2]), RES, RG2, tolerance=0.005)
    assert clear[1, 70, 72]  # across the bar at its middle: both pads on the floor
    assert not clear[0, 70, 72]  # along it: both pads on the bar, 0.8 cm above the 1.2 cm fingertips
    assert clear[0, 70, 40]  # along it, 16 cm beyond its end: the near pad 5 cm short of it
    assert not clear[0, 70, 48]  # 6 cm short of its end: the near pad on its end
    assert clear[0, 100, 72]  # beside it, 15 cm away
    # within the tolerance a pad may touch: a 2 cm bar under a pad with 1 cm of it allowed
    assert finger_pads_clear(h, z, np.array([0.0]), RES, RG2, tolerance=0.01)[0, 70, 72]


def test_the_loop_offers_only_grasps_whose_pads_land_clear_with_finger_landing_clear():
    cell = load_cell()
    spec = HeightmapSpec.from_workspace(cell.workspace)
    thetas = np.arange(8) * np.pi / 8
    h = bar_heightmap(shape=cell.workspace.shape)
    space = {rule: GraspSpace(cell, cell_arm(cell), spec, LoopConfig(finger_landing=rule), thetas)
             for rule in ("any", "clear")}
    anyway, clear = space["any"].feasible(h), space["clear"].feasible(h)
    assert (clear <= anyway).all() and clear.sum() < anyway.sum()  # only ever fewer
    assert anyway[0, 70, 72] and not clear[0, 70, 72] and clear[4, 70, 72]  # along the bar out, across it in
    np.testing.assert_array_equal(space["clear"].feasible(np.zeros_like(h)), space["any"].feasible(np.zeros_like(h)))


def test_a_bad_finger_landing_setting_is_refused_by_name():
    with pytest.raises(ValueError, match=r"finger_landing must be one of \('any', 'clear'\), got 'none'"):
        LoopConfig(finger_landing="none")
    with pytest.raises(ValueError, match=r"finger_landing_tolerance must be a height in \[0, 0.05\] m, got nan"):
        LoopConfig(finger_landing_tolerance=float("nan"))
