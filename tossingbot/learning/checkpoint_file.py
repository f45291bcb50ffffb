"""Checkpoints on disk: a ``torch.save``d dict, written atomically.

A run's ``checkpoint.pt`` holds ``Learner.state_dict()`` (``version``, ``model``, ``optimizer``,
``train_steps``, ``trainer_config``) plus what the loop adds (``run_state``, ``settings``, ``model_config``,
...); shipped weights (``tossingbot.learning.pretrained``) hold the same without the optimiser.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

CHECKPOINT_VERSION = 1  # the layout of the dict above; ``Learner.load_state_dict`` refuses any other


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
    """The dict saved at ``path``, its tensors on ``device``; FileNotFoundError or ValueError naming the file."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    try:
        state = torch.load(path, map_location=device, weights_only=False)
    except Exception as e:  # torch raises several types for a corrupt file
        raise ValueError(f"checkpoint {path} cannot be read: {e}") from None
    if not isinstance(state, dict):
        raise ValueError(f"checkpoint {path} holds a {type(state).__name__}, not a checkpoint's dict (written by "
                         f"`tossingbot run` or `export-weights`)")
    return state
