"""``--failed-grasps``: which failed grasps the loop may choose again, "scene" (once the scene changes anywhere)
or "local" (once the heightmap around the failed grasp changes)."""

import numpy as np
import pytest

from tossingbot.cell.arm import cell_arm
from tossingbot.cell.config import load_cell
from tossingbot.loop.config import LoopConfig
from tossingbot.loop.grasp_space import GraspSpace
from tossingbot.perception.heightmap import HeightmapSpec

THETAS = np.arange(16) * np.pi / 8


def spaces(paired: bool = False) -> dict[str, GraspSpace]:
    cell = load_cell()
    spec = HeightmapSpec.from_workspace(cell.workspace)
    arm = cell_arm(cell)
    return {rule: GraspSpace(cell, arm, spec, LoopConfig(failed_grasps=rule), THETAS, paired_rotations=paired)
            for rule in ("scene", "local")}


def two_objects(shape) -> np.ndarray:
    """Two 4 x 4 cm blocks 2 cm high, 40 cm apart, on an empty floor."""
    h = np.zeros(shape)
    h[60:68, 40:48] = 0.02
    h[60:68, 120:128] = 0.02
    return h


def test_a_pick_elsewhere_frees_a_failed_grasp_with_scene_and_not_with_local():
    space = spaces()
    h = two_objects(space["scene"].cell.workspace.shape)
    picked = h.copy()
    picked[60:68, 120:128] = 0.0  # the other block picked: 64 pixels moved, 40 cm from the failed grasp
    for rule, s in space.items():
        s.note_failure(3, 64, 44, h)
        assert not s.untried(h)[3, 64, 44], rule  # ruled out on the scene it failed on
    assert space["scene"].untried(picked).all()  # "scene": the scene changed, everything may be tried again
    m = space["local"].untried(picked)
    # "local": its surroundings did not change, so it stays ruled out, within retry_radius, at that angle only
    assert not m[3, 62:67, 42:47].any() and m[3, 61, 44] and m[2, 64, 44] and m[4, 64, 44]
    assert space["local"].failed_here == [(3, 64, 44)]


def test_a_local_failure_is_freed_once_its_object_moves():
    s = spaces()["local"]
    h = two_objects(s.cell.workspace.shape)
    s.note_failure(3, 64, 44, h)
    nudged = h.copy()
    nudged[60:68, 40:48] = 0.0
    nudged[60:68, 44:52] = 0.02  # the block pushed 2 cm: 32 pixels changed within the fingers' reach
    assert s.untried(nudged).all() and s.failed_here == []
    s.note_failure(3, 64, 44, h)
    few, j0 = h.copy(), 44 - s.patch_radius  # the patch's first column
    few[64, j0:j0 + s.cfg.local_change_pixels] = 0.05  # no more than local_change_pixels moved: still ruled out
    few[64, j0 - 5:j0] = 0.05  # and more outside the patch
    assert not s.untried(few)[3, 64, 44]
    few[65, j0] = 0.05  # one more inside: freed
    assert s.untried(few)[3, 64, 44]


def test_the_patch_is_the_open_fingers_reach_and_clips_at_the_heightmap_edge():
    s = spaces()["local"]
    g = s.gripper
    assert s.patch_radius == int(np.ceil((g.max_opening / 2 + g.finger_thickness) / s.spec.resolution))
    h = np.zeros(s.cell.workspace.shape)
    s.note_failure(0, 0, 0, h)  # a corner: the patch is the part of the square inside the heightmap
    assert s._failed_patches[0].shape == (s.patch_radius + 1, s.patch_radius + 1)
    far = h.copy()
    far[s.patch_radius + 1:, :] = 0.05  # everything beyond the patch moved
    assert not s.untried(far)[0, 0, 0]


def test_a_local_failure_rules_out_both_halves_of_a_paired_grasp():
    s = spaces(paired=True)["local"]
    h = two_objects(s.cell.workspace.shape)
    s.note_failure(3, 64, 44, h)
    m = s.untried(h)
    assert not m[3, 64, 44] and not m[11, 64, 44] and m[4, 64, 44]


def test_a_bad_failed_grasps_setting_is_refused_by_name():
    with pytest.raises(ValueError, match=r"failed_grasps must be one of \('scene', 'local'\), got 'always'"):
        LoopConfig(failed_grasps="always")
    with pytest.raises(ValueError, match=r"local_change_pixels must be an integer >= 0 \(pixels\), got -1"):
        LoopConfig(local_change_pixels=-1)


def test_the_run_setting_reaches_the_loop_and_a_bad_one_is_refused():
    from tossingbot.loop.run import loop_config
    from tossingbot.loop.settings import RunSettings

    assert loop_config(RunSettings(failed_grasps="local")).failed_grasps == "local"
    assert loop_config(RunSettings()).failed_grasps == "scene"
    with pytest.raises(ValueError, match="failed_grasps must be one of"):
        RunSettings(failed_grasps="never")
