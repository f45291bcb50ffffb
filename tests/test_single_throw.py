"""The physics-only throw in the simulator, end to end (the few purposeful slow tests)."""

import numpy as np
import pytest

from tossingbot.bench.grasps import grasp_trial
from tossingbot.bench.single_throw import run_single_throw


def test_ball_lands_in_the_commanded_box_for_at_least_11_of_12_boxes(cell):
    results = [run_single_throw(cell, "ball", k, seed=0) for k in range(12)]
    assert sum(r.success for r in results) >= 11
    for r in results:
        assert r.grasped and r.protective_stop is None
        assert r.release_position_error < 5e-3  # measured TCP release within 5 mm
        assert r.release_velocity_error < 0.03  # and 3 % of the commanded velocity
        assert abs(r.object_release_delay) <= 0.015  # it leaves the fingers within 15 ms of the release tick


@pytest.mark.parametrize("obj", ["ball", "cube", "rod", "hammer"])
def test_centre_of_mass_grasps_hold_through_the_lift(cell, obj):
    held = [grasp_trial(cell, obj, seed)["held"] for seed in range(5)]
    assert all(held)  # bench grasps runs 20 seeds per object; see docs/BENCHMARKS.md


def test_the_loops_grasp_height_holds_a_hammers_handle_and_a_flat_disc(cell):
    """At the loop's grasp height (2 cm below the surface) the fingertips' floor clearance decides whether a 1.2 cm
    disc is held: at the default 1.2 cm they stop on its top, at 0.6 cm (``--min-grasp-height 0.006``) they reach
    its sides. A hammer grasped 6 cm along its 2 cm handle is held at both: at 1.2 cm the pads press the handle
    just above its axis, and their torsional friction keeps the heavy head from turning it out of the fingers
    (before 2026-12-24, without it, the default held such a grasp 2 times in 10)."""
    from tossingbot.loop.config import LoopConfig

    old, new = LoopConfig().min_grasp_height, 0.006
    for obj, offset, held_at_old in (("hammer", -0.06, True), ("disc", 0.0, False)):
        at_old = [grasp_trial(cell, obj, seed, offset=offset, min_grasp_height=old) for seed in range(3)]
        at_new = [grasp_trial(cell, obj, seed, offset=offset, min_grasp_height=new) for seed in range(3)]
        assert (sum(r["held"] for r in at_old) == 3) if held_at_old else (sum(r["held"] for r in at_old) <= 1), obj
        assert all(r["held"] and not r["protective_stop"] for r in at_new), obj


def test_a_hammer_held_off_its_centre_of_mass_stays_put_in_the_fingers(cell, tmp_path):
    """The finger pads' torsional friction (``GripperSpec.spinning_friction``) keeps a hammer held 4 cm from its
    centre of mass from swinging in the fingers through the throw; without it (what runs before 2026-12-24 had:
    the cell file's ``[sim] finger_spinning_friction = 0``) it turns by tens of degrees before the release."""
    from tossingbot.cell.config import load_cell

    firm = run_single_throw(cell, "hammer", 3, seed=0, offset=-0.04)
    assert firm.grasped and not firm.lost_before_open and firm.in_hand_turn < 15.0
    text = cell.path.read_text()
    assert "\n[sim]\n" in text
    bare = tmp_path / "bare_pads.toml"
    bare.write_text(text.replace("\n[sim]\n", "\n[sim]\nfinger_spinning_friction = 0.0\n"))
    loose = run_single_throw(load_cell(bare), "hammer", 3, seed=0, offset=-0.04)
    assert loose.grasped and loose.in_hand_turn > 45.0
    with pytest.raises(ValueError, match="offset"):
        run_single_throw(cell, "hammer", 3, offset=float("nan"))


def test_single_throw_is_deterministic(cell):
    a = run_single_throw(cell, "hammer", 7, seed=4)
    b = run_single_throw(cell, "hammer", 7, seed=4)
    assert a.to_dict() == b.to_dict()
    assert np.isfinite(a.landing_error)


def test_a_residual_lands_a_hammer_held_at_its_handle_end_which_physics_alone_throws_short(cell):
    """Held 8 cm along its handle, a hammer flies short of where the ballistic release aims it (the centre of mass
    leaves the fingers slower than the TCP); 0.3 m/s added to the horizontal release speed, as a learned residual
    would, lands it in the box. What a residual must learn per grasp, scripted."""
    short = run_single_throw(cell, "hammer", 1, seed=0, offset=-0.08)
    fixed = run_single_throw(cell, "hammer", 1, seed=0, offset=-0.08, residual=0.3)
    assert short.grasped and fixed.grasped and not short.success and fixed.success
    assert fixed.release_speed_xy == pytest.approx(short.release_speed_xy + 0.3)
    target = np.linalg.norm(short.target[:2])
    assert np.linalg.norm(short.landing_point[:2]) < target - 0.10  # > 10 cm short
    assert fixed.landing_error < short.landing_error / 2
    with pytest.raises(ValueError, match=r"residual: -5.0 m/s must be a finite number above -1\.\d+ m/s"):
        run_single_throw(cell, "hammer", 1, residual=-5.0)  # refused before the simulator starts
