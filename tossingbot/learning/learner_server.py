"""The learner's side of ``tossingbot.learning.learner_process.LearnerProcess`` (whose docstring describes the
protocol): ``learner_main``, the spawned process's entry point, and ``LearnerServer``, its state (the ``Learner``,
the replay, the weights it publishes to shared memory) and request loop; the shared board's layout (``BOARD``).

The server reads the pipe of the process that started it (the owner) and, for ``run --actors N``, the pipes of
the actors it is handed (``attach``: each actor a client of its own, ``tossingbot.learning.learner_process.
LearnerClient``). Each request is answered on the pipe it came on. The owner's pipe closing stops the learner; an
actor's closing (the actor died or finished) only drops that pipe.
"""

from __future__ import annotations

import collections
import math
import os
import pickle
import queue
import threading
import time
import traceback
from multiprocessing.connection import wait as wait_for_pipes

import torch

from tossingbot.learning.checkpoint_file import save_checkpoint
from tossingbot.learning.learner import Learner
from tossingbot.learning.replay import ReplayBuffer, Sample

# Slots of the shared board (float64): NaN = no value yet. stored: samples stored since the learner started;
# published_steps: the updates the published weights have had; publishing: 1 while the learner writes the shared
# weights (a reader's copy taken meanwhile, or across a change of version, is taken again: no lock that a killed
# reader could leave held); inferring: 1 while the owner infers (no update starts then).
BOARD = ("version", "train_steps", "loss", "loss_grasp", "loss_throw", "replay_size", "grasp_successes", "threads",
         "stored", "published_steps", "publishing", "inferring")
MAX_ACTORS = 64  # slots after BOARD, one per actor: actor a's "inferring" is board[len(BOARD) + a]
BOARD_SIZE = len(BOARD) + MAX_ACTORS
YIELD_POLL_S = 0.005  # s between the learner's looks at "inferring" while the actor infers
BOARD_INDEX = {name: k for k, name in enumerate(BOARD)}
LOSSES = ("loss", "loss_grasp", "loss_throw")


def board_stats(board: torch.Tensor) -> dict:
    """What the board says (the ``ModelOwner.stats`` dict): updates so far (``train_steps``), the replay's size and
    grasp successes, the learner's torch threads, ``weights_version`` and the last update's losses."""
    b = board.tolist()
    out = {"train_steps": int(b[BOARD_INDEX["train_steps"]]),
           "replay": {"size": int(b[BOARD_INDEX["replay_size"]]),
                      "grasp_successes": int(b[BOARD_INDEX["grasp_successes"]])},
           "torch_threads": int(b[BOARD_INDEX["threads"]]), "weights_version": int(b[BOARD_INDEX["version"]])}
    out.update({k: b[BOARD_INDEX[k]] for k in LOSSES if math.isfinite(b[BOARD_INDEX[k]])})
    return out


def update_budget(start_steps: int, updates_per_step: int, stored: int, max_train_steps: int | None = None) -> int:
    """The updates the learner owes in all with ``updates_per_step`` N > 0: N per sample stored since it started
    at ``start_steps`` updates, capped at ``max_train_steps``."""
    budget = start_steps + updates_per_step * stored
    return budget if max_train_steps is None else min(budget, max_train_steps)


def learner_main(conn, blob: bytes, weights: dict, board: torch.Tensor, cfg: dict) -> None:
    """The child's entry point: unpickle the learner and replay, serve requests, train until told to stop."""
    send = Sender()
    send.add(conn)
    try:
        if cfg.get("nice"):
            os.nice(cfg["nice"])
        if cfg["threads"] is not None:
            torch.set_num_threads(cfg["threads"])
        learner, replay = pickle.loads(blob)
        server = LearnerServer(learner, replay, weights, board, threading.Lock(), send, cfg)
    except BaseException as e:
        send.all(("fatal", 0, exc_payload(e)))
        raise SystemExit(1) from None
    server.run(conn)


class Sender:
    """Sends on the pipes the server serves, one message at a time per pipe (the reader and the trainer both
    answer)."""

    def __init__(self):
        self.locks: dict = {}
        self._lock = threading.Lock()

    def add(self, conn) -> None:
        with self._lock:
            self.locks[conn] = threading.Lock()

    def drop(self, conn) -> None:
        with self._lock:
            self.locks.pop(conn, None)

    def __call__(self, conn, msg) -> None:
        lock = self.locks.get(conn)
        if lock is None:
            return  # that actor is gone
        with lock:
            try:
                conn.send(msg)
            except (BrokenPipeError, ConnectionResetError, EOFError, OSError):
                pass  # it is gone: its pipe is dropped when the reader sees it close

    def all(self, msg) -> None:
        for conn in list(self.locks):
            self(conn, msg)


def exc_payload(e: BaseException) -> tuple[BaseException | None, str]:
    """(the exception if it pickles, else None; its formatted traceback)."""
    tb = "".join(traceback.format_exception(type(e), e, e.__traceback__))
    try:
        pickle.loads(pickle.dumps(e))  # the actor must be able to rebuild it
    except Exception:
        return None, tb
    return e, tb


class LearnerServer:
    """The learner process's state: the Learner, the replay, the publication of the weights, the request loop.
    ``lock``: a lock of this process's threads (the request reader's and the trainer's board writes and
    publications); readers in other processes copy the weights without it (``publishing`` on the board)."""

    def __init__(self, learner: Learner, replay: ReplayBuffer, weights: dict, board: torch.Tensor, lock, send,
                 cfg: dict):
        self.learner, self.replay, self.weights, self.board, self.lock, self.send = (
            learner, replay, weights, board, lock, send)
        self.train, self.max_train_steps = cfg["train"], cfg["max_train_steps"]
        self.updates_per_step, self.publish_every = cfg["updates_per_step"], cfg["publish_every"]
        self.start_steps, self.stored, self.unpublished = learner.steps, 0, 0
        self.replay_lock = threading.Lock()  # the reader thread's stores against the trainer's sample/priority
        self.control: queue.Queue = queue.Queue()  # (pipe, request) for the training thread, in arrival order
        with self.lock:
            self.board[BOARD_INDEX["threads"]] = float(torch.get_num_threads())
            self._board_replay()

    # ---------------------------------------------------------------- threads
    def run(self, conn) -> None:
        reader = threading.Thread(target=self._read, args=(conn,), name="learner-requests", daemon=True)
        reader.start()
        self.send(conn, ("ok", 0, None))  # started
        try:
            self._train_loop()
        except BaseException as e:
            self._fatal(e)
            raise SystemExit(1) from None

    def _read(self, owner) -> None:
        """Read requests from the owner's pipe and the actors'; stores are served here at once, the rest queued for
        the training thread; ``attach`` (the owner's) adds an actor's pipe."""
        pipes = [owner]
        try:
            while True:
                for conn in wait_for_pipes(pipes):
                    try:
                        kind, rid, args = conn.recv()
                    except (EOFError, OSError):
                        if conn is owner:  # the owner is gone: stop
                            self.control.put((owner, ("stop", None, ())))
                            return
                        pipes.remove(conn)  # an actor is gone
                        self.send.drop(conn)
                        continue
                    if kind == "store":
                        try:
                            self.send(conn, ("ok", rid, self._store(*args)))
                        except Exception as e:  # answer the caller, keep serving
                            self.send(conn, ("err", rid, exc_payload(e)))
                    elif kind == "attach" and conn is owner:
                        pipes.append(args[0])
                        self.send.add(args[0])
                        self.send(conn, ("ok", rid, None))
                    elif kind == "stop" and conn is not owner:
                        self.send(conn, ("err", rid, exc_payload(ValueError("only the owner stops the learner"))))
                    else:
                        self.control.put((conn, (kind, rid, args)))
                        if kind == "stop":
                            return
        except BaseException as e:
            self._fatal(e)
            self.control.put((owner, ("stop", None, ())))

    def _train_loop(self) -> None:
        pending: collections.deque = collections.deque()
        while True:
            try:
                while True:
                    pending.append(self.control.get_nowait())
            except queue.Empty:
                pass
            if pending and not (pending[0][1][0] == "checkpoint" and self.updates_per_step and self._can_train()):
                conn, (kind, rid, args) = pending.popleft()
                if kind == "stop":
                    self._publish_if_needed()
                    if rid is not None:
                        self.send(conn, ("ok", rid, None))
                    return
                try:
                    value = self._handle(kind, args)
                except Exception as e:  # answer the caller, keep serving
                    self.send(conn, ("err", rid, exc_payload(e)))
                else:
                    self.send(conn, ("ok", rid, value))
                continue
            if self._can_train():
                if (self.board[BOARD_INDEX["inferring"]:] > 0).any():  # an actor infers: leave it the cores
                    time.sleep(YIELD_POLL_S)
                    continue
                self._train_once()
                continue
            self._publish_if_needed()
            if not pending:
                try:
                    pending.append(self.control.get(timeout=0.05))
                except queue.Empty:
                    pass

    def _fatal(self, e: BaseException) -> None:
        try:
            self.send.all(("fatal", 0, exc_payload(e)))
        except Exception:
            pass  # the actors are gone

    # ---------------------------------------------------------------- work
    def _store(self, sample: Sample) -> int:
        with self.replay_lock:
            sid = self.replay.add(sample)
            self.stored += 1
            with self.lock:
                self._board_replay()
                self.board[BOARD_INDEX["stored"]] = float(self.stored)
        return sid

    def _board_replay(self) -> None:
        st = self.replay.stats()
        self.board[BOARD_INDEX["replay_size"]] = float(st["size"])
        self.board[BOARD_INDEX["grasp_successes"]] = float(st["grasp_successes"])

    def _can_train(self) -> bool:
        steps = self.learner.steps
        return (self.train and len(self.replay) > 0
                and (self.max_train_steps is None or steps < self.max_train_steps)
                and (not self.updates_per_step
                     or steps < update_budget(self.start_steps, self.updates_per_step, self.stored)))

    def _train_once(self) -> dict | None:
        if not self.train or len(self.replay) == 0:
            return None
        if self.max_train_steps is not None and self.learner.steps >= self.max_train_steps:
            return None
        with self.replay_lock:
            s = self.replay.sample()
        out = self.learner.train_step(s)
        with self.replay_lock:
            self.replay.update_priority(s.id, out["priority"])
        self.unpublished += 1
        with self.lock:
            self.board[BOARD_INDEX["train_steps"]] = float(self.learner.steps)
            for k in LOSSES:
                self.board[BOARD_INDEX[k]] = float(out[k])
        if self.unpublished >= self.publish_every:
            self._publish()
        return out

    def _publish(self) -> None:
        """Copy the weights into shared memory and increment the version, with ``publishing`` set meanwhile (a
        reader that sees it, or sees the version change across its copy, copies again)."""
        state = self.learner.model.state_dict()
        with self.lock, torch.no_grad():
            self.board[BOARD_INDEX["publishing"]] = 1.0
            for k, t in self.weights.items():
                t.copy_(state[k])
            self.board[BOARD_INDEX["version"]] += 1.0
            self.board[BOARD_INDEX["published_steps"]] = float(self.learner.steps)
            self.board[BOARD_INDEX["publishing"]] = 0.0
        self.unpublished = 0

    def _publish_if_needed(self) -> None:
        if self.unpublished:
            self._publish()

    def _handle(self, kind: str, args):
        if kind == "checkpoint":
            path, extra = args
            save_checkpoint(path, {**self.learner.state_dict(), **extra})
            self._publish_if_needed()
            return None
        if kind == "train":
            out: dict = {}
            for _ in range(args[0]):
                out = self._train_once() or out
            self._publish_if_needed()
            return out
        raise ValueError(f"unknown request {kind!r} (known: store, checkpoint, train, stop)")
