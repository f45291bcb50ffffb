"""``ModelOwner``: a ``Learner`` and its replay buffer in their own thread, so training continues while the
robot moves. The robot loop talks to it only through messages (infer, store, stats, checkpoint, train),
never through shared mutable state.

PyBullet holds the GIL while it steps, so this thread trains only in what the simulator leaves it (about 3.7
updates per step at width 0.25 on a 2-core fp32 CPU), and every request waits for the update in progress.
``tossingbot.learning.learner_process.LearnerProcess`` (the default, ``RunSettings.learner``) has the same
interface with the learner in its own process; this thread stays for tests and for comparison.

``updates_per_step`` means the same for both owners: N > 0 trains exactly N updates per stored sample on
average (the learner stops at ``steps_at_start + N * stored``; a ``store`` waits while the learner owes more
than ``UPDATE_SLACK_STEPS`` steps' updates; a ``checkpoint`` lets it catch up first), 0 as many as fit.

Test mode's online learning (``RunSettings.test_learning`` "online", the authors' VPG test protocol): ``learn``
runs one update on the sample given (not a replay draw), and ``restore`` puts back the weights, batch-norm
statistics and optimiser state from before the first ``learn``.
"""

from __future__ import annotations

import copy
import queue
import threading
import time
from concurrent.futures import Future

import numpy as np
import torch

from tossingbot.learning.checkpoint_file import save_checkpoint
from tossingbot.learning.learner import Learner
from tossingbot.learning.replay import ReplayBuffer, Sample

#: Steps' worth of updates (x ``updates_per_step``) the learner may owe before a ``store`` waits for it. Three:
#: a learner that keeps pace owes one step's updates just after a store; three leaves room for the slower
#: updates of a busy machine (and the checkpoint's catch-up stays under three steps' updates) while a run of
#: any length still ends within three steps' updates of N x steps.
UPDATE_SLACK_STEPS = 3


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def check_owner_settings(infer_threads: int | None = None, train_threads: int | None = None,
                         updates_per_step: int = 0, slack_steps: int = UPDATE_SLACK_STEPS,
                         max_train_steps: int | None = None) -> None:
    """The settings both model owners take: thread counts >= 1 (or None: torch's), ``updates_per_step`` >= 0
    (updates per stored sample; 0: as many as fit), ``slack_steps`` >= 1 (steps), ``max_train_steps`` >= 0."""
    for name, n in (("infer_threads", infer_threads), ("train_threads", train_threads)):
        if n is not None and (not _is_int(n) or n < 1):
            raise ValueError(f"{name} must be an integer >= 1 (torch threads), got {n!r}")
    if not _is_int(updates_per_step) or updates_per_step < 0:
        raise ValueError(f"updates_per_step must be an integer >= 0 (updates per stored step; 0: as many as fit), "
                         f"got {updates_per_step!r}")
    if not _is_int(slack_steps) or slack_steps < 1:
        raise ValueError(f"slack_steps must be an integer >= 1 (steps), got {slack_steps!r}")
    if max_train_steps is not None and (not _is_int(max_train_steps) or max_train_steps < 0):
        raise ValueError(f"max_train_steps must be an integer >= 0 (updates) or None, got {max_train_steps!r}")


def inference_precision(owner) -> str | None:
    """The arithmetic ``owner`` infers in ("fp32" or "bf16": its ``Learner``'s resolved precision), which a step's
    record keeps (``learner.precision``, since 2026-12-24): ``--precision auto`` resolves by the CPU, and the grasps
    a network chooses depend on the arithmetic (in one 300-step test fp32 and bf16 chose apart from the ninth step
    on, docs/RESULTS.md)."""
    return getattr(getattr(owner, "learner", None), "precision", None)


class ModelOwner:
    """Runs a ``Learner`` and the replay buffer in one thread; the robot loop sends it messages.

    While no request waits, the thread trains on prioritised replay samples (``train=True``), so learning
    proceeds in parallel with robot motion. Every method returns a Future or blocks on one.
    """

    def __init__(self, learner: Learner, replay: ReplayBuffer, train: bool = True, max_train_steps: int | None = None,
                 infer_threads: int | None = None, train_threads: int | None = None, updates_per_step: int = 0,
                 slack_steps: int = UPDATE_SLACK_STEPS):
        """``infer_threads`` / ``train_threads``: torch intra-op threads for inference (the robot waits for it, so
        it may use every core) and for background training (which runs beside the simulator); None keeps
        torch's setting. Only this thread runs torch, so switching them per request is safe.
        ``updates_per_step`` / ``slack_steps``: see the module docstring."""
        check_owner_settings(infer_threads=infer_threads, train_threads=train_threads,
                             updates_per_step=updates_per_step, slack_steps=slack_steps,
                             max_train_steps=max_train_steps)
        self.learner, self.replay, self.train = learner, replay, train
        self.max_train_steps = max_train_steps
        self.infer_threads, self.train_threads = infer_threads, train_threads
        self.updates_per_step, self.slack_steps = updates_per_step, slack_steps
        self._start_steps, self._stored = learner.steps, 0
        # OpenMP thread counts are per thread: torch.set_num_threads elsewhere does not reach this one
        self._q: queue.Queue = queue.Queue()
        self._last_losses: dict = {}
        self._before_learning: dict | None = None  # the learner's state before the first ``learn`` (``restore``)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="model-owner", daemon=True)
        self._thread.start()

    def _call(self, kind: str, *args) -> Future:
        if self._error is not None:
            raise RuntimeError("the model thread failed") from self._error
        fut: Future = Future()
        self._q.put((kind, args, fut))
        return fut

    def infer(self, color, height, condition) -> tuple[np.ndarray, np.ndarray]:
        return self._call("infer", color, height, condition).result()

    def store(self, sample: Sample) -> int:
        """Store ``sample`` (on disk when this returns); with ``updates_per_step`` N > 0, then wait while the
        learner owes more than ``slack_steps`` x N updates."""
        sid = self._call("store", sample).result()
        n = self.updates_per_step
        if self.train and n:
            budget = self._budget()
            while budget - self.learner.steps > self.slack_steps * n:
                if self._error is not None:
                    raise RuntimeError("the model thread failed") from self._error
                time.sleep(0.01)
        return sid

    def stats(self) -> dict:
        return self._call("stats").result()

    def checkpoint(self, path, extra: dict) -> None:
        self._call("checkpoint", path, extra).result()

    def learn(self, sample: Sample) -> dict | None:
        """One update on ``sample`` itself, whatever ``train`` says (test mode's online learning); None, and no
        update, for a sample that carries no loss. The losses, as ``Learner.train_step``'s."""
        return self._call("learn", sample).result()

    def restore(self) -> None:
        """Put back the learner's state from before the first ``learn`` (nothing happens if none ran)."""
        self._call("restore").result()

    def train_now(self, n: int) -> dict:
        """Run ``n`` training steps before answering (deterministic tests)."""
        return self._call("train", n).result()

    def close(self) -> None:
        self._call("stop").result()
        self._thread.join()

    def _budget(self) -> int:
        """The update count ``updates_per_step`` allows so far (capped by ``max_train_steps``)."""
        budget = self._start_steps + self.updates_per_step * self._stored
        return budget if self.max_train_steps is None else min(budget, self.max_train_steps)

    def _train_once(self) -> dict | None:
        if not self.train or len(self.replay) == 0:
            return None
        if self.max_train_steps is not None and self.learner.steps >= self.max_train_steps:
            return None
        s = self.replay.sample()
        out = self.learner.train_step(s)
        self.replay.update_priority(s.id, out["priority"])
        self._last_losses = out
        return out

    def _run(self) -> None:
        self._threads(self.train_threads)
        try:
            while True:
                try:
                    kind, args, fut = self._q.get(timeout=0.0 if self._can_train() else 0.05)
                except queue.Empty:
                    if self._can_train():
                        self._train_once()
                    continue
                if kind == "stop":
                    fut.set_result(None)
                    return
                try:
                    fut.set_result(self._handle(kind, args))
                except Exception as e:  # answer the caller, keep serving
                    fut.set_exception(e)
        except BaseException as e:
            self._error = e
            raise

    def _can_train(self) -> bool:
        return self.train and len(self.replay) > 0 and (
            self.max_train_steps is None or self.learner.steps < self.max_train_steps) and (
            not self.updates_per_step or self.learner.steps < self._budget())

    def _threads(self, n: int | None) -> None:
        if n is not None and torch.get_num_threads() != n:
            torch.set_num_threads(n)

    def _handle(self, kind: str, args):
        if kind == "infer":
            self._threads(self.infer_threads)
            try:
                return self.learner.infer(*args)
            finally:
                self._threads(self.train_threads)
        if kind == "store":
            sid = self.replay.add(args[0])
            self._stored += 1
            return sid
        if kind == "stats":
            return {"train_steps": self.learner.steps, "replay": self.replay.stats(),
                    "torch_threads": torch.get_num_threads(), **self._last_losses}
        if kind == "checkpoint":
            path, extra = args
            while self.updates_per_step and self._can_train():  # catch up: N updates per stored sample
                self._train_once()
            save_checkpoint(path, {**self.learner.state_dict(), **extra})
            return None
        if kind == "learn":
            s = args[0]
            if s.grasp_label is None and not self.learner.throw_trains(s):
                return None
            if self._before_learning is None:
                self._before_learning = copy.deepcopy(self.learner.state_dict())
            out = self.learner.train_step(s)
            self._last_losses = out
            return out
        if kind == "restore":
            if self._before_learning is not None:
                self.learner.load_state_dict(self._before_learning)
            return None
        if kind == "train":
            out = {}
            for _ in range(args[0]):
                out = self._train_once() or out
            return out
        raise ValueError(f"unknown request {kind!r}")
