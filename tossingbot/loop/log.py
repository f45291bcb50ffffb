"""A run's per-step log, ``steps.jsonl``: one JSON object per step (``loop.records.StepRecord``)."""

from __future__ import annotations

import json
from pathlib import Path


def truncate_log(path: Path, start: int) -> None:
    """Drop the lines of steps ``>= start`` (and torn lines) from a log, atomically: ``--resume`` re-runs them."""
    if not path.exists():
        return
    keep = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            if json.loads(line)["step"] < start:
                keep.append(line)
        except (json.JSONDecodeError, KeyError):
            continue  # a torn line from a kill
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(x + "\n" for x in keep), encoding="utf-8")
    tmp.replace(path)


def read_log(out_dir: Path) -> list[dict]:
    """A run's step records (``steps.jsonl``). The last line may be torn (a run being written, or killed):
    it is left out; a torn line anywhere else is a corrupt log and raises ``ValueError`` naming it."""
    path = Path(out_dir) / "steps.jsonl"
    lines = [x for x in path.read_text(encoding="utf-8").splitlines() if x.strip()]
    out = []
    for n, x in enumerate(lines, 1):
        try:
            out.append(json.loads(x))
        except json.JSONDecodeError as e:
            if n == len(lines):
                break
            raise ValueError(f"{path}: line {n} of {len(lines)} is not JSON ({e.msg})") from e
    return out

