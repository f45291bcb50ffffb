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
from tossingbot.cell.drivers import CELL_IO_DRIVERS, cell_io_driver
from tossingbot.learning.labels import GRASP_LABELS, LANDING_ESTIMATES, check_grasp_labels, check_landing_estimate
from tossingbot.learning.learner import PRECISIONS, THROW_LOSSES, TrainerConfig, check_huber_delta
from tossingbot.learning.methods import METHODS, get_method
from tossingbot.learning.pretraining import PhysicsPretraining

DEFAULT_STATS = CONFIG_DIR / "heightmap_stats_sim.json"


RUN_FORMAT_VERSION = 2  # run.json records it from 2026-12-18 on; a file without it is version 1

# Settings added since runs began, with the value a run.json without them trained with (not today's default):
SETTINGS_ADDED = {
    "throw_loss": "all",  # added 2026-12-13: earlier runs trained the throwing head on every observed throw
    "landing_estimate": "rest",  # added 2026-12-13: earlier runs labelled throws at the object's rest point
}


@dataclass
class RunSettings:
    """Everything that defines a run (saved as run.json)."""

    # Command-line options (tossingbot.cli.run_commands): a field's metadata names its flag, help and choices;
    # "training": only where the run trains (run, not eval or bench mpph); "{default}" in a help is the default.
    method: str = field(default="residual", metadata={  # a registered method's name
        "flag": "--method", "choices": METHODS,  # the registry itself: a method registered later is a choice too
        "help": "learning method (Sec. VII-B): " + ", ".join(f"{n} ({m.title})" for n, m in METHODS.items())})
    objects: list[str] = field(default_factory=lambda: ["seen"], metadata={
        "flag": "--objects", "help": "named sets (seen, unseen, balls, ...) or URDF paths"})
    n_objects: int = 12
    cell: str = field(default=str(CONFIG_DIR / "sim.toml"), metadata={"flag": "--cell"})
    driver: str = field(default="sim", metadata={
        "flag": "--driver", "choices": CELL_IO_DRIVERS,
        "help": "sim: the simulated cell; ur: a UR over ur_rtde with RealSense cameras, or the emulator "
                "(`tossingbot ursim`), as the cell file's [driver.ur] section says (needs --calibration)"})
    device: str = field(default="cpu", metadata={"flag": "--device"})
    width: float | None = field(default=None, metadata={
        "flag": "--width", "type": float, "help": "network width multiplier (default: 0.25 on CPU, 1.0 on CUDA)"})
    seed: int = field(default=0, metadata={"flag": "--seed"})
    grasp_label: str = field(default="throw", metadata={
        "flag": "--grasp-label", "choices": GRASP_LABELS,
        "help": "grasp supervision (Sec. VI): throw (the throw landed in the target box, default) or gripper (the "
                "fingers hold something)"})
    explored_miss_label: str = field(default="throw", metadata={  # "gripper": labelled by the fingertip check
        "flag": "--explored-miss-label", "choices": GRASP_LABELS,
        "help": "with --grasp-label throw, the label of a grasp whose throw missed at an explored (random) speed: "
                "throw (the miss, default: the paper's words) or gripper (the fingertip check; a variant: a random "
                "speed's miss says nothing about the grasp)"})
    throw_loss: str = field(default="grasp-label", metadata={  # the throws carrying the throw loss
        "flag": "--throw-loss", "choices": THROW_LOSSES,
        "help": "which observed throws train the throwing head: grasp-label (default: only those whose grasp label "
                "is 1, the paper's L_g + y_i L_t as written; with --grasp-label throw, the hits) or all (every throw "
                "whose landing was seen: what runs begun before this option trained with, and resume with)"})
    huber_delta: float = field(default=TrainerConfig.huber_delta, metadata={  # m/s: the throw loss's Huber delta
        "flag": "--huber-delta", "metavar": "M/S",
        "help": "the throw loss's Huber delta in m/s (default {default}; the paper does not give it): errors beyond "
                "it pull linearly, so a small delta (e.g. 0.1) learns about the per-pixel median of the labels rather "
                "than their mean, and a few far-off labels (grasps far from the centre of mass) weigh less"})
    landing_estimate: str = field(default="box", metadata={  # the throw label's landing point
        "flag": "--landing-estimate", "choices": LANDING_ESTIMATES,
        "help": "where a throw's label places its landing: box (default: a landing in a box at that box's target, "
                "the paper's \"which bin it landed in\") or rest (the object's rest point, seen by the overhead "
                "camera: what runs begun before this option used, and resume with; past the landing by how far it "
                "bounced)"})
    anneal_steps: int = field(default=1000, metadata={
        "flag": "--anneal-steps", "training": True, "help": "epsilon 0.5 -> 0.1 over this many steps"})
    checkpoint_every: int = field(default=10, metadata={
        "flag": "--checkpoint-every", "training": True, "help": "steps between checkpoints"})
    stats: str = field(default=str(DEFAULT_STATS), metadata={
        "flag": "--stats", "help": "heightmap normalisation statistics (default configs/heightmap_stats_sim.json)"})
    noise: bool = field(default=False, metadata={"flag": "--noise", "help": "camera noise model on"})
    drag: float = field(default=0.0, metadata={
        "flag": "--drag", "help": "aerodynamic drag coefficient of the objects (default {default:g})"})
    train: bool = True
    explore: bool = True
    updates_per_step: int = field(default=0, metadata={
        "flag": "--updates-per-step", "training": True,
        "help": "extra synchronous training updates after each step (default {default}: background only)"})
    threads: int = field(default=1, metadata={  # torch intra-op threads for background training
        "flag": "--threads", "help": "torch threads for training (default {default}, beside the simulator)"})
    infer_threads: int = field(default=2, metadata={  # torch threads for inference: the simulator is idle then
        "flag": "--infer-threads", "help": "torch threads for inference (default {default}: the robot waits for it)"})
    precision: str = field(default="auto", metadata={  # network arithmetic: fp32, bf16 (autocast) or auto
        "flag": "--precision", "choices": PRECISIONS,
        "help": "network arithmetic (default {default}: bf16 autocast on CPUs with native bf16, else fp32)"})
    calibration: str | None = field(default=None, metadata={  # the side camera's CameraCalibration file
        "flag": "--calibration", "metavar": "FILE", "type": lambda x: str(Path(x).resolve()),
        "help": "the side camera's calibration file (JSON from `tossingbot calibrate`); required with --driver ur"})
    pop_updates: int = field(default=PhysicsPretraining.updates, metadata={  # Regression-PoP, before step 0
        "flag": "--pop-updates", "training": True,
        "help": "Regression-PoP: pre-training updates of the throwing head on the physics v_hat before step 0 "
                "(default {default}; only for a fresh --method regression-pop run)"})
    pop_scenes: int = field(default=4, metadata={  # Regression-PoP: bin fills whose heightmaps it pre-trains on
        "flag": "--pop-scenes", "training": True,
        "help": "Regression-PoP: bin fills the pre-training sees (default {default}; the bin is reset between them: "
                "on a real cell, 1 pre-trains on the bin as it is)"})

    def __post_init__(self) -> None:
        get_method(self.method)
        check_grasp_labels(self.grasp_label, self.explored_miss_label)
        if self.throw_loss not in THROW_LOSSES:
            raise ValueError(f"RunSettings.throw_loss must be one of {THROW_LOSSES}, got {self.throw_loss!r}")
        check_huber_delta(self.huber_delta)
        check_landing_estimate(self.landing_estimate)
        driver = cell_io_driver(self.driver)  # tossingbot.cell.drivers.CELL_IO_DRIVERS: ValueError names them
        for k in ("pop_updates", "pop_scenes"):
            if not isinstance(getattr(self, k), int) or getattr(self, k) < 1:
                raise ValueError(f"RunSettings.{k} must be an integer >= 1, got {getattr(self, k)!r}")
        driver.check(self.cell, self.calibration)  # e.g. 'ur' needs a calibration file and a [driver.ur] section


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

