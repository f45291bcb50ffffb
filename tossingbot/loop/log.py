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


#: what every step record has, whatever the run format's version (``loop.records.StepRecord``)
RECORD_KEYS = ("step", "grasp", "grasp_success", "throw_success")


def read_log(out_dir: Path) -> list[dict]:
    """A run's step records (``steps.jsonl``). The last line may be torn (a run being written, or killed):
    it is left out; a torn line anywhere else, or a line that is not a step record (a JSON object with
    ``RECORD_KEYS``, an integer step), is a corrupt log and raises ``ValueError`` naming it; a directory without a
    log is ``FileNotFoundError``."""
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise FileNotFoundError(f"{out_dir} is not a run directory" + (" (it is a file)" if out_dir.exists() else ""))
    path = out_dir / "steps.jsonl"
    if not path.is_file():
        raise FileNotFoundError(f"{out_dir} holds no steps.jsonl: not a run directory, or a run that logged no step")
    try:
        lines = [x for x in path.read_text(encoding="utf-8").splitlines() if x.strip()]
    except UnicodeDecodeError as e:
        raise ValueError(f"{path} is not a text log ({e})") from None
    out = []
    for n, x in enumerate(lines, 1):
        try:
            rec = json.loads(x)
        except json.JSONDecodeError as e:
            if n == len(lines):
                break
            raise ValueError(f"{path}: line {n} of {len(lines)} is not JSON ({e.msg})") from e
        if not isinstance(rec, dict):
            raise ValueError(f"{path}: line {n} of {len(lines)} is a JSON {type(rec).__name__}, not a step record")
        missing = [k for k in RECORD_KEYS if k not in rec]
        if missing or isinstance(rec["step"], bool) or not isinstance(rec["step"], int):
            what = f"has no {', '.join(repr(k) for k in missing)}" if missing else f"has step {rec['step']!r}"
            raise ValueError(f"{path}: line {n} of {len(lines)} {what}: not a step record")
        out.append(rec)
    return out

