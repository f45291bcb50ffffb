"""The main job end to end, small: a few steps of `tossingbot run`, and resume after kill -9."""

import argparse
import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from tossingbot.cli import main
from tossingbot.learning.checkpoint_file import load_checkpoint
from tossingbot.learning.replay import ReplayBuffer

FAST = ["--width", "0.0625", "--threads", "1", "--from-scratch"]


def log_lines(out):
    p = out / "steps.jsonl"
    return [json.loads(x) for x in p.read_text().splitlines() if x.strip()] if p.exists() else []


def test_run_logs_steps_checkpoints_and_plots(tmp_path):
    out = tmp_path / "run"
    summary = tmp_path / "s.json"
    assert main(["run", "--steps", "2", "--out", str(out), "--seed", "1", *FAST, "--json", str(summary),
                 "--snapshot-every", "1"]) == 0
    lines = log_lines(out)
    assert [r["step"] for r in lines] == [0, 1]
    # a snapshot of the weights at every step, each the checkpoint of its step exported (for average-weights)
    assert sorted(p.name for p in (out / "snapshots").iterdir()) == ["weights_0000001.pt", "weights_0000002.pt"]
    snap = load_checkpoint(out / "snapshots" / "weights_0000002.pt")
    assert snap["run_steps"] == 2 and "optimizer" not in snap
    for k, v in load_checkpoint(out / "checkpoint.pt")["model"].items():
        assert torch.equal(v, snap["model"][k]), k
    for r in lines:
        keys = {"grasp", "grasp_success", "throw", "landing", "throw_success", "truth", "robot_time", "learner"}
        assert keys <= set(r)
        assert "object" in r["grasp"]  # the simulator's truth of what the grasp went for (a name or None)
        assert r["robot_time"]["total"] > 0 and r["robot_time"]["perception_wall"] > 0
        assert "train_steps" in r["learner"]
    assert (out / "checkpoint.pt").exists() and (out / "plots" / "success.png").exists()
    assert (out / "plots" / "grasp_latest.png").exists()
    assert len(ReplayBuffer(out / "replay")) == 2
    assert json.loads(summary.read_text())["steps"] == 2


@pytest.mark.parametrize("learner", ["process", "thread"])
def test_resume_after_kill_minus_9_keeps_the_replay(tmp_path, learner):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "tossingbot.cli", "run", "--steps", "20", "--out", str(out), "--checkpoint-every",
           "1", "--learner", learner, *FAST]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        t_end = time.monotonic() + 240
        while len(log_lines(out)) < 2 and time.monotonic() < t_end and proc.poll() is None:
            time.sleep(0.2)
        assert len(log_lines(out)) >= 2, "the run did not log two steps in time"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    stored = len(ReplayBuffer(out / "replay"))
    assert stored >= 2
    # a step without a driver fault stores its sample, acknowledged (so on disk) before its log line is written
    assert stored >= sum(r["error"] is None for r in log_lines(out))
    assert main(["run", "--resume", str(out), "--steps", "1"]) == 0
    lines = log_lines(out)
    steps = [r["step"] for r in lines]
    assert steps == list(range(len(steps)))  # no gaps, no duplicates after the resume
    assert len(ReplayBuffer(out / "replay")) == stored + 1  # nothing stored before the kill was lost


def test_run_records_a_video_of_the_cell(tmp_path):
    import cv2

    video = tmp_path / "run.mp4"
    args = ["run", "--steps", "1", "--out", str(tmp_path / "run"), "--seed", "2", *FAST, "--video", str(video)]
    assert main(args) == 0
    cap = cv2.VideoCapture(str(video))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    ok, frame = cap.read()
    cap.release()
    robot_s = log_lines(tmp_path / "run")[0]["robot_time"]["total"]
    assert ok and frame.shape == (360, 480, 3) and frame.std() > 10  # a rendered scene, not a blank image
    assert abs(n / 15.0 - robot_s) < 3.0  # 15 frames per simulated second, bin fill and step included


def test_video_needs_an_mp4_path_and_the_simulator(tmp_path):
    import pytest

    from tossingbot.analysis.video import VideoConfig
    from tossingbot.loop.run import run
    from tossingbot.loop.settings import RunSettings

    with pytest.raises(ValueError, match="fps"):
        VideoConfig(fps=0.0)
    with pytest.raises(ValueError, match=r"\.mp4"):
        run(RunSettings(width=0.0625), 1, tmp_path / "r", quiet=True, video=str(tmp_path / "v.avi"))


def test_a_fresh_regression_pop_run_pretrains_on_physics_once(tmp_path):
    import torch

    out = tmp_path / "run"
    args = ["run", "--method", "regression-pop", "--pop-updates", "3", "--pop-scenes", "2", "--out", str(out), *FAST]
    assert main([*args, "--steps", "1"]) == 0
    summary = json.loads((out / "pretraining.json").read_text())
    assert summary["config"]["updates"] == 3 and summary["heightmaps"] == 2  # two bin fills
    ck = torch.load(out / "checkpoint.pt", weights_only=False)
    assert ck["physics_pretraining"] == summary and ck["train_steps"] >= 0
    (out / "pretraining.json").unlink()
    assert main(["run", "--resume", str(out), "--steps", "1"]) == 0  # resumed: no second pre-training
    assert not (out / "pretraining.json").exists()
    assert torch.load(out / "checkpoint.pt", weights_only=False)["physics_pretraining"] == summary


def test_a_lost_run_continues_from_its_weights_with_a_fresh_replay(tmp_path, capsys):
    from tossingbot.learning.checkpoint_file import load_checkpoint
    from tossingbot.loop.settings import load_settings

    first, weights = tmp_path / "first", tmp_path / "weights.pt"
    assert main(["run", "--steps", "2", "--out", str(first), "--seed", "1", "--learner", "thread", *FAST]) == 0
    assert main(["export-weights", str(first / "checkpoint.pt"), "--out", str(weights)]) == 0
    trained = int(load_checkpoint(weights)["train_steps"])
    again = tmp_path / "again"
    # the command line's settings are not used: the weights' run had width 0.0625 and seed 1
    assert main(["run", "--continue-from", str(weights), "--out", str(again), "--steps", "1", "--seed", "7"]) == 0
    assert [r["step"] for r in log_lines(again)] == [2]  # the step count (and with it epsilon) goes on
    assert load_settings(again) == load_settings(first)
    assert json.loads((again / "continued_from.json").read_text()) == {
        "weights": str(weights), "run_steps": 2, "train_steps": trained, "optimizer": False, "replay": "fresh",
        "settings_changed": {}}
    assert len(ReplayBuffer(again / "replay")) == 1
    assert int(load_checkpoint(again / "checkpoint.pt")["train_steps"]) >= trained
    capsys.readouterr()
    assert main(["run", "--continue-from", str(weights), "--out", str(again), "--steps", "1"]) != 0
    assert ("already holds a run (1 logged steps, checkpoint.pt, replay/); continue into a new directory"
            in capsys.readouterr().err)
    assert main(["run", "--continue-from", str(weights), "--resume", str(again), "--steps", "1"]) != 0
    assert "--continue-from excludes" in capsys.readouterr().err

    # continued on another machine: a file the settings name moved; it is named, and given again it is used
    import torch

    from tossingbot.cli.run_commands import moved_files
    from tossingbot.loop.settings import settings_of_checkpoint

    moved = tmp_path / "moved.pt"
    ck = torch.load(weights, weights_only=False)
    cell = ck["settings"]["cell"]
    stats = ck["settings"]["stats"]
    ck["settings"]["cell"] = str(tmp_path / "gone" / "sim.toml")
    ck["settings"]["stats"] = str(tmp_path / "gone" / "stats.json")
    torch.save(ck, moved)
    assert main(["run", "--continue-from", str(moved), "--out", str(tmp_path / "third"), "--steps", "1"]) != 0
    err = capsys.readouterr().err  # both missing files at once, each with the option that replaces it
    assert "gone/sim.toml" in err and "--cell PATH" in err and "gone/stats.json" in err and "--stats PATH" in err
    settings = moved_files(settings_of_checkpoint(ck, str(moved)), argparse.Namespace(cell=cell, stats=stats),
                           str(moved))
    assert settings.cell == cell and settings.seed == 1

    # an ablation arm from the same weights: supervision options given change the recorded ones; the others (the
    # seed here) do not
    from tossingbot.cli.run_commands import relabelled

    arm, changed = relabelled(settings, argparse.Namespace(off_box_label="crossing", throw_loss=settings.throw_loss,
                                                           seed=7))
    assert (arm.off_box_label, arm.throw_loss, arm.seed) == ("crossing", settings.throw_loss, 1)
    assert changed == {"off_box_label": [settings.off_box_label, "crossing"]}


def test_a_run_stopped_before_its_first_checkpoint_resumes_from_the_weights_it_began_with(tmp_path, monkeypatch):
    import tossingbot.loop.run as run_module
    from tossingbot.learning.checkpoint_file import load_checkpoint

    out = tmp_path / "run"

    def stopped(*args, **kwargs):
        raise KeyboardInterrupt  # as a kill before the first step's checkpoint

    monkeypatch.setattr(run_module, "run_loop", stopped)
    with pytest.raises(KeyboardInterrupt):
        main(["run", "--steps", "3", "--out", str(out), "--seed", "2", "--learner", "thread", *FAST])
    begun = load_checkpoint(out / "checkpoint.pt")
    assert begun["run_state"] == {"step": 0, "begun": True} and begun["train_steps"] == 0
    monkeypatch.undo()
    assert main(["run", "--resume", str(out), "--steps", "1", "--learner", "thread"]) == 0
    assert [r["step"] for r in log_lines(out)] == [0]
    after = load_checkpoint(out / "checkpoint.pt")
    assert after["run_state"]["step"] == 1 and "begun" not in after["run_state"]
