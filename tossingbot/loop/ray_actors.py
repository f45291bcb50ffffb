"""``run --actors N --ray ADDRESS``: the actors and the learner of ``tossingbot.loop.actors`` as Ray actors.

The contract is the local one (``tossingbot.loop.actors``): each cell actor runs the loop on its own simulated
cell and stores its samples in the learner's replay before its records come back; this process (the driver)
numbers the records as they arrive, writes ``steps.jsonl`` and has the learner checkpoint, with every actor's
loop state, every ``checkpoint_every`` lines; the exploration schedule follows the run's logged steps. Here the
transport is Ray's: the learner is a threaded Ray actor (``RayLearner``: the same ``LearnerServer`` training
loop, its requests made as method calls), each cell a Ray actor (``RayCell``) driven one step per call, and the
weights travel as a state dict fetched by a cell when their version changed.

Placement: the learner runs on the driver's node (its run directory, replay and checkpoints are there), on a GPU
when the settings' device is CUDA (``num_gpus=1``); the cells go wherever the cluster has a CPU for them
(``CELL_CPUS`` each). A cell actor that dies (its process killed, its node lost) is restarted from its last
logged state up to ``MAX_RESTARTS`` times, with a line on stderr, as locally; ``out_dir/actors.json`` lists the
cells' process ids.

Ray is an optional dependency (``pip install .[distributed]``), imported only here, only for ``--ray``.
``ADDRESS``: ``auto`` (the cluster ``ray start`` began on this machine), ``HOST:PORT`` of a head node, or
``local`` (a cluster of this machine started for the run and stopped after it).
"""

from __future__ import annotations

import pickle
import sys
import threading
import time
from pathlib import Path

import torch

from tossingbot.learning.learner import Learner
from tossingbot.learning.learner_server import BOARD_INDEX as _B
from tossingbot.learning.learner_server import BOARD_SIZE, LearnerServer, board_stats, update_budget
from tossingbot.learning.owner import UPDATE_SLACK_STEPS
from tossingbot.learning.replay import ReplayBuffer, Sample
from tossingbot.loop.actors import MAX_RESTARTS, DriverLog, build_actor_loop, finished_records
from tossingbot.loop.settings import RunSettings
from tossingbot.loop.snapshots import Snapshots

CELL_CPUS = 1  # CPUs a cell actor asks the cluster for (its simulator and inference)
LEARNER_CONCURRENCY = 16  # method calls the learner serves at once (stores, stats, weights of many cells)
PACE_POLL_S = 0.02  # s between a cell's looks at the learner's debt of updates


def import_ray():
    try:
        import ray
    except ImportError:
        raise ValueError("--ray needs Ray: pip install '.[distributed]' (or pip install ray)") from None
    return ray


class _Reply:
    """Where the learner's training thread answers one request (``LearnerServer`` answers ``send(conn, msg)``)."""

    def __init__(self):
        self.done = threading.Event()
        self.msg = None

    def set(self, msg) -> None:
        self.msg = msg
        self.done.set()


class RayLearner:
    """The learner as a (threaded) Ray actor: ``LearnerServer``'s training loop in a thread, its replay on the
    node's disk; ``store``, ``stats``, ``weights``, ``checkpoint`` and ``stop`` are its requests."""

    def __init__(self, blob: bytes, cfg: dict):
        if cfg.get("threads") is not None:
            torch.set_num_threads(cfg["threads"])
        learner, replay = pickle.loads(blob)
        self.lock = threading.Lock()
        self.weights = {k: v.detach().to("cpu").clone() for k, v in learner.model.state_dict().items()}
        self.board = torch.full((BOARD_SIZE,), float("nan"), dtype=torch.float64)
        self.board[_B["version"]] = 0.0
        self.board[_B["train_steps"]] = self.board[_B["published_steps"]] = float(learner.steps)
        self.board[_B["stored"]] = 0.0
        self.board[_B["publishing"]:] = 0.0  # and every "inferring"
        self.start_steps = learner.steps
        self.server = LearnerServer(learner, replay, self.weights, self.board, self.lock,
                                    lambda reply, msg: reply.set(msg), cfg)
        self.error: str | None = None
        self.thread = threading.Thread(target=self._train, name="learner-train", daemon=True)
        self.thread.start()

    def _train(self) -> None:
        try:
            self.server._train_loop()
        except BaseException as e:
            self.error = f"the learner's training loop failed: {e!r}"

    def _request(self, kind: str, *args):
        if self.error:
            raise RuntimeError(self.error)
        reply = _Reply()
        self.server.control.put((reply, (kind, 0, args)))
        reply.done.wait()
        status, _, payload = reply.msg
        if status != "ok":
            raise RuntimeError(f"{kind!r} failed in the learner:\n{payload[1]}")
        return payload

    def store(self, sample: Sample) -> int:
        if self.error:
            raise RuntimeError(self.error)
        return self.server._store(sample)

    def stats(self) -> dict:
        if self.error:
            raise RuntimeError(self.error)
        return {**board_stats(self.board), "stored": int(self.board[_B["stored"]]), "start_steps": self.start_steps}

    def weights_since(self, version: int):
        """None if ``version`` is the published one, else (version, the updates they had, the state dict)."""
        with self.lock:
            now = int(self.board[_B["version"]])
            if now == version:
                return None
            return now, int(self.board[_B["published_steps"]]), {k: t.clone() for k, t in self.weights.items()}

    def checkpoint(self, path: str, extra: dict) -> None:
        self._request("checkpoint", path, extra)

    def stop(self) -> None:
        self._request("stop")
        self.thread.join()


class RayOwner:
    """The ``ModelOwner`` interface for a cell actor: inference on its own copy (``learner``), refreshed from the
    ``RayLearner`` when the published version changed; stores paced like ``LearnerClient``'s."""

    def __init__(self, ray, learner_actor, learner: Learner, infer_threads: int | None, updates_per_step: int,
                 train: bool, slack_steps: int = UPDATE_SLACK_STEPS):
        self.ray, self.actor, self.learner, self.infer_threads = ray, learner_actor, learner, infer_threads
        self.updates_per_step, self.train, self.slack_steps = updates_per_step, train, slack_steps
        self.version, self.weights_steps = -1, learner.steps

    def infer(self, color, height, condition):
        fresh = self.ray.get(self.actor.weights_since.remote(self.version))
        if fresh is not None:
            self.version, self.weights_steps, state = fresh
            self.learner.model.load_state_dict(state)
        return self.learner.infer(color, height, condition)

    def store(self, sample: Sample) -> int:
        sid = self.ray.get(self.actor.store.remote(sample))
        n = self.updates_per_step
        while self.train and n:
            st = self.stats()
            if update_budget(st["start_steps"], n, st["stored"]) - st["train_steps"] <= self.slack_steps * n:
                break
            time.sleep(PACE_POLL_S)
        return sid

    def stats(self) -> dict:
        return self.ray.get(self.actor.stats.remote())


class RayCell:
    """One simulated cell as a Ray actor: ``step()`` does the next step of the loop (the last of its ``quota``
    tracks its own landing) and returns (records as dicts, its loop state, whether its quota is done)."""

    def __init__(self, actor: int, settings: RunSettings, learner: Learner, state: dict, quota: int, learner_actor):
        import ray

        torch.set_num_threads(settings.infer_threads)
        self.actor, self.k, self.end = actor, int(state["step"]), int(state["step"]) + quota
        self.owner = RayOwner(ray, learner_actor, learner, settings.infer_threads, settings.updates_per_step,
                              settings.train)
        self.cell_io, self.loop = build_actor_loop(settings, actor, state, self.owner, learner)
        self.acted: dict[int, int] = {}

    def pid(self) -> int:
        """This cell actor's process id."""
        import os

        return os.getpid()

    def step(self, epsilon_step: int) -> tuple[list, dict, bool]:
        loop, k = self.loop, self.k
        if k < self.end:
            dec = loop.decide(k, epsilon_step=epsilon_step)
            self.acted[k] = self.owner.weights_steps
            finished = loop.execute_step(dec, track_now=k == self.end - 1)
            self.k = k = k + 1
        else:
            finished = loop.finish()
        records = finished_records(finished, self.owner, self.actor, self.acted)
        done = k >= self.end and loop.resume_state(k)["step"] == k  # nothing pending
        if done:
            self.cell_io.close()
        return records, loop.resume_state(k), done


def run_ray(settings: RunSettings, learner: Learner, replay: ReplayBuffer, out_dir: Path, steps: int, n_actors: int,
            state: dict, run_extra: dict, address: str, progress=None, snapshot_every: int = 0) -> list[dict]:
    """``run_actors`` on a Ray cluster at ``address`` (see the module docstring); same arguments, but the learner
    and the replay are handed over unstarted: the learner becomes a Ray actor."""
    import json

    ray = import_ray()
    local = address == "local"
    try:
        ray.init(address=None if local else address, include_dashboard=False, log_to_driver=False,
                 **({"num_cpus": max(n_actors + 1, 2)} if local else {}))
    except ConnectionError as e:
        raise ValueError(f"--ray {address}: no Ray cluster to connect to ({e}); start one with `ray start --head`, "
                         f"or use --ray local") from None
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    try:
        cfg = {"train": settings.train, "max_train_steps": None, "threads": settings.threads,
               "updates_per_step": settings.updates_per_step, "publish_every": settings.publish_every}
        here = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)
        gpus = 1 if str(settings.device).startswith("cuda") else 0
        learner_actor = ray.remote(RayLearner).options(
            num_cpus=1, num_gpus=gpus, max_concurrency=LEARNER_CONCURRENCY, scheduling_strategy=here).remote(
            pickle.dumps((learner, replay)), cfg)
        cell_cls = ray.remote(RayCell).options(num_cpus=CELL_CPUS, max_concurrency=1)
        log = DriverLog(out_dir, state, steps, n_actors, settings.checkpoint_every, progress)
        snapshots = Snapshots(out_dir, snapshot_every, last=log.logged)
        restarts = [0] * n_actors
        cells, pending, pids = {}, {}, {}

        def start(a: int) -> None:
            cells[a] = cell_cls.remote(a, settings, learner, log.states[a], log.left(a), learner_actor)
            pids[a] = cells[a].pid.remote()  # answered once the cell is built, before its first step
            pending[cells[a].step.remote(log.logged)] = a

        def write_pids() -> None:  # the cells' process ids, as the local actors' (tests kill one)
            known = {str(b): ray.get(ref) for b, ref in pids.items()}
            (out_dir / "actors.json").write_text(json.dumps(known))

        def checkpoint() -> None:
            ray.get(learner_actor.checkpoint.remote(str(out_dir / "checkpoint.pt"),
                                                    {"run_state": log.run_state(), **run_extra}))
            snapshots.after_checkpoint(log.logged)

        for a in range(n_actors):
            if log.left(a) > 0:
                start(a)
        write_pids()
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            a = pending.pop(ready[0])
            try:
                payload, new_state, done = ray.get(ready[0])
            except ray.exceptions.RayActorError as e:
                restarts[a] += 1
                if restarts[a] > MAX_RESTARTS:
                    print(f"actor {a} died {restarts[a]} times: dropped; {log.left(a)} of its steps are not run "
                          f"({type(e).__name__})", file=sys.stderr)
                    continue
                print(f"actor {a} died ({type(e).__name__}): restarted at its step {log.states[a]['step']}",
                      file=sys.stderr)
                start(a)
                write_pids()
                continue
            if log.add(a, payload, new_state):
                checkpoint()
            if not done:
                pending[cells[a].step.remote(log.logged)] = a
        checkpoint()
        ray.get(learner_actor.stop.remote())
        return log.records
    finally:
        ray.shutdown()
