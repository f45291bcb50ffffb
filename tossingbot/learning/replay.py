"""Prioritised experience replay on disk: append-only, crash-safe, resumable.

Layout of a replay directory:
    samples/000000123.npz   one step's heightmap and arrays, written to a temp file then renamed
    index.jsonl             one JSON line per stored step, appended (and fsync'd) after its .npz exists
    priorities.jsonl        appended priority updates: {"id": ..., "priority": ...}

A ``kill -9`` at any moment loses at most the step in flight: a sample counts only once its index
line is complete; a torn last line or an .npz without an index line is ignored on load.

Sampling is rank-based prioritisation (Schaul et al., 2016): samples sorted by priority (the
magnitude of their last loss, new samples first), P(rank k) proportional to k^-alpha, a power law.
"""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class Sample:
    """One step of experience.

    Fields:
        color: (H, W, 3) uint8 colour heightmap.
        height: (H, W) float32 heightmap, m above the bin floor.
        rotation: index of the heightmap rotation the grasp was executed at (0 .. R-1).
        row, col: the executed grasp's heightmap pixel.
        condition: the scalar the grasping head is trained conditioned on (``Method.condition``): v_hat (m/s)
            or the distance d (m) of the step's target, what inference saw (``tossingbot.learning.labels``,
            grasp_condition "target"; with "landing", that of a labelled throw's landing point).
        grasp_label: the grasp label y, 0 or 1 (``tossingbot.learning.labels.label_grasp``), or None: the
            sample carries no grasp loss (a held object whose explored throw missed, explored-miss label "none").
        throw_label: the throw label (m/s; ``Method.throw_label``: Residual-physics' delta_bar, the
            regression methods' speed), or None (no throw, landing not observed or not labelled, Physics-only).
        throw_condition: the scalar the throwing head is trained conditioned on: that of the landing point the
            throw label was computed at (the paper's hindsight label); None: ``condition`` (samples stored before
            2026-12-18 carry one condition, which both heads trained with).
        meta: JSON-ready facts for analysis (the loop stores step, target_box, throw_success, holding).
        id: the replay buffer's id, -1 until stored.
    """

    color: np.ndarray
    height: np.ndarray
    rotation: int
    row: int
    col: int
    condition: float
    grasp_label: int | None
    throw_label: float | None
    meta: dict = field(default_factory=dict)
    id: int = -1
    throw_condition: float | None = None

    @property
    def throw_conditioned_on(self) -> float:
        """The throwing head's conditioning scalar: ``throw_condition``, or ``condition`` if None."""
        return float(self.condition if self.throw_condition is None else self.throw_condition)


def _fsync_append(path: Path, line: str) -> None:
    """Append ``line`` durably; after a torn last line (a crash mid-write) on a line of its own, not glued to it."""
    torn = False
    if path.exists() and path.stat().st_size:
        with open(path, "rb") as f:
            f.seek(-1, os.SEEK_END)
            torn = f.read(1) != b"\n"
    with open(path, "a", encoding="utf-8") as f:
        f.write(("\n" if torn else "") + line + "\n")
        f.flush()
        os.fsync(f.fileno())


class ReplayBuffer:
    """Append-only prioritised replay in ``root``; reopen the same directory to resume."""

    def __init__(self, root: str | Path, alpha: float = 0.7, seed: int = 0):
        if not (np.isfinite(alpha) and alpha >= 0):
            raise ValueError(f"alpha must be finite and >= 0, got {alpha!r}")
        self.root = Path(root)
        (self.root / "samples").mkdir(parents=True, exist_ok=True)
        self.alpha = alpha
        self.rng = np.random.default_rng(seed)
        self._meta: dict[int, dict] = {}
        self._priority: dict[int, float] = {}
        self._load()

    # ---------------------------------------------------------------- persistence
    def _load(self) -> None:
        idx = self.root / "index.jsonl"
        if idx.exists():
            for line in idx.read_text(encoding="utf-8").splitlines():
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    continue  # a torn last line from a crash: that step was in flight
                if (self.root / "samples" / f"{rec['id']:09d}.npz").exists():
                    self._meta[rec["id"]] = rec
                    self._priority[rec["id"]] = float("inf")
        pri = self.root / "priorities.jsonl"
        if pri.exists():
            for line in pri.read_text(encoding="utf-8").splitlines():
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if rec["id"] in self._priority:
                    self._priority[rec["id"]] = float(rec["priority"])

    def __len__(self) -> int:
        return len(self._meta)

    @property
    def ids(self) -> list[int]:
        return sorted(self._meta)

    def add(self, s: Sample) -> int:
        """Store a sample durably; returns its id."""
        sid = (max(self._meta) + 1) if self._meta else 0
        path = self.root / "samples" / f"{sid:09d}.npz"
        tmp = path.with_suffix(".tmp.npz")
        np.savez_compressed(tmp, color=s.color, height=s.height.astype(np.float32))
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
        rec = {"id": sid, "rotation": int(s.rotation), "row": int(s.row), "col": int(s.col),
               "condition": float(s.condition), "grasp_label": None if s.grasp_label is None else int(s.grasp_label),
               "throw_label": None if s.throw_label is None else float(s.throw_label),
               "throw_condition": None if s.throw_condition is None else float(s.throw_condition), "meta": s.meta}
        _fsync_append(self.root / "index.jsonl", json.dumps(rec))
        self._meta[sid] = rec
        self._priority[sid] = float("inf")  # new samples are replayed first
        return sid

    def record(self, sid: int) -> dict:
        """Sample ``sid``'s index record: its pixel, rotation, conditions, labels and meta, without the images."""
        return dict(self._meta[sid])

    def get(self, sid: int) -> Sample:
        rec = self._meta[sid]
        path = self.root / "samples" / f"{sid:09d}.npz"
        try:
            with np.load(path) as z:
                color, height = z["color"], z["height"]
        except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as e:
            raise ValueError(f"replay sample {path} cannot be read ({type(e).__name__}: {e})") from None
        return Sample(color=color, height=height, rotation=rec["rotation"], row=rec["row"], col=rec["col"],
                      condition=rec["condition"], grasp_label=rec["grasp_label"], throw_label=rec["throw_label"],
                      meta=rec["meta"], id=sid, throw_condition=rec.get("throw_condition"))

    def update_priority(self, sid: int, priority: float) -> None:
        if not np.isfinite(priority) or priority < 0:
            raise ValueError(f"priority must be finite and >= 0, got {priority!r}")
        self._priority[sid] = float(priority)
        _fsync_append(self.root / "priorities.jsonl", json.dumps({"id": sid, "priority": float(priority)}))

    # ---------------------------------------------------------------- sampling
    def rank_probabilities(self) -> tuple[np.ndarray, np.ndarray]:
        """(ids sorted by priority, highest first; their sampling probabilities ~ rank^-alpha)."""
        ids = np.array(self.ids)
        pri = np.array([self._priority[i] for i in ids])
        order = np.argsort(-pri, kind="stable")
        ranks = np.arange(1, len(ids) + 1, dtype=float)
        p = ranks ** (-self.alpha)
        return ids[order], p / p.sum()

    def sample(self) -> Sample:
        """Draw one sample by rank-based prioritisation."""
        if not self._meta:
            raise IndexError("the replay buffer is empty")
        ids, p = self.rank_probabilities()
        return self.get(int(self.rng.choice(ids, p=p)))

    def stats(self) -> dict:
        return {"size": len(self), "grasp_successes": sum(r["grasp_label"] or 0 for r in self._meta.values())}


def sample_to_dict(s: Sample) -> dict:
    d = asdict(s)
    d.pop("color")
    d.pop("height")
    return d
