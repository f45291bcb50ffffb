"""Training (Sec. VI): L = L_g + w L_t through the executed pixel only, SGD with momentum.

``Learner`` owns the network and its optimiser; a run's learner lives in its own process
(``tossingbot.learning.learner_process.LearnerProcess``, the default) or in a thread beside the robot
(``tossingbot.learning.owner.ModelOwner``, ``--learner thread``);
``tossingbot.learning.checkpoint_file`` writes and reads its state).

Loss at the executed grasp (rotation r, pixel i, j):
- L_g: binary cross-entropy of the grasp success probability against the grasp label y (throw success
  by default, Sec. VI option 2; or the fingertip-width check, option 1), with the grasping head conditioned
  on ``Sample.condition`` (the target's v_hat, what inference sees). A sample whose grasp label is None (a held
  object whose explored throw missed, ``labels.label_grasp`` explored-miss mode "none") carries no L_g.
- L_t: Huber loss (delta ``huber_delta``, 1 m/s by default) of the throwing head's output against the throw
  label (m/s), with the throwing head conditioned on ``Sample.throw_condition`` (the landing's v_hat: the
  paper's hindsight label), weighted by w. Both heads run in one forward pass: the perception module once,
  each head at its own scalar (``TossingNet.forward_maps``'s ``throw_condition``), so two conditionings cost
  what one does. The paper writes L = L_g + y_i L_t. ``throw_loss="all"`` (the default) gives every labelled
  throw w = 1: "regardless of where the object lands, its actual landing location p_hat and the executed
  release velocity v is recorded" (Sec. VI); with the labels of ``tossingbot.learning.labels`` (a landing in
  any box at that box's target, none off the boxes) every throw that landed in a box trains the residual,
  greedy or explored, hit or miss. ``throw_loss="grasp-label"`` is the equation read as w = y_i: with grasps
  supervised by throws, only hits train the throwing head. A greedy hit's label is then the residual it was
  thrown with (delta_bar = (v_hat + delta) - v_hat(target) = delta): every residual is a fixed point, only
  explored hits carry information, and the misses, which carry the grasp-dependent offsets, train nothing
  (``tests/test_residual_learning.py`` shows the difference). With ``grasp_label="gripper"`` the two agree. A
  sample without a throw label (the landing was not seen or not labelled, or the method trains no throw:
  Physics-only) carries L_g only.
- ``pair_rotations`` (a model over 360 deg, e.g. the paper's 16 rotations): rotation r and its symmetric
  partner r + R/2 are one grasp (``tossingbot.learning.model``, "Symmetry"), so both losses are taken at the
  executed pixel of both rotations (their sum: each map gets the gradient the executed one would, as in the
  authors' earlier code) and ``infer`` returns the mean of the two maps for both. A model over 180 deg (8
  rotations, the default for new models) holds each grasp once and needs none of this.
Inference (``infer``): batch norm in eval mode (running statistics) by default; ``bn_inference="train"`` uses
the statistics of the inference batch itself (all rotations of the one heightmap), leaving the running
statistics untouched.
Optimiser: SGD, learning rate 1e-4, momentum 0.9, weight decay 2e-5 (the paper's 2^-5 read as 2e-5, as in
the authors' earlier code).
"""

from __future__ import annotations

from contextlib import contextmanager, nullcontext
from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F

from tossingbot.learning.checkpoint_file import CHECKPOINT_VERSION
from tossingbot.learning.labels import check_grasp_labels
from tossingbot.learning.replay import Sample

PRECISIONS = ("auto", "fp32", "bf16")
THROW_LOSSES = ("all", "grasp-label")
BN_INFERENCE = ("eval", "train")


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
    throw_lr: float | None = None  # the throwing head's learning rate; None: ``lr`` (one rate for the network)
    momentum: float = 0.9
    weight_decay: float = 2e-5
    huber_delta: float = 1.0  # m/s: errors beyond it weigh linearly (a label that far off pulls no harder)
    grasp_label: str = "throw"  # "throw" (Sec. VI option 2, default) or "gripper" (option 1): labels.GRASP_LABELS
    throw_loss: str = "all"  # labelled throws carrying L_t: "all" (w = 1) or "grasp-label" (w = y_i: hits only)
    replay_alpha: float = 0.7
    precision: str = "auto"  # "fp32", "bf16" (autocast; fp32 weights and optimiser) or "auto" (see resolve_precision)
    pair_rotations: bool = False  # train r and its symmetric partner together, infer their mean (360-deg models)
    bn_inference: str = "eval"  # batch norm at inference: "eval" (running statistics) or "train" (the batch's)
    throw_priority: float = 1.0  # a sample's replay priority is L_g + throw_priority * L_t (1: its loss)

    def __post_init__(self) -> None:
        check_grasp_labels(self.grasp_label)
        if self.throw_loss not in THROW_LOSSES:
            raise ValueError(f"throw_loss must be one of {THROW_LOSSES}, got {self.throw_loss!r}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {self.precision!r}")
        if not isinstance(self.pair_rotations, bool):
            raise ValueError(f"pair_rotations must be True or False, got {self.pair_rotations!r}")
        if self.bn_inference not in BN_INFERENCE:
            raise ValueError(f"bn_inference must be one of {BN_INFERENCE}, got {self.bn_inference!r}")
        for k in ("lr", "momentum", "weight_decay"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (np.isfinite(v) and v >= 0):
                raise ValueError(f"TrainerConfig.{k} must be finite and >= 0, got {v!r}")
        t = self.throw_lr
        if t is not None and (isinstance(t, bool) or not isinstance(t, (int, float)) or not (np.isfinite(t) and t > 0)):
            raise ValueError(f"TrainerConfig.throw_lr must be a finite learning rate > 0 or None (the network's lr), "
                             f"got {t!r}")
        k = self.throw_priority
        if isinstance(k, bool) or not isinstance(k, (int, float)) or not (np.isfinite(k) and k >= 0):
            raise ValueError(f"TrainerConfig.throw_priority must be a finite weight >= 0 (1: the replay priority is "
                             f"the loss), got {k!r}")
        check_huber_delta(self.huber_delta)


@contextmanager
def batch_statistics(model: torch.nn.Module):
    """Batch norm layers use the current batch's statistics (training mode) without updating their running
    statistics (momentum 0, the tracked batch count restored); everything else stays in eval mode."""
    bns = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    saved = [(m.training, m.momentum, None if m.num_batches_tracked is None else m.num_batches_tracked.clone())
             for m in bns]
    try:
        for m in bns:
            m.train()
            m.momentum = 0.0
        yield
    finally:
        for m, (training, momentum, tracked) in zip(bns, saved, strict=True):
            m.train(training)
            m.momentum = momentum
            if tracked is not None:
                m.num_batches_tracked.copy_(tracked)


def parameter_groups(model: torch.nn.Module, cfg: TrainerConfig) -> list[dict]:
    """The optimiser's parameter groups: one (every parameter at ``cfg.lr``), or, with ``cfg.throw_lr`` set and a
    model with a ``throw_head``, the rest at ``cfg.lr`` then the throwing head at ``cfg.throw_lr``. Either way the
    parameters come in ``model.parameters()``'s order (the throwing head is the network's last module), so an
    optimiser state saved with one grouping loads into the other (``regrouped_optimizer_state``)."""
    params = list(model.parameters())
    head = getattr(model, "throw_head", None)
    if cfg.throw_lr is None or head is None:
        return [{"params": params}]
    ids = {id(p) for p in head.parameters()}
    rest = [p for p in params if id(p) not in ids]
    tail = params[len(rest):]
    if {id(p) for p in tail} != ids:
        raise ValueError("the throwing head's parameters are not the model's last: cannot group them apart")
    return [{"params": rest}, {"params": tail, "lr": cfg.throw_lr}]


def regrouped_optimizer_state(saved: dict, opt: torch.optim.Optimizer) -> dict:
    """``saved`` (an optimiser state dict) with ``opt``'s parameter groups and hyper-parameters (the run's
    learning rates, not the checkpoint's) and the saved per-parameter state (momentum buffers). The parameters'
    order is the same under every grouping (``parameter_groups``); a different parameter count is an error."""
    n_saved = sum(len(g["params"]) for g in saved["param_groups"])
    current = opt.state_dict()["param_groups"]
    n_now = sum(len(g["params"]) for g in current)
    if n_saved != n_now:
        raise ValueError(f"the checkpoint's optimiser holds {n_saved} parameters, this network {n_now}")
    order = [i for g in saved["param_groups"] for i in g["params"]]  # saved ids in parameter order
    groups, k = [], 0
    for g in current:
        groups.append({**g, "params": order[k:k + len(g["params"])]})
        k += len(g["params"])
    return {"state": saved["state"], "param_groups": groups}


class Learner:
    """The network, its optimiser and the loss. ``prepare`` turns a stored heightmap into network input."""

    def __init__(self, model: torch.nn.Module, prepare, cfg: TrainerConfig = TrainerConfig(),
                 device: str = "cpu"):
        mcfg = getattr(model, "config", None)
        if cfg.pair_rotations and (mcfg is None or mcfg.partner(0) is None):
            n, span = (None, None) if mcfg is None else (mcfg.num_rotations, mcfg.rotation_span)
            raise ValueError(f"pair_rotations needs a model whose rotations hold each grasp twice (an even count "
                             f"over 2 pi rad), got {n} rotations over {span} rad")
        self.model = model.to(device)
        self.prepare = prepare  # (color_hm, height_hm) -> float32 (4, H, W) numpy
        self.cfg = cfg
        self.device = device
        self.opt = torch.optim.SGD(parameter_groups(self.model, cfg), lr=cfg.lr, momentum=cfg.momentum,
                                   weight_decay=cfg.weight_decay)
        self.steps = 0
        self.precision = resolve_precision(cfg.precision, device)
        # oneDNN's bf16 kernels want channels-last activations; on a CPU fp32 runs faster so too (a 16-rotation pass
        # at width 0.25: 10-20 % less CPU time, outputs within 1e-6; an SGD update as fast)
        if self.precision == "bf16" or torch.device(device).type == "cpu":
            self.model = self.model.to(memory_format=torch.channels_last)

    def _autocast(self):
        """bf16 autocast for the forward pass (weights, gradients and the optimiser stay fp32)."""
        return torch.autocast(torch.device(self.device).type, dtype=torch.bfloat16, enabled=self.precision == "bf16")

    def _input(self, color: np.ndarray, height: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(self.prepare(color, height))).to(self.device)

    def rotations_of(self, rotation: int) -> list[int]:
        """The rotations a label at ``rotation`` trains: it alone, or with its partner (``pair_rotations``)."""
        partner = self.model.config.partner(rotation) if self.cfg.pair_rotations else None
        return [rotation] if partner is None else [rotation, partner]

    @torch.no_grad()
    def infer(self, color: np.ndarray, height: np.ndarray, condition: float) -> tuple[np.ndarray, np.ndarray]:
        """(grasp probability (R, H, W), throwing output (R, H, W)) over all rotations; with ``pair_rotations``
        each rotation's maps are the mean of its own and its partner's (one grasp, one prediction)."""
        self.model.eval()
        stats = batch_statistics(self.model) if self.cfg.bn_inference == "train" else nullcontext()
        with stats, self._autocast():
            g, t = self.model(self._input(color, height), float(condition))
        g, t = g.float().cpu().numpy(), t.float().cpu().numpy()
        if self.cfg.pair_rotations:
            partner = [self.model.config.partner(r) for r in range(len(g))]
            g, t = (g + g[partner]) / 2, (t + t[partner]) / 2
        return g, t

    def throw_trains(self, s: Sample) -> bool:
        """Whether sample ``s`` carries the throw loss: it has a throw label, and ``throw_loss`` is "all" or its
        grasp label is 1."""
        return s.throw_label is not None and (self.cfg.throw_loss == "all" or s.grasp_label == 1)

    def losses(self, s: Sample) -> tuple[torch.Tensor, float, float]:
        """(total loss tensor, L_g, L_t) at the executed pixel of sample ``s`` (summed over the executed rotation
        and, with ``pair_rotations``, its partner). The grasping head is conditioned on ``s.condition``, the
        throwing head on ``s.throw_conditioned_on``, in one forward pass. ValueError for a sample that carries
        neither loss (no grasp label, and no throw label that trains)."""
        grasp, throw_trains = s.grasp_label is not None, self.throw_trains(s)
        if not grasp and not throw_trains:
            raise ValueError(f"sample {s.id} carries no loss: grasp label None and throw label {s.throw_label!r} "
                             f"(throw_loss {self.cfg.throw_loss!r})")
        rots = self.rotations_of(s.rotation)
        c_throw = s.throw_conditioned_on
        with self._autocast():
            maps = self.model.forward_maps(self._input(s.color, s.height), float(s.condition), rots,
                                           None if c_throw == float(s.condition) else c_throw)
        logits = maps.grasp_logits.float()[:, :, s.row, s.col]  # (R, 2) at the executed pixel
        throw = maps.throw.float()[:, s.row, s.col]  # (R,)
        total = torch.zeros((), device=self.device)
        lg_val = lt_val = 0.0
        if grasp:
            want = torch.full((len(rots),), int(s.grasp_label), dtype=torch.long, device=self.device)
            lg = F.cross_entropy(logits, want, reduction="sum")
            total = total + lg
            lg_val = float(lg.detach())
        if throw_trains:
            want_t = torch.full((len(rots),), float(s.throw_label), device=self.device)
            lt = F.huber_loss(throw, want_t, delta=self.cfg.huber_delta, reduction="sum")
            total = total + lt
            lt_val = float(lt.detach())
        return total, lg_val, lt_val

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
        return {"loss": float(total.detach()), "loss_grasp": lg, "loss_throw": lt,
                "priority": lg + self.cfg.throw_priority * lt}

    def state_dict(self) -> dict:
        return {"version": CHECKPOINT_VERSION, "model": self.model.state_dict(), "optimizer": self.opt.state_dict(),
                "train_steps": self.steps, "trainer_config": asdict(self.cfg)}

    def load_state_dict(self, state: dict) -> None:
        if state.get("version") != CHECKPOINT_VERSION:
            raise ValueError(f"checkpoint version {state.get('version')} != {CHECKPOINT_VERSION}")
        self.model.load_state_dict(state["model"])
        if "optimizer" in state:  # shipped weights (tossingbot.learning.pretrained) carry none: a fresh optimiser
            self.opt.load_state_dict(regrouped_optimizer_state(state["optimizer"], self.opt))
        self.steps = int(state["train_steps"])
