"""Training (Sec. VI): L = L_g + w L_t through the executed pixel only, SGD with momentum.

``Learner`` owns the network and its optimiser; ``ModelOwner`` runs a Learner in its own thread so
training continues while the robot moves: the robot loop talks to it only through messages (infer,
store, stats, checkpoint), never through shared mutable state.

Loss at the executed grasp (rotation r, pixel i, j):
- L_g: binary cross-entropy of the grasp success probability against the grasp label y (throw success
  by default, Sec. VI option 2; or the fingertip-width check, option 1).
- L_t: Huber loss (delta = 1) of the throwing head's output against the throw label, weighted by w.
  The paper writes L = L_g + y_i L_t. ``throw_loss="grasp-label"`` (default) is that equation as
  written, w = y_i: with grasps supervised by throws, only throws that hit their box train the throwing
  head; misses (most of them objects that slipped or tumbled and landed far short, whose labels are
  outliers of +0.6 m/s) teach grasping only. ``throw_loss="all"`` (the default before session 5) gives
  every throw whose landing was observed w = 1, reading the paper's "regardless of where the object
  lands" as a throw loss for misses too; a head trained so learns the mean of hits and outliers and throws
  good grasps about 0.2 m/s too fast (docs/RESULTS.md). With ``grasp_label="gripper"`` the two agree.
Optimiser: SGD, learning rate 1e-4, momentum 0.9, weight decay 2e-5 (the paper's 2^-5 read as 2e-5, as in
the authors' earlier code).
"""

from __future__ import annotations

import os
import queue
import threading
from concurrent.futures import Future
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from tossingbot.learning.replay import ReplayBuffer, Sample

CHECKPOINT_VERSION = 1


PRECISIONS = ("auto", "fp32", "bf16")
THROW_LOSSES = ("all", "grasp-label")


def native_bf16(device: str | torch.device) -> bool:
    """True on a CPU with native bfloat16 arithmetic (AVX512-BF16 or AMX), where bf16 autocast runs the
    network about 3.5x faster than fp32 (docs/BENCHMARKS.md); elsewhere bf16 would be emulated and slower."""
    dev = torch.device(device)
    return dev.type == "cpu" and bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())


def resolve_precision(precision: str, device: str | torch.device) -> str:
    """"auto": bf16 on a CPU with native bf16, else fp32 (CUDA keeps the paper's fp32)."""
    if precision == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    return precision


def check_huber_delta(delta: float) -> None:
    """The Huber loss's delta (m/s) must be finite and > 0."""
    if isinstance(delta, bool) or not isinstance(delta, (int, float)) or not (np.isfinite(delta) and delta > 0):
        raise ValueError(f"huber_delta must be a finite speed > 0 m/s, got {delta!r}")


@dataclass(frozen=True)
class TrainerConfig:
    """Optimiser and loss settings (the paper's values)."""

    lr: float = 1e-4
    momentum: float = 0.9
    weight_decay: float = 2e-5
    huber_delta: float = 1.0  # m/s: errors beyond it weigh linearly (a label that far off pulls no harder)
    grasp_label: str = "throw"  # "throw" (Sec. VI option 2, default) or "gripper" (option 1)
    throw_loss: str = "grasp-label"  # throws carrying L_t: "grasp-label" (w = y_i, the paper's equation) or "all"
    replay_alpha: float = 0.7
    precision: str = "auto"  # "fp32", "bf16" (autocast; fp32 weights and optimiser) or "auto" (see resolve_precision)

    def __post_init__(self) -> None:
        if self.grasp_label not in ("throw", "gripper"):
            raise ValueError(f"grasp_label must be 'throw' or 'gripper', got {self.grasp_label!r}")
        if self.throw_loss not in THROW_LOSSES:
            raise ValueError(f"throw_loss must be one of {THROW_LOSSES}, got {self.throw_loss!r}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {self.precision!r}")
        for k in ("lr", "momentum", "weight_decay"):
            v = getattr(self, k)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"TrainerConfig.{k} must be finite and >= 0, got {v!r}")
        check_huber_delta(self.huber_delta)


class Learner:
    """The network, its optimiser and the loss. ``prepare`` turns a stored heightmap into network input."""

    def __init__(self, model: torch.nn.Module, prepare, cfg: TrainerConfig = TrainerConfig(),
                 device: str = "cpu"):
        self.model = model.to(device)
        self.prepare = prepare  # (color_hm, height_hm) -> float32 (4, H, W) numpy
        self.cfg = cfg
        self.device = device
        self.opt = torch.optim.SGD(self.model.parameters(), lr=cfg.lr, momentum=cfg.momentum,
                                   weight_decay=cfg.weight_decay)
        self.steps = 0
        self.precision = resolve_precision(cfg.precision, device)
        if self.precision == "bf16":  # oneDNN's bf16 kernels want channels-last activations
            self.model = self.model.to(memory_format=torch.channels_last)

    def _autocast(self):
        """bf16 autocast for the forward pass (weights, gradients and the optimiser stay fp32)."""
        return torch.autocast(torch.device(self.device).type, dtype=torch.bfloat16, enabled=self.precision == "bf16")

    def _input(self, color: np.ndarray, height: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(self.prepare(color, height))).to(self.device)

    @torch.no_grad()
    def infer(self, color: np.ndarray, height: np.ndarray, condition: float) -> tuple[np.ndarray, np.ndarray]:
        """(grasp probability (R, H, W), throwing output (R, H, W)) over all rotations."""
        self.model.eval()
        with self._autocast():
            g, t = self.model(self._input(color, height), float(condition))
        return g.float().cpu().numpy(), t.float().cpu().numpy()

    def losses(self, s: Sample) -> tuple[torch.Tensor, float, float]:
        """(total loss tensor, L_g, L_t) at the executed pixel of sample ``s``."""
        with self._autocast():
            logits, throw = self.model.forward_rotation(self._input(s.color, s.height), float(s.condition), s.rotation)
        logits, throw = logits.float(), throw.float()
        lg = F.cross_entropy(logits[:, s.row, s.col].unsqueeze(0),
                             torch.tensor([int(s.grasp_label)], device=self.device))
        total = lg
        lt_val = 0.0
        if s.throw_label is not None and (self.cfg.throw_loss == "all" or int(s.grasp_label) == 1):
            lt = F.huber_loss(throw[s.row, s.col], torch.tensor(float(s.throw_label), device=self.device),
                              delta=self.cfg.huber_delta)
            total = total + lt
            lt_val = float(lt.detach())
        return total, float(lg.detach()), lt_val

    def throw_regression_step(self, color: np.ndarray, height: np.ndarray, rotation: int, conditions: np.ndarray,
                              rows: np.ndarray, cols: np.ndarray, targets: np.ndarray) -> float:
        """One optimiser step regressing the throwing head on one heightmap and rotation (Regression-PoP's
        pre-training): ``conditions`` (B,) are the conditioning scalars (d, m), ``targets`` (B,) the outputs
        wanted for them (m/s) at every pixel ``(rows[k], cols[k])`` (K,). Loss: the mean Huber loss over the
        B x K outputs; the grasping head gets no gradient (the shared perception module does). Returns the loss."""
        self.model.train()
        self.opt.zero_grad(set_to_none=True)
        b = len(conditions)
        x = self._input(color, height).unsqueeze(0).expand(b, -1, -1, -1)
        cond = torch.as_tensor(np.asarray(conditions, dtype=np.float32), device=self.device)
        with self._autocast():
            throw = self.model.forward_rotation(x, cond, rotation).throw
        out = throw.float()[:, torch.as_tensor(rows, device=self.device), torch.as_tensor(cols, device=self.device)]
        want = torch.as_tensor(np.asarray(targets, dtype=np.float32), device=self.device)[:, None].expand_as(out)
        loss = F.huber_loss(out, want, delta=self.cfg.huber_delta)
        loss.backward()
        self.opt.step()
        return float(loss.detach())

    def train_step(self, s: Sample) -> dict:
        self.model.train()
        self.opt.zero_grad(set_to_none=True)
        total, lg, lt = self.losses(s)
        total.backward()
        self.opt.step()
        self.steps += 1
        return {"loss": float(total.detach()), "loss_grasp": lg, "loss_throw": lt}

    def state_dict(self) -> dict:
        return {"version": CHECKPOINT_VERSION, "model": self.model.state_dict(), "optimizer": self.opt.state_dict(),
                "train_steps": self.steps, "trainer_config": asdict(self.cfg)}

    def load_state_dict(self, state: dict) -> None:
        if state.get("version") != CHECKPOINT_VERSION:
            raise ValueError(f"checkpoint version {state.get('version')} != {CHECKPOINT_VERSION}")
        self.model.load_state_dict(state["model"])
        if "optimizer" in state:  # shipped weights (tossingbot.learning.pretrained) carry none: a fresh optimiser
            self.opt.load_state_dict(state["optimizer"])
        self.steps = int(state["train_steps"])


def save_checkpoint(path: str | Path, state: dict) -> None:
    """Write atomically: a crash leaves either the old or the new checkpoint, never half of one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(state, tmp)
    with open(tmp, "rb") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_checkpoint(path: str | Path, device: str = "cpu") -> dict:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    try:
        return torch.load(path, map_location=device, weights_only=False)
    except Exception as e:  # torch raises several types for a corrupt file
        raise ValueError(f"checkpoint {path} cannot be read: {e}") from None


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
