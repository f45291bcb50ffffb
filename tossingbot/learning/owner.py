"""``ModelOwner``: a ``Learner`` and its replay buffer in their own thread, so training continues while the
robot moves. The robot loop talks to it only through messages (infer, store, stats, checkpoint, train),
never through shared mutable state.
"""

from __future__ import annotations

import queue
import threading
from concurrent.futures import Future

import numpy as np
import torch

from tossingbot.learning.checkpoint_file import save_checkpoint
from tossingbot.learning.learner import Learner
from tossingbot.learning.replay import ReplayBuffer, Sample


class ModelOwner:
    """Runs a ``Learner`` and the replay buffer in one thread; the robot loop sends it messages.

    While no request waits, the thread trains on prioritised replay samples (``train=True``), so learning
    proceeds in parallel with robot motion. Every method returns a Future or blocks on one.
    """

    def __init__(self, learner: Learner, replay: ReplayBuffer, train: bool = True, max_train_steps: int | None = None,
                 infer_threads: int | None = None, train_threads: int | None = None):
        """``infer_threads`` / ``train_threads``: torch intra-op threads for inference (the robot waits for it, so
        it may use every core) and for background training (which runs beside the simulator); None keeps
        torch's setting. Only this thread runs torch, so switching them per request is safe."""
        self.learner, self.replay, self.train = learner, replay, train
        self.max_train_steps = max_train_steps
        for name, n in (("infer_threads", infer_threads), ("train_threads", train_threads)):
            if n is not None and n < 1:
                raise ValueError(f"{name} must be >= 1, got {n}")
        self.infer_threads, self.train_threads = infer_threads, train_threads
        # OpenMP thread counts are per thread: torch.set_num_threads elsewhere does not reach this one
        self._q: queue.Queue = queue.Queue()
        self._last_losses: dict = {}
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
        return self._call("store", sample).result()

    def stats(self) -> dict:
        return self._call("stats").result()

    def checkpoint(self, path, extra: dict) -> None:
        self._call("checkpoint", path, extra).result()

    def train_now(self, n: int) -> dict:
        """Run ``n`` training steps before answering (deterministic tests and the paper's 1:1 schedule)."""
        return self._call("train", n).result()

    def close(self) -> None:
        self._call("stop").result()
        self._thread.join()

    def _train_once(self) -> dict | None:
        if not self.train or len(self.replay) == 0:
            return None
        if self.max_train_steps is not None and self.learner.steps >= self.max_train_steps:
            return None
        s = self.replay.sample()
        out = self.learner.train_step(s)
        self.replay.update_priority(s.id, out["loss"])
        self._last_losses = out
        return out

    def _run(self) -> None:
        self._threads(self.train_threads)
        try:
            while True:
                try:
                    kind, args, fut = self._q.get(timeout=0.0 if self._can_train() else 0.05)
                except queue.Empty:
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
            self.max_train_steps is None or self.learner.steps < self.max_train_steps)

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
            return self.replay.add(args[0])
        if kind == "stats":
            return {"train_steps": self.learner.steps, "replay": self.replay.stats(),
                    "torch_threads": torch.get_num_threads(), **self._last_losses}
        if kind == "checkpoint":
            path, extra = args
            save_checkpoint(path, {**self.learner.state_dict(), **extra})
            return None
        if kind == "train":
            out = {}
            for _ in range(args[0]):
                out = self._train_once() or out
            return out
        raise ValueError(f"unknown request {kind!r}")
