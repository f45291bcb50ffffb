"""Fig. 9-10 grasp histograms: grasp positions in the object's frame, from the simulator, and their plot."""

import json

import numpy as np
import pytest

from drivers.pybullet.objects import SHAPES
from tossingbot.analysis.grasp_histograms import grasps_by_object, plot_grasp_histograms
from tossingbot.cli import main


def test_a_point_is_expressed_in_the_objects_own_frame():
    from tossingbot.cell.sim_spec import build_sim_cell

    sim = build_sim_cell(seed=0)
    try:
        body = sim.place_object("hammer", (0.1, -0.5), yaw=np.deg2rad(40.0))
        pos, _ = sim.object_pose(body)
        R = sim.object_rotation(body)
        np.testing.assert_allclose(sim.point_in_object(body, pos), SHAPES["hammer"].center_of_mass, atol=1e-9)
        head = np.array(SHAPES["hammer"].parts[1].offset)  # the head's centre, in the hammer's frame
        in_base = pos + R @ (head - SHAPES["hammer"].center_of_mass)
        np.testing.assert_allclose(sim.point_in_object(body, in_base), head, atol=1e-9)
    finally:
        sim.close()


def records(rng):
    out = []
    for k in range(60):
        name = ("hammer", "ball")[k % 2]
        g = [rng.normal(0.1 if name == "hammer" else 0.0, 0.01), rng.normal(0, 0.005), 0.0]
        out.append({"step": k, "grasp": {"explored": False}, "grasp_success": k % 5 != 0, "throw_success": k % 3 == 0,
                    "truth": {"object": name, "grasp_in_object": g, "box": None, "rest_point": None}})
    out.append({"step": 60, "grasp": {"explored": False}, "grasp_success": False, "throw_success": False,
                "truth": None})
    return out


def test_histograms_count_grasps_per_object_and_outcome(tmp_path, rng):
    recs = records(rng)
    data = grasps_by_object(recs)
    assert set(data) == {"ball", "hammer"}
    n_hammer = sum(1 for r in recs[:60] if r["truth"]["object"] == "hammer" and r["grasp_success"])
    assert len(data["hammer"]) == n_hammer
    counts = plot_grasp_histograms(recs, tmp_path / "h.png")
    c = counts["hammer"]
    assert c["successful grasps"] == n_hammer == c["grasps -> successful throws"] + c["grasps -> failed throws"]
    assert (tmp_path / "h.png").stat().st_size > 10_000


def test_the_cli_writes_the_plot_and_counts_and_refuses_a_log_without_grasp_positions(tmp_path, rng, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "steps.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records(rng)))
    out, counts = str(tmp_path / "h.png"), str(tmp_path / "c.json")
    assert main(["grasp-histograms", str(run), "--out", out, "--json", counts]) == 0
    assert set(json.loads(open(counts).read())) == {"ball", "hammer"}
    old = [{"step": 0, "grasp_success": True, "truth": {"object": "ball", "box": None, "rest_point": None}}]
    with pytest.raises(ValueError, match="grasp_in_object"):
        plot_grasp_histograms(old, tmp_path / "x.png")
