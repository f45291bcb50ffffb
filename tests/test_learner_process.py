"""The learner in its own process: it trains while the actor does anything else, publishes its weights to the
actor's inference copy, keeps --updates-per-step, reports its errors to the actor, and dies with its actor."""

import functools
import json
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import torch

from tossingbot.learning.checkpoint_file import load_checkpoint
from tossingbot.learning.learner import Learner, TrainerConfig
from tossingbot.learning.learner_process import LearnerClient, LearnerProcess, LearnerProcessError, build_owner
from tossingbot.learning.model import build_model
from tossingbot.learning.replay import ReplayBuffer, Sample
from tossingbot.loop.settings import DEFAULT_STATS
from tossingbot.perception.heightmap import HeightmapStats, normalise

ROOT = Path(__file__).resolve().parent.parent
PREPARE = functools.partial(normalise, stats=HeightmapStats.load(DEFAULT_STATS))  # picklable, as run.py's


def scene(seed=0):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 255, (36, 44, 3), dtype=np.uint8), rng.random((36, 44)).astype(np.float32) * 0.05


def tiny_learner():
    return Learner(build_model("cpu", width=0.0625, seed=0), PREPARE, TrainerConfig(precision="fp32"))


def wait_for(pred, timeout=60.0, what="the condition"):
    t_end = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < t_end, f"{what} did not hold within {timeout} s"
        time.sleep(0.02)


def test_the_learner_process_trains_while_the_actor_sleeps():
    color, height = scene()
    owner = LearnerProcess(tiny_learner(), ReplayBuffer(tempfile.mkdtemp()), infer_threads=1, train_threads=1)
    try:
        assert owner.stats()["train_steps"] == 0  # nothing stored: nothing to train on
        owner.store(Sample(color, height, 3, 10, 20, 1.5, 1, 0.1))
        wait_for(lambda: owner.stats()["train_steps"] > 0, what="a first update")  # ~1 s: the child warms up
        first = owner.stats()["train_steps"]
        time.sleep(1.0)  # the actor does nothing; the learner trains
        t0 = time.perf_counter()
        second = owner.stats()
        assert time.perf_counter() - t0 < 0.05  # read from shared memory, not behind an update
        assert 0 < first < second["train_steps"] and np.isfinite(second["loss"])
        assert second["replay"] == {"size": 1, "grasp_successes": 1} and second["torch_threads"] == 1
    finally:
        owner.close()
    assert owner._proc.exitcode == 0  # a clean stop


def test_inference_uses_the_weights_the_learner_published():
    color, height = scene(1)
    learner = tiny_learner()
    before = torch.get_num_threads()
    torch.set_num_threads(1)  # the references with the actor's thread count: the same sums, in the same order
    fresh = [a.copy() for a in learner.infer(color, height, 1.5)]
    out = Path(tempfile.mkdtemp())
    owner = LearnerProcess(learner, ReplayBuffer(out / "replay"), max_train_steps=3, infer_threads=1,
                           train_threads=1, publish_every=2)
    try:
        for a, b in zip(owner.infer(color, height, 1.5), fresh, strict=True):
            np.testing.assert_array_equal(a, b)  # nothing published yet: the actor's copy is the fresh model
        owner.store(Sample(color, height, 3, 10, 20, 1.5, 1, 0.4))
        wait_for(lambda: owner.stats()["train_steps"] == 3, what="three updates")
        wait_for(lambda: owner.stats()["weights_version"] == 2, timeout=10, what="the idle learner's publication")
        owner.checkpoint(out / "ck.pt", {})
        g, t = owner.infer(color, height, 1.5)
        assert owner.stats()["weights_version"] == 2  # after update 2 (every 2), and after 3 (idle): no more
    finally:
        owner.close()
        torch.set_num_threads(before)
    ck = load_checkpoint(out / "ck.pt")
    assert ck["train_steps"] == 3
    reference = tiny_learner()
    reference.load_state_dict(ck)  # the learner's model, as it was at its last update
    torch.set_num_threads(1)
    try:
        g_ref, t_ref = reference.infer(color, height, 1.5)
    finally:
        torch.set_num_threads(before)
    np.testing.assert_allclose(g, g_ref, rtol=0, atol=1e-6)
    np.testing.assert_allclose(t, t_ref, rtol=0, atol=1e-6)
    assert np.abs(g - fresh[0]).max() > 1e-3 and np.abs(t - fresh[1]).max() > 1e-4  # the updates changed both


@pytest.mark.parametrize("kind", ["process", "thread"])
def test_updates_per_step_throttles_the_learner_to_n_per_stored_sample(kind):
    color, height = scene(2)
    out = Path(tempfile.mkdtemp())
    owner = build_owner(kind, tiny_learner(), ReplayBuffer(out / "replay"), infer_threads=1, train_threads=1,
                        updates_per_step=2)
    try:
        for k in range(3):
            owner.store(Sample(color, height, k, 10, 20, 1.5, k % 2, 0.1))
        wait_for(lambda: owner.stats()["train_steps"] == 6, what="2 x 3 updates")
        time.sleep(0.5)
        assert owner.stats()["train_steps"] == 6  # and no more until the next sample
        owner.checkpoint(out / "ck.pt", {})
        owner.store(Sample(color, height, 5, 10, 20, 1.5, 1, 0.1))
        owner.checkpoint(out / "ck2.pt", {})  # the learner catches up before writing: N x stored exactly
    finally:
        owner.close()
    assert load_checkpoint(out / "ck.pt")["train_steps"] == 6
    assert load_checkpoint(out / "ck2.pt")["train_steps"] == 8


def test_an_error_in_the_learner_process_is_raised_in_the_actor_with_its_traceback():
    color, height = scene(3)
    owner = LearnerProcess(tiny_learner(), ReplayBuffer(tempfile.mkdtemp()), infer_threads=1, train_threads=1,
                           train=False)
    try:
        blocker = Path(tempfile.mkdtemp()) / "a-file"
        blocker.write_text("")
        with pytest.raises(OSError) as failed:  # a request that fails: its own error, the learner keeps serving
            owner.checkpoint(blocker / "ck.pt", {})
        assert "failed in the learner process" in str(failed.value.__cause__)
        owner.store(Sample(color, height, 99, 10, 20, 1.5, 1, 0.1))  # stored: the replay checks no rotation
        owner.train_now(0)
    finally:
        owner.close()
    owner = LearnerProcess(tiny_learner(), ReplayBuffer(tempfile.mkdtemp()), infer_threads=1, train_threads=1)
    try:
        owner.store(Sample(color, height, 99, 10, 20, 1.5, 1, 0.1))  # the first update on it fails
        pattern = r"(?s)the learner process failed: .*rotation indices must be in 0\.\.\d+, got \(99,\).*Traceback"
        with pytest.raises(LearnerProcessError, match=pattern):
            wait_for(lambda: owner.stats() is None, what="the learner's error in the actor")
        with pytest.raises(LearnerProcessError, match="rotation indices"):  # and at every call after
            owner.infer(color, height, 1.5)
    finally:
        owner.close()  # raised already: closes quietly
    assert owner._proc.exitcode == 1


def test_a_killed_learner_process_is_an_error_in_the_actor():
    owner = LearnerProcess(tiny_learner(), ReplayBuffer(tempfile.mkdtemp()), infer_threads=1, train_threads=1)
    try:
        os.kill(owner._proc.pid, signal.SIGKILL)
        with pytest.raises(LearnerProcessError, match=r"exit code -9|closed its pipe"):
            wait_for(lambda: owner.stats() is None, timeout=30, what="the learner's death in the actor")
        with pytest.raises(LearnerProcessError):
            owner.store(Sample(*scene(), 3, 10, 20, 1.5, 1, 0.1))
    finally:
        owner.close()


def copy_weights_forever(learner, link, started) -> None:
    """An actor process that does nothing but copy the published weights (a spawn target: module level)."""
    client = LearnerClient.from_link(learner, link, infer_threads=1)
    started.set()
    while True:
        client._version = -1  # as if a new version were out: copy again
        client._refresh_weights()


def test_an_actor_killed_while_it_copies_the_weights_holds_up_neither_the_learner_nor_the_others():
    """The weights are copied without an inter-process lock: an actor killed mid-copy (here nearly all its time
    is copying) must leave the learner publishing and the others copying."""
    color, height = scene(4)
    learner = tiny_learner()
    owner = LearnerProcess(learner, ReplayBuffer(tempfile.mkdtemp()), infer_threads=1, train_threads=1)
    ctx = torch.multiprocessing.get_context("spawn")
    started = ctx.Event()
    link = owner.attach(0)
    copier = ctx.Process(target=copy_weights_forever, args=(learner, link, started), daemon=True)
    try:
        copier.start()
        link.conn.close()
        owner.store(Sample(color, height, 3, 10, 20, 1.5, 1, 0.1))
        assert started.wait(120), "the copying actor did not start"
        wait_for(lambda: owner.stats()["weights_version"] >= 3, what="publications while the actor copies")
        time.sleep(0.3)
        os.kill(copier.pid, signal.SIGKILL)
        copier.join(30)
        version = owner.stats()["weights_version"]
        wait_for(lambda: owner.stats()["weights_version"] >= version + 3, timeout=30,
                 what="publications after the actor's death")
        other = LearnerClient.from_link(learner, owner.attach(1), infer_threads=1)
        other.infer(color, height, 1.5)  # another actor's copy
        assert other._version >= version + 3
        owner.infer(color, height, 1.5)
        other.close()
    finally:
        if copier.is_alive():
            copier.kill()
        owner.close()
    assert owner._proc.exitcode == 0


def test_the_learner_process_exits_when_its_actor_is_killed(tmp_path):
    script = textwrap.dedent(f"""
        import sys, tempfile, time
        sys.path.insert(0, {str(ROOT)!r})
        from tests.test_learner_process import tiny_learner
        from tossingbot.learning.learner_process import LearnerProcess
        from tossingbot.learning.replay import ReplayBuffer

        if __name__ == "__main__":
            owner = LearnerProcess(tiny_learner(), ReplayBuffer(tempfile.mkdtemp()))
            print(owner._proc.pid, flush=True)
            time.sleep(600)
    """)
    (tmp_path / "actor.py").write_text(script)
    proc = subprocess.Popen([sys.executable, str(tmp_path / "actor.py")], stdout=subprocess.PIPE, text=True)
    try:
        learner_pid = int(proc.stdout.readline())
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()

    def gone() -> bool:
        try:
            os.kill(learner_pid, 0)
        except ProcessLookupError:
            return True
        with open(f"/proc/{learner_pid}/stat") as f:  # a zombie waiting for its reaper is gone too
            return f.read().split(")")[-1].split()[0] == "Z"

    wait_for(gone, timeout=30, what="the orphaned learner's exit")


def test_run_settings_record_the_learner_and_old_runs_resume_with_what_they_trained_with(tmp_path):
    from tossingbot.cli import build_parser
    from tossingbot.cli.run_commands import settings_from_args
    from tossingbot.loop.settings import RunSettings, load_settings

    args = build_parser().parse_args(["run", "--learner", "thread", "--updates-per-step", "2", "--publish-every", "3"])
    s = settings_from_args(args)
    assert (s.learner, s.updates_per_step, s.publish_every) == ("thread", 2, 3)
    assert settings_from_args(build_parser().parse_args(["run"])).learner == "process"
    with pytest.raises(ValueError, match=r"learner must be one of .* got 'gpu'"):
        RunSettings(learner="gpu")
    with pytest.raises(ValueError, match=r"updates_per_step must be an integer >= 0 .* got -1"):
        RunSettings(updates_per_step=-1)
    with pytest.raises(ValueError, match=r"publish_every must be an integer >= 1 .* got 0"):
        RunSettings(publish_every=0)
    old = asdict(RunSettings())
    del old["learner"], old["publish_every"]
    old["format_version"], old["updates_per_step"] = 2, 0  # the default then: background updates only
    (tmp_path / "run.json").write_text(json.dumps(old))
    assert load_settings(tmp_path).learner == "thread"  # what it trained with
    old["updates_per_step"] = 1  # then: one synchronous update after each step, beside the background ones
    (tmp_path / "run.json").write_text(json.dumps(old))
    with pytest.raises(ValueError, match=r"updates_per_step 1 meant 1 synchronous updates after each step"):
        load_settings(tmp_path)


def test_a_run_with_updates_per_step_trains_n_per_step(tmp_path):
    from tossingbot.cli import main

    out = tmp_path / "run"
    args = ["run", "--steps", "3", "--out", str(out), "--width", "0.0625", "--from-scratch", "--updates-per-step", "2"]
    assert main(args) == 0
    stored = len(ReplayBuffer(out / "replay"))
    assert stored == 3  # one sample per step
    assert load_checkpoint(out / "checkpoint.pt")["train_steps"] == 2 * stored
    lines = [json.loads(line)["learner"] for line in (out / "steps.jsonl").read_text().splitlines()]
    last = lines[-1]["train_steps"]
    from tossingbot.learning.learner import resolve_precision

    assert {d["precision"] for d in lines} == {resolve_precision("auto", "cpu")}  # the arithmetic each step used
    assert 2 * stored - 2 * 3 <= last <= 2 * stored  # the log's count: at most the slack behind
    saved = json.loads((out / "run.json").read_text())
    assert (saved["updates_per_step"], saved["learner"]) == (2, "process")
