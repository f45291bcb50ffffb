"""``run_loop``: steps of ``PickAndThrow`` one after another, each logged to ``steps.jsonl``, with checkpoints."""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

from drivers import profile
from tossingbot.learning.owner import inference_precision
from tossingbot.loop.pick_and_throw import PickAndThrow
from tossingbot.loop.records import StepRecord
from tossingbot.loop.snapshots import Snapshots


def run_loop(loop: PickAndThrow, steps: int, start_step: int, out_dir: Path, checkpoint_every: int = 25,
             progress=None, run_extra: dict | None = None, learn_online: bool = False,
             snapshot_every: int = 0) -> list[StepRecord]:
    """Run ``steps`` steps, logging each to ``out_dir/steps.jsonl`` and checkpointing atomically.

    A throw's landing is tracked during the next step, and the next step's decision begun on the way home
    (``PickAndThrow.execute_step``; the last step tracks its own landing), so a throw's sample is stored and its
    line written once that is done, after the next step's grasp; a checkpoint taken meanwhile resumes at the
    throw's step (``PickAndThrow.resume_state``).

    ``learn_online`` (test mode's online learning, ``RunSettings.test_learning``): each step's sample also trains
    the network once (``ModelOwner.learn``), unless the bin was refilled since that step (the refill put the
    network back as it was: ``PickAndThrow.on_refill``), so each bin fill is tested from the same weights.

    ``snapshot_every`` N > 0: a checkpoint at every multiple of N steps too, each exported to
    ``out_dir/snapshots/`` (``tossingbot.loop.snapshots``)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    log = out_dir / "steps.jsonl"
    records = []
    acted: dict[int, int | None] = {}  # the updates of the weights each step decided with (a learner process's copy)
    bin_start = [start_step]  # the first step on the bin's current fill
    precision = inference_precision(loop.owner)
    snapshots = Snapshots(out_dir, snapshot_every, last=start_step)

    def finished(done: list) -> None:
        for rec, sample in done:
            if sample is not None:
                with profile.section("store"):
                    loop.owner.store(sample)  # with --updates-per-step N, waits while the learner is too far behind
                if learn_online and rec.step >= bin_start[0]:
                    with profile.section("learn"):
                        loop.owner.learn(sample)
            with profile.section("stats"):
                rec.learner = {**loop.owner.stats(), "acted_with_train_steps": acted.pop(rec.step, None),
                               "precision": precision}
            with profile.section("log"), open(log, "a", encoding="utf-8") as f:
                f.write(json.dumps(asdict(rec)) + "\n")
            records.append(rec)
            if profile.ACTIVE is not None:
                profile.ACTIVE.step(kind="record", step=rec.step, grasp=rec.grasp_success, throw=rec.throw is not None,
                                    robot_time=rec.robot_time, train_steps=rec.learner.get("train_steps"))
            if progress:
                progress(rec)

    end = start_step + steps
    for k in range(start_step, end):
        w0, c0 = time.perf_counter(), time.process_time()
        dec = loop.decide(k)
        if dec.reset:
            bin_start[0] = k
        acted[k] = getattr(loop.owner, "weights_steps", None)
        finished(loop.execute_step(dec, track_now=k == end - 1, decide_next=k + 1 if k + 1 < end else None))
        if (k + 1 - start_step) % checkpoint_every == 0 or k == end - 1 or snapshots.due(k + 1):
            with profile.section("checkpoint"):
                loop.owner.checkpoint(out_dir / "checkpoint.pt",
                                      {"run_state": loop.resume_state(k + 1), **(run_extra or {})})
                snapshots.after_checkpoint(k + 1)
            if loop.last_grasp_view is not None:
                from tossingbot.analysis.plots import plot_grasp

                with profile.section("plots"):
                    (out_dir / "plots").mkdir(exist_ok=True)
                    plot_grasp(**loop.last_grasp_view, path=out_dir / "plots" / "grasp_latest.png")
        if profile.ACTIVE is not None:
            profile.ACTIVE.step(kind="iteration", step=k, wall_s=time.perf_counter() - w0,
                                cpu_s=time.process_time() - c0)
    finished(loop.finish())  # nothing is left: the last step tracked its own landing
    return records
