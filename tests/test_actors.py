"""`run --actors N`: simulated cells in their own processes feeding one learner (tossingbot/loop/actors.py)."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tossingbot.cli import main
from tossingbot.learning.checkpoint_file import load_checkpoint
from tossingbot.learning.replay import ReplayBuffer
from tossingbot.loop.actors import actors_state, split_steps, summarize_actors

FAST = ["--width", "0.0625", "--threads", "1", "--from-scratch", "--checkpoint-every", "2"]


def log_lines(out):
    p = out / "steps.jsonl"
    return [json.loads(x) for x in p.read_text().splitlines() if x.strip()] if p.exists() else []


def run_and_kill(args: list[str], out, victim: str, lines: int = 1) -> tuple[int, str]:
    """Start ``tossingbot run ARGS``, wait until it logged ``lines`` steps, SIGKILL the process that
    ``out/actors.json`` names ``victim``, and wait for the run to end: (its exit code, its stderr)."""
    proc = subprocess.Popen([sys.executable, "-m", "tossingbot.cli", "run", *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        t_end = time.monotonic() + 300
        while len(log_lines(out)) < lines and time.monotonic() < t_end and proc.poll() is None:
            time.sleep(0.2)
        assert len(log_lines(out)) >= lines, f"the run logged fewer than {lines} steps in time"
        os.kill(json.loads((out / "actors.json").read_text())[victim], signal.SIGKILL)
        _, err = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode, err


def test_steps_are_shared_out_and_a_run_state_of_any_shape_becomes_the_actors():
    assert split_steps(7, 3) == [3, 2, 2] and split_steps(1, 2) == [1, 0]
    assert actors_state(None, 2) == {"logged": 0, "actors": [{"step": 0}, {"step": 0}]}
    single = {"step": 12, "rng": {"x": 1}, "box_counts": [1, 2], "failures_in_a_row": 0}
    assert actors_state(single, 2) == {"logged": 12, "actors": [single, {"step": 0}]}  # one cell's run, N grew
    two = {"logged": 9, "actors": [{"step": 5}, {"step": 4}], "n_actors": 2}
    assert actors_state(two, 1) == {"logged": 9, "actors": [{"step": 5}]}  # N shrank: actor 0 goes on
    assert actors_state(None, 1, logged_if_fresh=30)["logged"] == 30  # a continued run's numbering
    recs = [{"actor": 0, "learner": {"train_steps": 9, "acted_with_train_steps": 6}},
            {"actor": 1, "learner": {"train_steps": 9, "acted_with_train_steps": 9}},
            {"actor": 1, "learner": {"train_steps": 12, "acted_with_train_steps": 7}}]
    assert summarize_actors(recs) == {0: {"steps": 1, "mean_staleness_updates": 3.0},
                                      1: {"steps": 2, "mean_staleness_updates": 2.5}}


def test_two_actors_fill_one_replay_an_actor_killed_is_restarted_and_the_run_resumes_with_one(tmp_path):
    """One run of 2 actors (one test, for the suite's time: each run starts three processes): actor 1 is killed
    after the first logged step, restarted, and redoes its share from its last logged state; the two fill one
    replay; the run then resumes with one actor, actor 0 taking up where it stopped."""
    out = tmp_path / "run"
    code, err = run_and_kill(["--actors", "2", "--steps", "6", "--out", str(out), "--seed", "3", *FAST], out, "1")
    assert code == 0, err[-2000:]
    assert "actor 1 died (exit code -9): restarted" in err
    lines = log_lines(out)
    assert [r["step"] for r in lines] == list(range(6))  # numbered as they arrived
    assert sorted(r["actor"] for r in lines) == [0, 0, 0, 1, 1, 1]  # the restarted actor did its share
    for a in (0, 1):
        assert [r["actor_step"] for r in lines if r["actor"] == a] == [0, 1, 2]  # actor 1 redone from its state
    replay = ReplayBuffer(out / "replay")
    assert {replay._meta[i]["meta"]["actor"] for i in replay.ids} == {0, 1}
    ck = load_checkpoint(out / "checkpoint.pt")
    assert ck["run_state"]["logged"] == 6 and [s["step"] for s in ck["run_state"]["actors"]] == [3, 3]
    assert ck["train_steps"] == 3 * len(replay)  # --updates-per-step 3 over the samples of both
    summary = tmp_path / "summary.json"
    assert main(["run", "--resume", str(out), "--actors", "1", "--steps", "1", "--json", str(summary),
                 "--snapshot-every", "1"]) == 0
    lines = log_lines(out)
    assert [r["step"] for r in lines] == list(range(7))
    # snapshots count from the resume: the one checkpoint after it, at step 7
    assert [p.name for p in (out / "snapshots").iterdir()] == ["weights_0000007.pt"]
    assert load_checkpoint(out / "snapshots" / "weights_0000007.pt")["run_steps"] == 7
    assert (lines[-1]["actor"], lines[-1]["actor_step"]) == (0, 3)  # actor 0 took up where it stopped
    assert json.loads(summary.read_text())["actors"]["0"]["steps"] == 1


@pytest.mark.parametrize("bad", ["0", "-1"])
def test_a_bad_actor_count_is_refused(tmp_path, bad, capsys):
    assert main(["run", "--actors", bad, "--steps", "1", "--out", str(tmp_path / "r"), *FAST]) != 0
    assert f"actors must be an integer >= 1, got {bad}" in capsys.readouterr().err


@pytest.fixture
def ray_cluster(tmp_path):
    """A real Ray cluster on this machine: `ray start --head`, stopped afterwards."""
    pytest.importorskip("ray")
    ray_bin = Path(sys.executable).with_name("ray")
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    start = [str(ray_bin), "start", "--head", "--num-cpus", "3", "--include-dashboard=false",
             "--disable-usage-stats", "--object-store-memory", str(200 * 1024 * 1024)]
    subprocess.run(start, check=True, env=env, capture_output=True, timeout=300)
    try:
        yield
    finally:
        subprocess.run([str(ray_bin), "stop", "--force"], env=env, capture_output=True, timeout=300)


def test_two_actors_on_a_ray_cluster_fill_one_replay_and_a_killed_cell_is_restarted(tmp_path, ray_cluster):
    out = tmp_path / "run"
    code, err = run_and_kill(["--actors", "2", "--ray", "auto", "--steps", "6", "--out",
                              str(out), "--seed", "6", *FAST], out, "1")
    assert code == 0, err[-2000:]
    assert "actor 1 died" in err and "restarted" in err
    lines = log_lines(out)
    assert [r["step"] for r in lines] == list(range(6)) and sorted(r["actor"] for r in lines) == [0] * 3 + [1] * 3
    replay = ReplayBuffer(out / "replay")
    assert {replay._meta[i]["meta"]["actor"] for i in replay.ids} == {0, 1}
    ck = load_checkpoint(out / "checkpoint.pt")
    assert ck["run_state"]["logged"] == 6 and ck["train_steps"] == 3 * len(replay)
    assert main(["run", "--resume", str(out), "--actors", "1", "--steps", "1"]) == 0  # and on without Ray
    assert [r["step"] for r in log_lines(out)] == list(range(7))


def test_bench_actors_reports_each_count_side_by_side(tmp_path):
    out = tmp_path / "b.json"
    assert main(["bench", "actors", "--actors", "1", "2", "--steps", "3", "--warmup", "0", "--from-scratch",
                 "--width", "0.0625", "--work", str(tmp_path / "w"), "--json", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert [r["actors"] for r in rep["rows"]] == [1, 2] and rep["rows"][0]["speedup"] == 1.0
    for r in rep["rows"]:
        assert r["steps"] == 3 and r["updates_per_step"] == 3.0 and r["steps_per_hour"] > 0
        assert r["mean_staleness_updates"] >= 0 and r["cpu_s_per_step"]["children"] > 0
    assert set(rep["rows"][1]["per_actor"]) == {"0", "1"}


def test_a_run_whose_learner_dies_stops_and_resumes_with_every_acknowledged_sample(tmp_path):
    out = tmp_path / "run"
    code, err = run_and_kill(["--actors", "2", "--steps", "12", "--out", str(out),
                              "--seed", "5", *FAST], out, "learner", lines=2)
    assert code != 0 and "learner process" in err
    logged = log_lines(out)
    stored = len(ReplayBuffer(out / "replay"))
    # a line is written only after its sample's store was acknowledged: every logged sample is on disk
    assert stored >= sum(r["error"] is None for r in logged)
    assert main(["run", "--resume", str(out), "--steps", "2"]) == 0  # as many actors as it had
    assert len(ReplayBuffer(out / "replay")) >= stored + 1
    steps = [r["step"] for r in log_lines(out)]
    assert steps == list(range(len(steps)))
