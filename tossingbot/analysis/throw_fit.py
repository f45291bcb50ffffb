"""How well a run's throwing head fits its own throw labels: the network's output at each stored sample's executed
pixel and rotation, at the sample's throw conditioning, against the sample's label (m/s), by label size; with batch
norm's running statistics (test mode, what inference uses) and with the sample's own (training mode)."""

from __future__ import annotations

import functools
import itertools
from contextlib import nullcontext
from pathlib import Path

import numpy as np
import torch

from tossingbot.learning.checkpoint_file import load_checkpoint
from tossingbot.learning.learner import Learner, batch_statistics
from tossingbot.learning.pretrained import model_of_checkpoint
from tossingbot.learning.replay import ReplayBuffer
from tossingbot.loop.settings import load_settings, trainer_config
from tossingbot.perception.heightmap import HeightmapStats, normalise

LABEL_BINS = (-np.inf, 0.2, 0.5, np.inf)  # m/s: the common labels, the middling, the far grasps' large ones


def throw_fit(run_dir: str | Path, samples: int = 200, bins: tuple[float, ...] = LABEL_BINS) -> dict:
    """The newest ``samples`` throw-labelled samples of ``run_dir``'s replay against its checkpoint's throwing head.

    Returns {"samples", "train_steps", "label_mean", "eval_mean", "train_mean" (m/s), "corr_eval", "corr_train",
    "bins": [{"low", "high", "n", "label_mean", "eval_mean", "train_mean"}]}. ValueError without throw labels."""
    run_dir = Path(run_dir)
    if samples < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    if not (run_dir / "replay").is_dir():  # a ReplayBuffer would make an empty one: a report writes nothing
        raise ValueError(f"{run_dir} holds no replay/ (not a run directory, or a run from before its first sample)")
    settings = load_settings(run_dir)
    stats = HeightmapStats.load(settings.stats)
    ck = load_checkpoint(run_dir / "checkpoint.pt")
    model = model_of_checkpoint(ck, str(run_dir / "checkpoint.pt"))
    learner = Learner(model, functools.partial(normalise, stats=stats), trainer_config(settings))
    learner.load_state_dict(ck)
    replay = ReplayBuffer(run_dir / "replay")
    ids = [i for i in replay.ids if replay.record(i)["throw_label"] is not None][-samples:]
    if not ids:
        raise ValueError(f"{run_dir}: the replay holds no throw labels")
    rows = []
    model.eval()
    for sid in ids:
        s = replay.get(sid)
        x = learner._input(s.color, s.height)
        out = []
        for stats_ctx in (nullcontext, lambda: batch_statistics(model)):  # test mode, then training mode
            with torch.no_grad(), stats_ctx():
                m = model.forward_maps(x, float(s.condition), [s.rotation], s.throw_conditioned_on)
            out.append(float(m.throw[0, s.row, s.col]))
        rows.append((float(s.throw_label), *out))
    a = np.array(rows)

    def corr(k: int) -> float | None:
        return float(np.corrcoef(a[:, 0], a[:, k])[0, 1]) if len(a) > 1 and a[:, k].std() > 0 else None

    report = {"samples": len(a), "train_steps": int(ck["train_steps"]), "label_mean": float(a[:, 0].mean()),
              "eval_mean": float(a[:, 1].mean()), "train_mean": float(a[:, 2].mean()), "corr_eval": corr(1),
              "corr_train": corr(2), "bins": []}
    for lo, hi in itertools.pairwise(bins):
        k = (a[:, 0] >= lo) & (a[:, 0] < hi)
        report["bins"].append({"low": float(lo), "high": float(hi), "n": int(k.sum()),
                               **({"label_mean": float(a[k, 0].mean()), "eval_mean": float(a[k, 1].mean()),
                                   "train_mean": float(a[k, 2].mean())} if k.any() else {})})
    return report


def format_throw_fit(name: str, r: dict) -> str:
    lines = [f"{name}: the throwing head at {r['train_steps']} updates against its {r['samples']} newest throw labels "
             f"(m/s; test mode = running statistics, training mode = the sample's own)",
             "  labels          n   label mean   test-mode mean   training-mode mean"]
    for b in r["bins"]:
        span = (f"< {b['high']:+.1f}" if b["low"] == -np.inf else f">= {b['low']:+.1f}" if b["high"] == np.inf
                else f"{b['low']:+.1f} to {b['high']:+.1f}")
        if b["n"]:
            lines.append(f"  {span:14s} {b['n']:4d}   {b['label_mean']:+10.3f}   {b['eval_mean']:+14.3f}   "
                         f"{b['train_mean']:+18.3f}")
        else:
            lines.append(f"  {span:14s} {0:4d}")
    c = ", ".join(f"{k} {r[f'corr_{k}']:.2f}" for k in ("eval", "train") if r[f"corr_{k}"] is not None)
    lines.append(f"  all            {r['samples']:4d}   {r['label_mean']:+10.3f}   {r['eval_mean']:+14.3f}   "
                 f"{r['train_mean']:+18.3f}   correlation with the label: {c or '-'}")
    return "\n".join(lines)
