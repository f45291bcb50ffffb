"""``LearnerProcess``: the ``Learner`` and its replay buffer in their own process, off the simulator's GIL.

PyBullet holds the GIL while it steps, so a training thread beside the simulator gets only what the simulator
leaves it (``tossingbot.learning.owner.ModelOwner``). Here the weights have one owner, a child process (the
"learner"), and the robot loop's process (the "actor") keeps a copy for inference:

- The learner process holds the ``Learner`` (network, optimiser, step count) and the ``ReplayBuffer`` (on disk,
  crash-safe as ever). Its main thread trains continuously on prioritised samples; a second thread reads the
  actor's requests from a pipe and stores samples at once (under a lock with the replay, not with the update),
  so a ``store`` waits for its sample's fsync, never for an SGD update.
- Every ``publish_every`` updates (and whenever it goes idle, and before answering ``train_now`` or
  ``checkpoint``) the learner copies its ``state_dict`` (parameters and batch-norm buffers) into tensors in
  shared memory and increments a version counter beside them, with a ``publishing`` flag on the board meanwhile
  (no inter-process lock: a reader killed mid-copy must not leave one held). Before each inference the actor
  compares the version with that of its copy and, if it changed, copies the weights in (again if the learner
  published meanwhile)
  (about 2.6 MB at width 0.25: a millisecond); inference then runs in the actor, on its own copy, with
  ``infer_threads`` torch threads, and never waits for an update.
- A shared "board" (float64 tensor) carries what ``stats`` reports (updates, the last losses, the replay's
  size), written by the learner after each update and each store: ``stats`` sends no message.

Messages, actor -> learner, over a ``multiprocessing`` pipe: ``store`` (answered once the sample is on disk:
its id), ``checkpoint`` (answered once the file is written), ``train`` (``train_now``: n updates, then the
answer), ``stop``. Answers go back on the same pipe: ``("ok", id, value)``, ``("err", id, (exception,
traceback))`` for a request that failed (the learner keeps serving), or ``("fatal", 0, (exception,
traceback))`` when the training loop itself failed (the learner exits; the actor raises ``LearnerProcessError``
with the learner's traceback at its next call). A learner whose actor died sees the pipe close and exits.

``updates_per_step`` N > 0: the learner trains until it has made N updates per sample stored through it
(``steps_at_start + N * stored``), then waits for the next sample; the actor waits after a ``store`` only while
the learner owes more than ``slack_steps`` x N updates (``UPDATE_SLACK_STEPS`` steps by default), and a
``checkpoint`` first lets the learner catch up, so a checkpoint holds exactly N updates per stored sample.
N = 0: as many updates as fit.

``run --actors N`` links more actors to the same learner (``LearnerProcess.attach``): each actor process gets an
``ActorLink`` (its own pipe, the shared weights and board, its board slot for ``inferring``) and makes a
``LearnerClient`` from it, which has the same interface as this process's; the learner serves every pipe, and
``updates_per_step`` counts the samples stored by all of them (``stored`` on the board).

The process is started with the 'spawn' context (the actor holds a PyBullet client, which must not be forked)
and is a daemon; ``close`` stops it.
"""

from __future__ import annotations

import itertools
import pickle
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.multiprocessing as mp

from tossingbot.learning.learner import Learner
from tossingbot.learning.learner_server import BOARD, BOARD_SIZE, MAX_ACTORS, board_stats, learner_main, update_budget
from tossingbot.learning.learner_server import BOARD_INDEX as _B
from tossingbot.learning.owner import UPDATE_SLACK_STEPS, ModelOwner, check_owner_settings
from tossingbot.learning.replay import ReplayBuffer, Sample

LEARNERS = ("process", "thread")  # RunSettings.learner: LearnerProcess, or ModelOwner's thread
CONTEXT = "spawn"
DEFAULT_PUBLISH_EVERY = 1  # updates between publications of the weights (copying them costs ~1 ms at width 0.25)
START_TIMEOUT_S = 300.0  # s: a spawned learner imports torch and the package first (seconds; more on a busy machine)
STOP_TIMEOUT_S = 60.0  # s: how long ``close`` waits for the learner to finish its update and exit
EXIT_WAIT_S = 5.0  # s: how long a learner that closed its pipe is given to exit before its exit code is read
PUBLISH_POLL_S = 0.001  # s between an actor's tries at copying the weights while the learner publishes them

class LearnerProcessError(RuntimeError):
    """The learner process failed, or died; the message carries its traceback (or its exit code)."""


@dataclass
class ActorLink:
    """What an actor process needs to reach the learner (``LearnerProcess.attach``; picklable when the actor is
    spawned): its own pipe, the shared weights and board, its ``slot`` on the board (0..MAX_ACTORS-1), and
    the learner's pacing (``start_steps``: the learner's updates when it started; the rest as ``LearnerProcess``)."""

    conn: object
    weights: dict
    board: torch.Tensor
    slot: int
    start_steps: int
    train: bool
    updates_per_step: int
    slack_steps: int
    max_train_steps: int | None


class LearnerClient:
    """The ``ModelOwner`` interface (``infer``, ``store``, ``stats``, ``checkpoint``, ``train_now``) over a pipe to
    the learner process, inferring with ``learner`` as its copy of the published weights. ``LearnerProcess`` is the
    client of the process that starts the learner; an actor of ``run --actors N`` makes one from its ``ActorLink``
    (``from_link``). ``slot``: None for the owner, else the actor's board slot."""

    def __init__(self, learner: Learner, conn, weights: dict, board: torch.Tensor, *, slot: int | None = None,
                 start_steps: int = 0, train: bool = True, infer_threads: int | None = None,
                 updates_per_step: int = 0, slack_steps: int = UPDATE_SLACK_STEPS, max_train_steps: int | None = None):
        self.learner, self.train, self.infer_threads = learner, train, infer_threads
        self.updates_per_step, self.slack_steps, self.max_train_steps = updates_per_step, slack_steps, max_train_steps
        self._conn, self._weights, self._board = conn, weights, board
        self._inferring = _B["inferring"] if slot is None else len(BOARD) + slot
        self._start_steps = start_steps
        self._closed, self._error, self._error_raised = False, None, False
        self._ids = itertools.count(1)
        self._version = -1  # of this copy: copied at the first inference
        self.weights_steps = learner.steps  # the updates the copy's weights have had (sample staleness)

    @classmethod
    def from_link(cls, learner: Learner, link: ActorLink, infer_threads: int | None = None) -> LearnerClient:
        return cls(learner, link.conn, link.weights, link.board, slot=link.slot,
                   start_steps=link.start_steps, train=link.train, infer_threads=infer_threads,
                   updates_per_step=link.updates_per_step, slack_steps=link.slack_steps,
                   max_train_steps=link.max_train_steps)

    # ---------------------------------------------------------------- the ModelOwner interface
    def infer(self, color, height, condition) -> tuple[np.ndarray, np.ndarray]:
        """(grasp probability (R, H, W), throwing output (R, H, W)) from this copy of the latest published
        weights, with ``infer_threads`` torch threads; waits for no update. Meanwhile the learner starts no update
        (``inferring`` on the board): the inference has the cores (its threads wait for each other at every layer,
        so a core taken by the learner slows all of them)."""
        self._check()
        self._refresh_weights()
        before = torch.get_num_threads()
        if self.infer_threads is not None and before != self.infer_threads:
            torch.set_num_threads(self.infer_threads)
        self._board[self._inferring] = 1.0
        try:
            return self.learner.infer(color, height, condition)
        finally:
            self._board[self._inferring] = 0.0
            if torch.get_num_threads() != before:
                torch.set_num_threads(before)

    def store(self, sample: Sample) -> int:
        """Store ``sample`` in the replay; returns its id once it is on disk (a kill -9 after this keeps it). With
        ``updates_per_step`` N > 0, then waits while the learner owes more than ``slack_steps`` x N updates (N per
        sample stored by anyone since it started)."""
        sid = self._request("store", sample)
        self._wait_for_learner()
        return sid

    def stats(self) -> dict:
        """Updates so far (``train_steps``), the replay's size and grasp successes, the learner's torch threads,
        the last update's losses and ``weights_version`` (publications so far; this copy is the one its
        last inference used). Read from shared memory: no message, no wait."""
        self._check()
        return board_stats(self._board)

    def checkpoint(self, path, extra: dict) -> None:
        """Write the learner's state and ``extra`` to ``path`` atomically (after the learner has caught up with
        ``updates_per_step``); returns once the file is written."""
        self._request("checkpoint", str(Path(path)), extra)

    def train_now(self, n: int) -> dict:
        """Run ``n`` training updates in the learner before answering (the last one's losses); the weights are
        published before the answer, so the next ``infer`` uses them."""
        return self._request("train", int(n))

    def close(self) -> None:
        """Close this client's pipe (the learner drops it; an actor's closing does not stop the learner)."""
        if not self._closed:
            self._closed = True
            self._conn.close()

    # ---------------------------------------------------------------- the pipe, the weights
    def _refresh_weights(self) -> None:
        """Copy the published weights into this copy's model if their version changed since the last copy. No lock:
        a copy taken while the learner publishes (``publishing`` set, or the version changed across it) is taken
        again, so an actor killed mid-copy leaves nothing held (the learner and the other actors go on)."""
        if int(self._board[_B["version"]]) == self._version:
            return
        with torch.no_grad():
            dst = self.learner.model.state_dict()
            while True:
                version = self._board[_B["version"]].item()
                if self._board[_B["publishing"]].item() == 0.0:
                    published = self._board[_B["published_steps"]].item()
                    for k, t in self._weights.items():
                        dst[k].copy_(t)
                    if self._board[_B["publishing"]].item() == 0.0 and self._board[_B["version"]].item() == version:
                        break
                self._check()  # the learner may have died mid-publication
                time.sleep(PUBLISH_POLL_S)
        self._version = int(version)
        if np.isfinite(published):
            self.weights_steps = int(published)

    def _wait_for_learner(self) -> None:
        """With N = ``updates_per_step`` > 0: wait while the learner owes more than ``slack_steps`` x N updates."""
        n = self.updates_per_step
        if not (self.train and n):
            return
        while True:
            budget = update_budget(self._start_steps, n, int(self._board[_B["stored"]]), self.max_train_steps)
            if budget - int(self._board[_B["train_steps"]]) <= self.slack_steps * n:
                return
            self._check()
            time.sleep(0.01)

    def _request(self, kind: str, *args, timeout: float | None = None, closing: bool = False):
        if self._closed and not closing:
            raise LearnerProcessError(f"the learner process is closed: no {kind!r} request")
        self._check()
        rid = next(self._ids)
        try:
            self._conn.send((kind, rid, args))
        except (BrokenPipeError, ConnectionResetError, EOFError):
            self._check_alive()
            raise
        return self._wait_reply(rid, kind, timeout)

    def _wait_reply(self, rid: int, kind: str, timeout: float | None):
        t_end = None if timeout is None else time.monotonic() + timeout
        while True:
            if self._conn.poll(0.05):
                status, mrid, payload = self._recv()
                if status == "fatal":
                    self._fail(payload)
                if mrid != rid:
                    raise LearnerProcessError(f"the learner answered request {mrid}, expected {rid} ({kind!r})")
                if status == "err":
                    exc, tb = payload
                    remote = LearnerProcessError(f"{kind!r} failed in the learner process:\n{tb}")
                    if exc is None:
                        raise remote
                    raise exc from remote
                return payload
            self._check_alive()
            if t_end is not None and time.monotonic() > t_end:
                raise LearnerProcessError(f"the learner process did not answer {kind!r} within {timeout:.0f} s")

    def _check(self) -> None:
        """Raise the learner's failure, if it reported one or died."""
        if self._error is not None:
            self._error_raised = True
            raise self._error
        while self._conn.poll(0):  # only a fatal report arrives unasked: every request waits for its answer
            status, _, payload = self._recv()
            if status == "fatal":
                self._fail(payload)
        self._check_alive()

    def _recv(self):
        """The learner's next message; a closed pipe (the learner is gone) raises ``LearnerProcessError``."""
        try:
            return self._conn.recv()
        except (EOFError, OSError):
            self._error = LearnerProcessError(f"the learner process closed its pipe{self._exit_note()}")
            self._error_raised = True
            raise self._error from None

    def _exit_note(self) -> str:
        return ""

    def _check_alive(self) -> None:
        if self._error is not None:
            self._error_raised = True
            raise self._error

    def _fail(self, payload) -> None:
        exc, tb = payload
        last = tb.strip().splitlines()[-1] if tb.strip() else repr(exc)
        self._error = LearnerProcessError(f"the learner process failed: {last}\n{tb}")
        self._error_raised = True
        raise self._error


class LearnerProcess(LearnerClient):
    """The ``ModelOwner`` interface (``infer``, ``store``, ``stats``, ``checkpoint``, ``train_now``, ``close``) with
    the learner in a child process; see the module docstring.

    ``learner`` and ``replay`` are sent to the child by value (``learner.prepare`` must be picklable: a
    module-level function or a ``functools.partial``); the actor keeps ``learner`` only as its inference copy
    and must not use ``replay`` any more. ``train``: train in the background at all; ``max_train_steps``: stop
    training at this many updates (tests); ``infer_threads`` / ``train_threads``: torch threads of the actor's
    inference and of the learner process (None: torch's default); ``updates_per_step``: N > 0 updates per stored
    sample, 0 as many as fit; ``publish_every``: updates between weight publications (>= 1); ``slack_steps``:
    how many steps' updates the learner may owe before a ``store`` waits; ``nice``: the learner process lowers its
    CPU priority by this much (``os.nice``, 0..19) when it starts, so that it trains on the CPU time the robot's
    process leaves (on a 2-core machine the simulator and the inference come first; with ``updates_per_step`` N
    the robot waits for it only past the slack). ``attach(slot)`` links one more actor (``run --actors N``).
    """

    def __init__(self, learner: Learner, replay: ReplayBuffer, train: bool = True, max_train_steps: int | None = None,
                 infer_threads: int | None = None, train_threads: int | None = None, updates_per_step: int = 0,
                 publish_every: int = DEFAULT_PUBLISH_EVERY, slack_steps: int = UPDATE_SLACK_STEPS,
                 start_timeout: float = START_TIMEOUT_S, nice: int = 0):
        check_owner_settings(infer_threads=infer_threads, train_threads=train_threads,
                             updates_per_step=updates_per_step, slack_steps=slack_steps,
                             max_train_steps=max_train_steps)
        if isinstance(publish_every, bool) or not isinstance(publish_every, int) or publish_every < 1:
            raise ValueError(f"publish_every must be an integer >= 1 (updates), got {publish_every!r}")
        check_nice(nice)
        self.train_threads, self.publish_every = train_threads, publish_every
        try:
            blob = pickle.dumps((learner, replay))  # by value: the child's tensors are its own, not the actor's
        except (pickle.PicklingError, AttributeError, TypeError) as e:
            raise ValueError(f"the learner process needs a picklable learner and replay (learner.prepare: a "
                             f"module-level function or functools.partial, got {learner.prepare!r}): {e}") from e
        ctx = mp.get_context(CONTEXT)
        self._ctx = ctx
        weights = {k: torch.empty_like(v, device="cpu").copy_(v).share_memory_()
                   for k, v in learner.model.state_dict().items()}
        board = torch.full((BOARD_SIZE,), float("nan"), dtype=torch.float64).share_memory_()
        board[_B["version"]] = 0.0
        board[_B["train_steps"]] = float(learner.steps)
        board[_B["published_steps"]] = float(learner.steps)
        board[_B["stored"]] = 0.0
        board[_B["publishing"]:] = 0.0  # and every "inferring"
        conn, child_conn = ctx.Pipe(duplex=True)
        super().__init__(learner, conn, weights, board, start_steps=learner.steps, train=train,
                         infer_threads=infer_threads, updates_per_step=updates_per_step, slack_steps=slack_steps,
                         max_train_steps=max_train_steps)
        self._version = 0  # the copy is the weights published at the start
        cfg = {"train": train, "max_train_steps": max_train_steps, "threads": train_threads,
               "updates_per_step": updates_per_step, "publish_every": publish_every, "nice": nice}
        self._proc = ctx.Process(target=learner_main, name="learner",
                                 args=(child_conn, blob, weights, board, cfg), daemon=True)
        self._proc.start()
        child_conn.close()
        try:
            self._wait_reply(0, "start", timeout=start_timeout)
        except BaseException:
            self._closed = True
            self._proc.terminate()
            self._proc.join(timeout=STOP_TIMEOUT_S)
            self._conn.close()
            raise

    @property
    def pid(self) -> int | None:
        """The learner process's id."""
        return self._proc.pid

    def attach(self, slot: int) -> ActorLink:
        """A pipe to the learner for one more actor (board slot ``slot``, 0..MAX_ACTORS-1): the learner serves it
        beside this one until it closes. The link is handed to the actor's process when it is spawned."""
        if not 0 <= slot < MAX_ACTORS:
            raise ValueError(f"actor slot {slot} is outside 0..{MAX_ACTORS - 1}")
        mine, theirs = self._ctx.Pipe(duplex=True)
        self._request("attach", mine)
        mine.close()  # the learner holds its own duplicate now
        self._board[len(BOARD) + slot] = 0.0
        return ActorLink(theirs, self._weights, self._board, slot, self._start_steps, self.train,
                         self.updates_per_step, self.slack_steps, self.max_train_steps)

    def detach(self, slot: int) -> None:
        """An actor of board slot ``slot`` died: clear its ``inferring`` (it may have died inferring, and while one
        is set the learner starts no update). Its pipe the learner drops by itself when it sees it close."""
        if not 0 <= slot < MAX_ACTORS:
            raise ValueError(f"actor slot {slot} is outside 0..{MAX_ACTORS - 1}")
        self._board[len(BOARD) + slot] = 0.0

    def close(self) -> None:
        """Stop the learner (after its update in progress) and wait for it to exit; raises the learner's error if
        it failed and no call has raised it yet."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._error is None and self._proc.is_alive():
                try:
                    self._request("stop", timeout=STOP_TIMEOUT_S, closing=True)
                except LearnerProcessError:
                    pass  # it failed meanwhile: raised below unless already raised
        finally:
            self._proc.join(timeout=STOP_TIMEOUT_S)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(timeout=STOP_TIMEOUT_S)
            self._conn.close()
        if self._error is not None and not self._error_raised:
            self._error_raised = True
            raise self._error

    def _exit_note(self) -> str:
        self._proc.join(timeout=EXIT_WAIT_S)  # it closed its end: it is exiting
        return f" (exit code {self._proc.exitcode})"

    def _check_alive(self) -> None:
        if self._error is None and not self._proc.is_alive():
            while self._conn.poll(0):  # its last words, if it said any
                status, _, payload = self._recv()
                if status == "fatal":
                    self._fail(payload)
            self._error = LearnerProcessError(f"the learner process exited (exit code {self._proc.exitcode})")
        super()._check_alive()


def check_nice(nice: int) -> None:
    """``nice`` (the learner process's CPU priority offset) must be an integer in 0..19."""
    if isinstance(nice, bool) or not isinstance(nice, int) or not 0 <= nice <= 19:
        raise ValueError(f"nice must be an integer in 0..19 (os.nice), got {nice!r}")


def build_owner(kind: str, learner: Learner, replay: ReplayBuffer, *, train: bool = True,
                infer_threads: int | None = None, train_threads: int | None = None, updates_per_step: int = 0,
                publish_every: int = DEFAULT_PUBLISH_EVERY, nice: int = 0) -> LearnerProcess | ModelOwner:
    """The model owner ``kind`` names (``LEARNERS``): "process" (``LearnerProcess``) or "thread" (``ModelOwner``);
    the other arguments as theirs (``publish_every`` and ``nice`` are the process's only)."""
    if kind == "process":
        return LearnerProcess(learner, replay, train=train, infer_threads=infer_threads, train_threads=train_threads,
                              updates_per_step=updates_per_step, publish_every=publish_every, nice=nice)
    if kind == "thread":
        return ModelOwner(learner, replay, train=train, infer_threads=infer_threads, train_threads=train_threads,
                          updates_per_step=updates_per_step)
    raise ValueError(f"learner must be one of {LEARNERS}, got {kind!r}")
