"""``run --actors N``: N simulated cells (actors) feeding one learner, each in its own process.

The Ape-X pattern on one machine: the learner process (``tossingbot.learning.learner_process.LearnerProcess``)
owns the weights, the prioritised replay (on disk, crash-safe) and the checkpoints; each actor process runs the
loop (``PickAndThrow``) on its own simulated cell, with its own seed, bin, target choice and random draws,
infers with its own copy of the published weights (``LearnerClient``), stores its samples straight into the
learner's replay (acknowledged once on disk) and then sends the steps' records, with its loop state, to this
process, which numbers them in the order they arrive, writes ``steps.jsonl`` (each line says its ``actor`` and
that actor's own step, ``actor_step``) and has the learner checkpoint every ``checkpoint_every`` lines. A
checkpoint holds, beside the learner's state, every actor's loop state as of its last logged step
(``run_state = {"logged": lines, "actors": [...]}``), so a resumed run redoes exactly the steps whose lines were
not written yet (their samples, if stored, stay in the replay, as on a resume of one cell).

Exploration follows the run's steps: an actor's epsilon at a decision is the schedule's value at the number of
lines logged so far, so N actors anneal over the same number of the run's steps as one cell does.

Each record's ``learner.acted_with_train_steps`` is the number of updates of the weights the actor decided with;
``learner.train_steps`` minus it is the sample's staleness in updates (``staleness`` in ``summarize_actors``).

Faults: an actor that dies of a signal (``kill -9``, a crash of its simulator) is restarted from its last logged
loop state, with a line on stderr; after ``MAX_RESTARTS`` deaths it is dropped and the others go on (its share
of the steps is not run). What it sent before it died is logged first, so it is restarted from its latest
state. An actor killed at any moment holds nothing the others wait on: each sends on its own pipe
(``ActorInbox``) and copies the published weights without a lock. An actor that raises an error stops the run
with its traceback; one that exits early without a word stops it too. ``--resume`` works with
another N: actors that the checkpoint knows take up their state, new ones start a fresh loop (step 0 of their
own).
A learner that dies stops the run (the actors' next request fails); ``--resume`` continues it from its directory
with every sample whose store was acknowledged. ``out_dir/actors.json`` lists the actor processes' ids (and the
learner's, under "learner").
"""

from __future__ import annotations

import json
import sys
import time
import traceback
from dataclasses import asdict
from pathlib import Path

import torch
import torch.multiprocessing as mp

from drivers import profile
from tossingbot.learning.learner import Learner
from tossingbot.learning.learner_process import CONTEXT, MAX_ACTORS, ActorLink, LearnerClient, LearnerProcess
from tossingbot.learning.owner import inference_precision
from tossingbot.loop.actor_inbox import ActorInbox
from tossingbot.loop.settings import RunSettings
from tossingbot.loop.snapshots import Snapshots

ACTOR_SEED_STRIDE = 1_000_003  # actor a's cell and loop are seeded with seed + a * ACTOR_SEED_STRIDE + its step
MAX_RESTARTS = 3  # deaths after which an actor is dropped
POLL_S = 0.5  # s between looks at the actor processes while no record arrives


def actor_seed(seed: int, actor: int) -> int:
    return seed + actor * ACTOR_SEED_STRIDE


def split_steps(steps: int, n: int) -> list[int]:
    """``steps`` shared out over ``n`` actors as evenly as possible (the first ones take one more)."""
    return [steps // n + (a < steps % n) for a in range(n)]


def actors_state(state: dict | None, n: int, logged_if_fresh: int = 0) -> dict:
    """The actors' run state for ``n`` actors from a checkpoint's ``run_state``: an actors run's (``logged``,
    ``actors``), a single cell's (``step``, ``rng``, ...: actor 0's, with ``step`` lines logged) or None (a fresh
    run, or one continued at ``logged_if_fresh``). Actors the state does not know start at their step 0."""
    if state is None:
        saved, logged = [{"step": logged_if_fresh}], logged_if_fresh
    elif "actors" in state:
        saved, logged = list(state["actors"]), int(state["logged"])
    else:
        saved, logged = [dict(state)], int(state["step"])
    return {"logged": logged, "actors": [saved[a] if a < len(saved) else {"step": 0} for a in range(n)]}


def build_actor_loop(settings: RunSettings, actor: int, state: dict, owner, learner: Learner):
    """Actor ``actor``'s cell IO and loop (``PickAndThrow``) from its ``state`` (``PickAndThrow.resume_state``, or
    just a ``step``), seeded ``actor_seed + step``, inferring through ``owner``: (cell_io, loop)."""
    from tossingbot.cell.config import load_cell
    from tossingbot.loop.run import build_io, build_loop, restore_loop_state

    cell = load_cell(settings.cell)
    seed = actor_seed(settings.seed, actor) + int(state["step"])
    cell_io = build_io(settings, cell, seed=seed)
    loop = build_loop(settings, cell, cell_io, owner, learner, seed=seed)
    if "rng" in state:
        restore_loop_state(loop, state)
    return cell_io, loop


def finished_records(finished: list, owner, actor: int, acted: dict[int, int]) -> list[dict]:
    """The records (as dicts) of the steps an actor finished (``PickAndThrow.execute_step``'s (record, sample)
    pairs), each sample stored through ``owner`` first; ``acted``: step -> the updates of the weights it decided
    with (taken out as the steps finish), kept in the sample's meta and the record's ``learner``."""
    records = []
    for rec, sample in finished:
        if sample is not None:
            sample.meta.update(actor=actor, acted_with_train_steps=acted.get(rec.step))
            owner.store(sample)
        rec.learner = {**owner.stats(), "acted_with_train_steps": acted.pop(rec.step, None),
                       "precision": inference_precision(owner)}
        records.append(asdict(rec))
    return records


class DriverLog:
    """The driver's side of an actors run: the actors' records numbered as they arrive and appended to
    ``out_dir/steps.jsonl`` (with ``actor`` and ``actor_step``), each actor's latest loop state and its share of
    the ``steps`` (``split_steps``) still to run; from ``state`` (``actors_state``)."""

    def __init__(self, out_dir: Path, state: dict, steps: int, n_actors: int, checkpoint_every: int, progress=None):
        self.path, self.every, self.progress = out_dir / "steps.jsonl", checkpoint_every, progress
        self.logged, self.states, self.n_actors = int(state["logged"]), list(state["actors"]), n_actors
        self.quota, self.done_by = split_steps(steps, n_actors), [0] * n_actors
        self.records: list[dict] = []

    def left(self, actor: int) -> int:
        """Steps of ``actor``'s share not logged yet."""
        return self.quota[actor] - self.done_by[actor]

    def add(self, actor: int, records: list[dict], state: dict) -> bool:
        """Log ``actor``'s finished ``records`` and keep its loop ``state``; whether a checkpoint is due."""
        before = self.logged
        with open(self.path, "a", encoding="utf-8") as f:
            for rec in records:
                rec["actor"], rec["actor_step"], rec["step"] = actor, rec["step"], self.logged
                f.write(json.dumps(rec) + "\n")
                self.logged += 1
                self.records.append(rec)
                if self.progress:
                    self.progress(rec)
        self.done_by[actor] += len(records)
        self.states[actor] = state
        return self.logged // self.every > before // self.every

    def run_state(self) -> dict:
        """The checkpoint's ``run_state``: what a resumed run starts from."""
        return {"logged": self.logged, "actors": self.states, "n_actors": self.n_actors}


def actor_main(actor: int, settings: RunSettings, learner: Learner, state: dict, quota: int, link: ActorLink,
               outbox, logged) -> None:
    """An actor process: ``quota`` steps of the loop from ``state`` (its ``PickAndThrow.resume_state``, or just a
    ``step``), storing samples through ``link`` and sending ``("step", actor, records, state)`` on ``outbox`` (its
    pipe of the driver's ``ActorInbox``) after each step (records as dicts); ``("done", actor, None, None)`` at the
    end, ``("error", actor, traceback, None)`` if it failed. ``logged``: the run's logged lines (a shared
    integer), the exploration schedule's step."""
    cell_io = client = None
    try:
        torch.set_num_threads(settings.infer_threads)
        client = LearnerClient.from_link(learner, link, infer_threads=settings.infer_threads)
        cell_io, loop = build_actor_loop(settings, actor, state, client, learner)
        k = int(state["step"])
        acted: dict[int, int] = {}

        def send(finished: list, next_step: int) -> None:
            outbox.send(("step", actor, finished_records(finished, client, actor, acted), loop.resume_state(next_step)))

        end = k + quota
        while k < end:
            dec = loop.decide(k, epsilon_step=int(logged.value))
            acted[k] = client.weights_steps
            send(loop.execute_step(dec, track_now=k == end - 1), k + 1)
            k += 1
        send(loop.finish(), k)
        outbox.send(("done", actor, None, None))
    except BaseException:
        try:
            outbox.send(("error", actor, traceback.format_exc(), None))
        except OSError:
            pass  # the driver is gone
        raise SystemExit(1) from None
    finally:
        if cell_io is not None:
            cell_io.close()
        if client is not None:
            client.close()
        outbox.close()


def run_actors(settings: RunSettings, learner: Learner, owner: LearnerProcess, out_dir: Path, steps: int,
               n_actors: int, state: dict, run_extra: dict, progress=None, snapshot_every: int = 0) -> list[dict]:
    """Run ``steps`` more steps with ``n_actors`` actor processes feeding ``owner``'s learner, from ``state``
    (``actors_state``); writes ``out_dir/steps.jsonl`` and checkpoints (and snapshots every ``snapshot_every``
    steps: ``tossingbot.loop.snapshots``); returns the logged records (dicts)."""
    if not 1 <= n_actors <= MAX_ACTORS:
        raise ValueError(f"--actors {n_actors} is outside 1..{MAX_ACTORS}")
    if not isinstance(owner, LearnerProcess):
        raise ValueError("--actors needs the learner in its own process (--learner process)")
    ctx = mp.get_context(CONTEXT)
    inbox = ActorInbox(ctx)
    log = DriverLog(out_dir, state, steps, n_actors, settings.checkpoint_every, progress)
    snapshots = Snapshots(out_dir, snapshot_every, last=log.logged)
    logged = ctx.Value("q", log.logged, lock=False)  # the actors' exploration step: log.logged, shared
    procs: dict[int, mp.Process] = {}
    restarts, finished, dropped = [0] * n_actors, set(), set()

    def spawn(a: int) -> None:
        link, outbox = owner.attach(a), inbox.open(a)
        p = ctx.Process(target=actor_main, name=f"actor-{a}", daemon=True,
                        args=(a, settings, learner, log.states[a], log.left(a), link, outbox, logged))
        p.start()
        link.conn.close()  # the actor has its own ends now
        outbox.close()
        procs[a] = p
        (out_dir / "actors.json").write_text(json.dumps({**{str(b): q.pid for b, q in procs.items()},
                                                         "learner": owner.pid}))

    def checkpoint() -> None:
        with profile.section("checkpoint"):
            owner.checkpoint(out_dir / "checkpoint.pt", {"run_state": log.run_state(), **run_extra})
            snapshots.after_checkpoint(log.logged)

    def handle(a: int, msg) -> None:
        kind, _, payload, new_state = msg
        if kind == "error":
            raise RuntimeError(f"actor {a} failed:\n{payload}")
        if kind == "done":
            finished.add(a)
            return
        due = log.add(a, payload, new_state)
        logged.value = log.logged
        if due:
            checkpoint()

    try:
        for a in range(n_actors):
            if log.left(a) > 0:
                spawn(a)
            else:
                finished.add(a)
        while len(finished | dropped) < n_actors:
            for a, p in list(procs.items()):  # exits first, each after what it sent before it
                if a in finished or a in dropped or p.exitcode is None:
                    continue
                p.join()
                for msg in inbox.drain(a):
                    handle(a, msg)
                if a in finished:
                    continue
                if p.exitcode >= 0:  # it exited on its own without a word ("error" would have raised)
                    raise RuntimeError(f"actor {a} exited (exit code {p.exitcode}) with {log.left(a)} of its "
                                       f"steps not run")
                owner.detach(a)  # it may have died inferring
                restarts[a] += 1
                if restarts[a] > MAX_RESTARTS:
                    dropped.add(a)
                    print(f"actor {a} died (exit code {p.exitcode}) {restarts[a]} times: dropped; "
                          f"{log.left(a)} of its steps are not run", file=sys.stderr)
                else:
                    print(f"actor {a} died (exit code {p.exitcode}): restarted at its step {log.states[a]['step']}",
                          file=sys.stderr)
                    spawn(a)
            for a, msg in inbox.get(timeout=POLL_S):
                handle(a, msg)
        checkpoint()
        if dropped == set(range(n_actors)):
            raise RuntimeError("every actor died too often; the run stops (its checkpoint is kept)")
    finally:
        for p in procs.values():
            if p.is_alive():
                p.terminate()
            p.join(timeout=10)
        inbox.close()
    return log.records


def summarize_actors(records: list[dict]) -> dict:
    """Per actor: steps, and the mean staleness (updates between the weights an actor decided with and the
    learner's when the step was logged)."""
    out: dict = {}
    for rec in records:
        a = rec.get("actor", 0)
        acted, now = rec["learner"].get("acted_with_train_steps"), rec["learner"].get("train_steps")
        d = out.setdefault(a, {"steps": 0, "staleness": []})
        d["steps"] += 1
        if acted is not None and now is not None:
            d["staleness"].append(now - acted)
    return {a: {"steps": d["steps"], "mean_staleness_updates": (sum(d["staleness"]) / len(d["staleness"])
                                                                if d["staleness"] else None)}
            for a, d in sorted(out.items())}


def wait_for(path: Path, timeout: float) -> bool:
    """Whether ``path`` appeared within ``timeout`` s (tests and benches watching a run)."""
    t_end = time.monotonic() + timeout
    while not Path(path).exists():
        if time.monotonic() > t_end:
            return False
        time.sleep(0.1)
    return True
