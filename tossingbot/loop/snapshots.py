"""Snapshots of a run's weights every N steps (``run --snapshot-every N``), for ``tossingbot average-weights``.

Each is the run's ``checkpoint.pt`` exported (``tossingbot.learning.pretrained.export_weights``: weights, model
config, settings and step counts, no optimiser) to ``<run>/snapshots/weights_<step>.pt`` right after the
checkpoint of that step is written. A run of one cell checkpoints at every multiple of N, so its snapshots are at
N, 2N, ...; a run of several actors checkpoints every ``checkpoint_every`` logged lines, so its snapshot is the
first checkpoint at or after each multiple, named by its own step count. Nothing is kept of the steps before a
resume: the schedule counts from where the run stands. A snapshot's ``run_steps`` can be one less than the step in
its name: when the step before the checkpoint was still tracking its landing, its sample was not stored yet, and
the checkpoint holds the run as a resume would take it up, that step to be done again.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

SNAPSHOT_DIR = "snapshots"


def snapshot_path(out_dir: str | Path, step: int) -> Path:
    """Where the snapshot of the run in ``out_dir`` at ``step`` run steps is written."""
    return Path(out_dir) / SNAPSHOT_DIR / f"weights_{int(step):07d}.pt"


def check_snapshot_every(every) -> int:
    """``every`` as steps between snapshots (0: none); ``ValueError`` naming it otherwise."""
    if isinstance(every, bool) or not isinstance(every, int) or every < 0:
        raise ValueError(f"snapshot_every must be an integer number of steps >= 0 (0: no snapshots), got {every!r}")
    return every


@dataclass
class Snapshots:
    """The snapshot schedule of one run: ``every`` steps (0: none) into ``out_dir``, counted from ``last``, the
    step count the run started (or resumed) at."""

    out_dir: Path
    every: int = 0
    last: int = 0

    def __post_init__(self) -> None:
        check_snapshot_every(self.every)

    def due(self, step: int) -> bool:
        """Whether a checkpoint at ``step`` run steps reaches a multiple of ``every`` not yet snapshotted."""
        return self.every > 0 and step // self.every > self.last // self.every

    def after_checkpoint(self, step: int) -> Path | None:
        """Called once ``checkpoint.pt`` holds the run at ``step`` steps: the snapshot written, or None."""
        if not self.due(step):
            return None
        from tossingbot.learning.pretrained import export_weights

        path = snapshot_path(self.out_dir, step)
        export_weights(Path(self.out_dir) / "checkpoint.pt", path)
        self.last = step
        return path
