"""The settings that define a run (``run.json``), their validation, and how old run directories resume.

A run directory's ``run.json`` records the settings and the run format's version. ``--resume`` reads it back:
a setting added since the run began takes the value that run trained with (``SETTINGS_ADDED``), not today's
default, so an old run continues as it started.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

from tossingbot.cell.config import CONFIG_DIR
from tossingbot.learning.learner import THROW_LOSSES, TrainerConfig, check_huber_delta
from tossingbot.learning.methods import check_grasp_labels, check_method
from tossingbot.learning.pretraining import PhysicsPretraining
from tossingbot.perception.landing import check_landing_estimate

DEFAULT_STATS = CONFIG_DIR / "heightmap_stats_sim.json"


DRIVERS = ("sim", "ur")  # ur: tossingbot.cell.ur_io (a UR over ur_rtde, or its emulator drivers/ursim)


RUN_FORMAT_VERSION = 2  # run.json records it from 2026-12-18 on; a file without it is version 1

# Settings added since runs began, with the value a run.json without them trained with (not today's default):
SETTINGS_ADDED = {
    "throw_loss": "all",  # added 2026-12-13: earlier runs trained the throwing head on every observed throw
    "landing_estimate": "rest",  # added 2026-12-13: earlier runs labelled throws at the object's rest point
}


@dataclass
class RunSettings:
    """Everything that defines a run (saved as run.json)."""

    method: str = "residual"
    objects: list[str] = field(default_factory=lambda: ["seen"])
    n_objects: int = 12
    cell: str = str(CONFIG_DIR / "sim.toml")
    driver: str = "sim"
    device: str = "cpu"
    width: float | None = None
    seed: int = 0
    grasp_label: str = "throw"
    explored_miss_label: str = "throw"  # "gripper": a miss at an explored speed is labelled by the fingertip check
    throw_loss: str = "grasp-label"  # throws carrying the throw loss: "grasp-label" (the paper's y_i L_t) or "all"
    huber_delta: float = TrainerConfig.huber_delta  # m/s: the throw loss's Huber delta
    landing_estimate: str = "box"  # the throw label's landing point: "box" (the paper's) or "rest" (rest point)
    anneal_steps: int = 1000
    checkpoint_every: int = 10
    stats: str = str(DEFAULT_STATS)
    noise: bool = False
    drag: float = 0.0
    train: bool = True
    explore: bool = True
    updates_per_step: int = 0
    threads: int = 1  # torch intra-op threads for background training: the simulator runs on the other core
    infer_threads: int = 2  # torch threads for inference: the robot waits for it, the simulator is idle
    precision: str = "auto"  # network arithmetic: fp32, bf16 (autocast), auto (bf16 on CPUs with native bf16)
    calibration: str | None = None  # the side camera's CameraCalibration file (required with driver 'ur')
    pop_updates: int = PhysicsPretraining.updates  # Regression-PoP: pre-training updates on v_hat before step 0
    pop_scenes: int = 4  # Regression-PoP: bin fills whose heightmaps the pre-training uses

    def __post_init__(self) -> None:
        check_method(self.method)
        check_grasp_labels(self.grasp_label, self.explored_miss_label)
        if self.throw_loss not in THROW_LOSSES:
            raise ValueError(f"RunSettings.throw_loss must be one of {THROW_LOSSES}, got {self.throw_loss!r}")
        check_huber_delta(self.huber_delta)
        check_landing_estimate(self.landing_estimate)
        if self.driver not in DRIVERS:
            raise ValueError(f"driver {self.driver!r} must be one of {', '.join(DRIVERS)}")
        for k in ("pop_updates", "pop_scenes"):
            if not isinstance(getattr(self, k), int) or getattr(self, k) < 1:
                raise ValueError(f"RunSettings.{k} must be an integer >= 1, got {getattr(self, k)!r}")
        if self.driver == "ur" and not self.calibration:
            raise ValueError("driver 'ur' needs the side camera's calibration file: RunSettings.calibration "
                             "(--calibration FILE, written by `tossingbot calibrate`)")
        if self.driver == "ur":
            from tossingbot.cell.ur_config import load_ur_config

            load_ur_config(self.cell)  # the cell file must say how to reach the cell (ConfigError names what's wrong)
            if not Path(self.calibration).is_file():
                raise ValueError(f"calibration file {self.calibration!r} (RunSettings.calibration) does not exist")


def load_settings(out_dir: Path) -> RunSettings:
    """The settings a run was started with (its ``run.json``), for ``--resume``. A setting added since the run
    started takes the value the run trained with, not today's default."""
    path = Path(out_dir) / "run.json"
    try:
        saved = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path} is not JSON ({e.msg}, line {e.lineno})") from None
    version = saved.pop("format_version", 1)
    if not isinstance(version, int) or not 1 <= version <= RUN_FORMAT_VERSION:
        raise ValueError(f"{path}: format_version {version!r} is not one this version reads (1..{RUN_FORMAT_VERSION})")
    for k, v in SETTINGS_ADDED.items():
        saved.setdefault(k, v)
    unknown = sorted(set(saved) - {f.name for f in fields(RunSettings)})
    if unknown:
        raise ValueError(f"{path}: unknown settings {unknown} (written by a newer version?)")
    return RunSettings(**saved)


def save_settings(settings: RunSettings, out_dir: Path) -> Path:
    """Write ``out_dir/run.json``: the settings and the run format's version."""
    path = Path(out_dir) / "run.json"
    path.write_text(json.dumps({"format_version": RUN_FORMAT_VERSION, **asdict(settings)}, indent=1))
    return path


def eval_settings(s: RunSettings) -> RunSettings:
    """Test mode: no exploration, no training."""
    return replace(s, train=False, explore=False)

