"""Training (Sec. VI): L = L_g + w L_t through the executed pixel only, SGD with momentum.

``Learner`` owns the network and its optimiser (``tossingbot.learning.owner.ModelOwner`` runs one in its own
thread beside the robot; ``tossingbot.learning.checkpoint_file`` writes and reads its state).

Loss at the executed grasp (rotation r, pixel i, j):
- L_g: binary cross-entropy of the grasp success probability against the grasp label y (throw success
  by default, Sec. VI option 2; or the fingertip-width check, option 1).
- L_t: Huber loss (delta ``huber_delta``, 1 m/s by default) of the throwing head's output against the throw
  label (m/s), weighted by w. The paper writes L = L_g + y_i L_t. ``throw_loss="grasp-label"`` (default) is
  that equation as written, w = y_i: with grasps supervised by throws, only throws that hit their box train
  the throwing head; misses (most of them objects that slipped or tumbled and landed far short, whose labels
  are outliers of +0.6 m/s) teach grasping only. ``throw_loss="all"`` (what runs made before 2026-12-13
  trained with, and what a run.json without the setting resumes with) gives every throw whose landing was
  observed w = 1, reading the paper's "regardless of where the object lands" as a throw loss for misses
  too; a head trained so learns the mean of hits and outliers and throws good grasps about 0.2 m/s too fast
  (docs/RESULTS.md). With ``grasp_label="gripper"`` the two agree. A sample without a throw label (the
  landing was not seen, or the method trains no throw: Physics-only) carries L_g only.
Optimiser: SGD, learning rate 1e-4, momentum 0.9, weight decay 2e-5 (the paper's 2^-5 read as 2e-5, as in
the authors' earlier code).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F

from tossingbot.learning.checkpoint_file import CHECKPOINT_VERSION
from tossingbot.learning.labels import check_grasp_labels
from tossingbot.learning.replay import Sample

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
    grasp_label: str = "throw"  # "throw" (Sec. VI option 2, default) or "gripper" (option 1): labels.GRASP_LABELS
    throw_loss: str = "grasp-label"  # throws carrying L_t: "grasp-label" (w = y_i, the paper's equation) or "all"
    replay_alpha: float = 0.7
    precision: str = "auto"  # "fp32", "bf16" (autocast; fp32 weights and optimiser) or "auto" (see resolve_precision)

    def __post_init__(self) -> None:
        check_grasp_labels(self.grasp_label)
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
