"""A run's per-step log, ``steps.jsonl``: one JSON object per step (``loop.records.StepRecord``)."""

from __future__ import annotations

import json
from pathlib import Path


def truncate_log(path: Path, start: int) -> None:
    """Drop the lines of steps ``>= start`` (and a torn last line, from a kill) from a log, atomically:
    ``--resume`` re-runs them. A torn or foreign line anywhere else is a corrupt log: ``ValueError`` naming it,
    and the log is left as it is."""
    if not path.exists():
        return
    keep = []
    lines = [x for x in path.read_text(encoding="utf-8").splitlines() if x.strip()]
    for n, line in enumerate(lines, 1):
        try:
            step = json.loads(line)["step"]
        except (json.JSONDecodeError, KeyError, TypeError) as e:
            if n == len(lines):
                continue  # a torn last line from a kill
            raise ValueError(f"{path}: line {n} of {len(lines)} is not a step record ({e}); the log is corrupt and "
                             f"was left as it is") from None
        if step < start:
            keep.append(line)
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

