"""refit: a run's checkpoint trained on a copy of its own replay, its residual measured by grasp distance."""

import json
from dataclasses import asdict

import numpy as np
import pytest

from drivers.pybullet.objects import SHAPES
from tossingbot.analysis.refit import format_refit, refit
from tossingbot.learning.checkpoint_file import save_checkpoint
from tossingbot.learning.learner import Learner, TrainerConfig
from tossingbot.learning.model import build_model
from tossingbot.learning.replay import ReplayBuffer, Sample
from tossingbot.loop.settings import RunSettings, save_settings


def _run_dir(root, n=8):
    """A hammer run of ``n`` greedy throws, alternately grasped at the centre of mass (label 0 m/s) and 8 cm along
    the handle (label +0.6 m/s), each on its own random scene."""
    save_settings(RunSettings(objects=["hammers"], width=0.0625, lr=1e-3), root)
    model = build_model("cpu", width=0.0625, seed=0)
    save_checkpoint(root / "checkpoint.pt", {**Learner(model, lambda c, h: c, TrainerConfig()).state_dict(),
                                             "model_config": asdict(model.config)})
    replay, rng, com = ReplayBuffer(root / "replay"), np.random.default_rng(0), SHAPES["hammer"].center_of_mass
    lines = []
    for k in range(n):
        far = k % 2 == 1
        color = rng.integers(0, 255, (36, 44, 3), dtype=np.uint8)
        height = rng.random((36, 44)).astype(np.float32) * 0.05
        replay.add(Sample(color, height, 3, 10, 20, 1.5, 1, 0.6 if far else 0.0, meta={"step": k}, throw_condition=1.5))
        grasp_at = (np.asarray(com) + np.array([0.08 if far else 0.0, 0.0, 0.0])).tolist()
        lines.append({"step": k, "grasp": {"explored": False}, "grasp_success": True, "throw": {"explored": False},
                      "throw_success": True, "truth": {"object": "hammer", "grasp_in_object": grasp_at}})
    (root / "steps.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    return root


def test_more_updates_fit_the_far_grasps_label_and_leave_the_run_untouched(tmp_path):
    run = _run_dir(tmp_path)
    priorities = (run / "replay" / "priorities.jsonl")
    r = refit(run, updates=60, every=30)
    assert r["throws"] == 8 and [p["updates"] for p in r["points"]] == [0, 30, 60]
    start, end = r["points"][0], r["points"][-1]
    near, far = start["bins"][0], start["bins"][2]
    assert (near["n"], far["n"], near["label_mean"], far["label_mean"]) == (4, 4, 0.0, pytest.approx(0.6))
    assert start["far_minus_near"] == 0.0  # a fresh throwing head outputs 0 everywhere
    assert end["far_minus_near"] > 0.2  # trained on, the head tells the far grasps from the near ones
    assert not priorities.exists()  # the priorities it appended went to the copy
    assert "stored labels" in format_refit("run", r)
    assert refit(run, updates=1, every=1, grasps_from=6)["throws"] == 2


def test_bad_arguments_and_a_run_without_throws_are_named(tmp_path):
    run = _run_dir(tmp_path, n=2)
    with pytest.raises(ValueError, match="updates = -1 must be an integer >= 0"):
        refit(run, updates=-1, every=1)
    with pytest.raises(ValueError, match="no greedy throw from step 5 on"):
        refit(run, updates=1, every=1, grasps_from=5)
    with pytest.raises(ValueError, match=r"holds no replay/ and checkpoint\.pt"):
        refit(tmp_path / "nowhere", updates=1, every=1)


def test_the_command_prints_the_table_and_writes_json(tmp_path, capsys):
    from tossingbot.cli import main

    (tmp_path / "run").mkdir()
    run = _run_dir(tmp_path / "run", n=4)
    out = tmp_path / "refit.json"
    assert main(["refit", str(run), "--updates", "2", "--every", "1", "--json", str(out)]) == 0
    assert "4 greedy throws from step 0 on" in capsys.readouterr().out
    assert [p["updates"] for p in json.loads(out.read_text())[str(run)]["points"]] == [0, 1, 2]
    assert main(["refit", str(tmp_path / "nowhere")]) == 2
