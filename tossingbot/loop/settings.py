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
from tossingbot.learning.labels import (
    EXPLORED_MISS_LABELS,
    GRASP_CONDITIONS,
    GRASP_LABELS,
    LANDING_ESTIMATES,
    OFF_BOX_LABELS,
    LabelRules,
    check_grasp_labels,
    check_label_choice,
    check_landing_estimate,
)
from tossingbot.learning.learner import BN_INFERENCE, PRECISIONS, THROW_LOSSES, TrainerConfig, check_huber_delta
from tossingbot.learning.learner_process import DEFAULT_PUBLISH_EVERY, LEARNERS, check_nice
from tossingbot.learning.methods import METHODS, THROW_EXPLORATIONS, get_method
from tossingbot.learning.model import CANVAS_PADDINGS, CONDITIONS, GRASP_SYMMETRIES, floor_pad_values, rotation_config
from tossingbot.learning.owner import UPDATE_SLACK_STEPS, check_owner_settings
from tossingbot.learning.pretraining import PhysicsPretraining
from tossingbot.loop.config import (
    BIN_RESETS,
    DECIDES,
    FAILED_GRASPS,
    FALL_FRAMES,
    FINGER_LANDINGS,
    GRASP_WRISTS,
    LANDINGS,
    STILL_SCENES,
    LoopConfig,
)

DEFAULT_STATS = CONFIG_DIR / "heightmap_stats_sim.json"


# test mode's default --reset-below-probability (eval, bench mpph; training keeps 0, the paper's rule): a trained
# network's "nothing here I would grasp" ends a run of grasps at leftovers against the walls (docs/RESULTS.md)
TEST_RESET_BELOW_PROBABILITY = 0.1
# test mode's default --precision (eval, bench mpph; training keeps auto, for speed), since 2026-12-24: on a CPU with
# native bf16 the shipped weights grasped 70.6 % in bf16 against 75.8 % in fp32 over three seeds (docs/RESULTS.md)
TEST_PRECISION = "fp32"
# test mode's default --finger-landing and --bin-reset (eval, bench mpph), since 2026-12-24: with the shipped weights
# over three 300-step tests, grasps whose open finger pads land clear of the objects, and a refill as soon as the
# network gives up on every grasp instead of after 3 failed grasps, grasped and picked far more; training keeps any
# and empty, since weights trained 1,000 steps with them tested worse (docs/RESULTS.md, "Test mode's grasping")
TEST_FINGER_LANDING = "clear"
TEST_BIN_RESET = "hopeless"
# test mode's default --failed-grasps, since 2026-12-24: a failed grasp is not repeated while the heightmap around
# it is unchanged; at test seed 0 the shipped weights spent 14 of their 62 failures on one standing hammer, between
# picks elsewhere (docs/RESULTS.md, "A failed grasp, remembered where it failed")
TEST_FAILED_GRASPS = "local"
RUN_FORMAT_VERSION = 3  # run.json records it from 2026-12-18 on; a file without it is version 1
# Version 3 (2026-12-18): updates_per_step counts all updates per stored step (0: as many as fit); before, a
# value N > 0 meant N synchronous updates after each step on top of the background training (0 the same).
UPDATES_REDEFINED_IN = 3

# Settings added since runs began, with the value a run.json without them trained with (not today's default):
SETTINGS_ADDED = {
    "throw_loss": "all",  # added 2026-12-13: earlier runs trained the throwing head on every observed throw
    "landing_estimate": "rest",  # added 2026-12-13: earlier runs labelled throws at the object's rest point
    "learner": "thread",  # added 2026-12-18: earlier runs trained in a thread beside the simulator
    # added 2026-12-18 (the learning fixes; each keeps the value earlier runs trained with):
    "off_box_label": "rest",  # throws that landed off the boxes were labelled at their rest point
    "grasp_condition": "landing",  # the grasping head trained at a labelled throw's landing condition
    "grasp_symmetry": "none",  # 16 rotations over 360 deg, each trained apart
    "canvas_padding": "zero",  # the rotated canvas padded with 0 after normalisation
    "bn_inference": "eval",  # batch norm at inference with its running statistics
    # added 2026-12-18 (the fast loop; the same labels either way, the old timing):
    "landing": "wait",  # a throw's step waited for its landing (fall frames, then the object's rest)
    "fall_frames": "read",  # every fall frame rendered as it was taken
    "decide": "home",  # the next heightmap captured, and inferred on, with the arm home
    "learner_nice": 0,  # the learner process at the robot's CPU priority
    "grasp_wrist": "nearest",  # added 2026-12-19: theta or theta + pi, whichever is nearer the IK seed (as today)
    "lr": 1e-4,  # added 2026-12-20: every run before trained at the paper's 1e-4
    "throw_lr": None,  # added 2026-12-20: the throwing head at the network's rate
    "throw_priority": 1.0,  # added 2026-12-20: a sample's replay priority was its loss, L_g + L_t
    "head_condition": "concat",  # added 2026-12-20: the conditioning image concatenated to mu, through batch norm
    "reset_below_probability": 0.0,  # added 2026-12-22 (off: the bin reset when empty or after 20 failures, as before)
    "bin_reset": "empty",  # added 2026-12-22: the bin was reset when empty or after 20 failures in a row
    "min_grasp_height": 0.012,  # added 2026-12-23 (the default then, too): fingertips 1.2 cm above the bin floor
    "test_learning": "none",  # added 2026-12-24: test runs did not learn
    "finger_landing": "any",  # added 2026-12-24: an open finger might come down on an object
    "still_scene": "off",  # added 2026-12-24: decisions were made on the heightmap as captured
    "failed_grasps": "scene",  # added 2026-12-24: a failed grasp could be chosen again once the scene changed
    "throw_exploration": "method",  # added 2026-12-25 (the default then, too): Physics-only explored no throws
    "condition_scaling": "none",  # added 2026-12-25: the heads saw the conditioning scalar itself
}
#: ``RunSettings.condition_scaling``: a fresh model's conditioning image holds the method's scalar itself ("none")
#: or centred and scaled over the cell's boxes ("cell": ``cell_condition_scaling``)
CONDITION_SCALINGS = ("none", "cell")
TEST_LEARNINGS = ("none", "online")  # RunSettings.test_learning


@dataclass
class RunSettings:
    """Everything that defines a run (saved as run.json)."""

    # Command-line options (tossingbot.cli.run_commands): a field's metadata names its flag, help and choices;
    # "training": only where the run trains (run, not eval or bench mpph); "testing": only in test mode (eval, bench
    # mpph); "{default}" in a help is the default.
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
    explored_miss_label: str = field(default="throw", metadata={  # "gripper": the fingertip check; "none": no L_g
        "flag": "--explored-miss-label", "choices": EXPLORED_MISS_LABELS,
        "help": "with --grasp-label throw, the label of a held object whose throw missed at an explored (random) "
                "speed: throw (the miss, default: the paper's words), gripper (the fingertip check) or none (no "
                "grasp loss for it); the two variants since a random speed's miss says nothing about the grasp. "
                "On hammers from scratch (seeds 0-2, each pair side by side on one machine) none threw better at "
                "every seed (+7.3 points of greedy throws in the target box on average over steps 1,000-1,500) and "
                "grasped alike (+1.9), so the default stays the paper's (docs/RESULTS.md)"})
    throw_loss: str = field(default="all", metadata={  # the labelled throws carrying the throw loss
        "flag": "--throw-loss", "choices": THROW_LOSSES,
        "help": "which labelled throws train the throwing head: all (default: every one, greedy or explored, hit or "
                "miss, the paper's \"regardless of where the object lands\"; what runs begun before 2026-12-13 "
                "trained with) or grasp-label (only those whose grasp label is 1, L_g + y_i L_t read literally: with "
                "--grasp-label throw the hits, whose greedy labels are the residual thrown, so the residual learns "
                "only from explored hits)"})
    off_box_label: str = field(default="none", metadata={  # a throw that landed off every box
        "flag": "--off-box-label", "choices": OFF_BOX_LABELS,
        "help": "a throw that landed off the boxes: none (default: no throw label; its rest point lies past where "
                "it came down by how far it slid), crossing (labelled where the fall frames see it cross the target "
                "height; left out where they do not) or rest (labelled at the rest point the overhead camera sees: "
                "what runs begun before 2026-12-18 did, and resume with)"})
    grasp_condition: str = field(default="target", metadata={  # the grasping head's conditioning scalar
        "flag": "--grasp-condition", "choices": GRASP_CONDITIONS,
        "help": "what the grasp loss is conditioned on: target (default: the step's target v_hat, what inference "
                "sees; the grasp label is success at that target) or landing (a labelled throw's landing v_hat, "
                "as the throw loss: what runs begun before 2026-12-18 did, and resume with). The throw loss is "
                "always conditioned on the landing (the hindsight label)"})
    grasp_symmetry: str = field(default="half-turn", metadata={  # rotations of a fresh model, and pairing
        "flag": "--grasp-symmetry", "choices": GRASP_SYMMETRIES,
        "help": "theta and theta + 180 deg are one grasp of the symmetric gripper (same joints, same throw): "
                "half-turn (default: a fresh model has 8 rotations over 180 deg, each grasp once), pair (16 over "
                "360 deg; a label trains r and r + 8, inference reads their mean; also for a 16-rotation "
                "checkpoint) or none (16 over 360 deg learned apart: what runs begun before 2026-12-18 did). A "
                "checkpoint keeps its rotations (the shipped weights: 16 over 360 deg, read apart unless pair)"})
    throw_exploration: str = field(default="method", metadata={  # which methods' throws are epsilon-greedy
        "flag": "--throw-exploration", "choices": tuple(THROW_EXPLORATIONS), "training": True,
        "help": "which methods explore throws (a random release speed with probability epsilon): method "
                "(default: each method's own; the learning methods do, Physics-only does not, since a random "
                "throw teaches it nothing and its miss labels a good grasp a failure), epsilon (every method, "
                "Physics-only too: the paper's exploration read for every method, so that its grasp labels carry "
                "the explored misses the learning methods' do) or none (no method: a residual then learns only "
                "from its greedy throws)"})
    grasp_wrist: str = field(default="nearest", metadata={  # which of theta, theta + pi a grasp executes
        "flag": "--grasp-wrist", "choices": GRASP_WRISTS,
        "help": "the gripper angle a grasp at theta executes: nearest (default: theta or theta + 180 deg, whichever "
                "has its joints nearer the cell's grasp IK seed; less wrist travel, but which one depends on where "
                "the grasp is, so an object may lie either way round in the fingers for the same picture) or exact "
                "(theta itself: with --grasp-symmetry none, the paper's 16 distinct wrist angles). The log says "
                "which was executed (grasp.executed_theta)"})
    canvas_padding: str = field(default="floor", metadata={  # a fresh model's canvas outside the heightmap
        "flag": "--canvas-padding", "choices": CANVAS_PADDINGS,
        "help": "a fresh model's rotated canvas outside the heightmap: floor (default: empty floor, colour 0 and "
                "height 0, normalised) or zero (0 after normalisation, i.e. mean colour at mean height: what runs "
                "begun before 2026-12-18 did). A checkpoint keeps the padding it was trained with"})
    head_condition: str = field(default="concat", metadata={  # a fresh model's conditioning of its heads
        "flag": "--head-condition", "choices": CONDITIONS,
        "help": "how a fresh model's heads see the conditioning image (v_hat, or d for Regression): concat (default: "
                "concatenated to mu, as Sec. VI draws it, and through the first block's batch norm, which in "
                "training on one sample at a time removes its constant response, so the heads learn almost nothing "
                "of it) or after-norm (the same convolutions, their response to the image added after batch norm; "
                "it did not help on hammers: docs/RESULTS.md, \"Learning: controlled ablations\"). A checkpoint keeps "
                "the conditioning it was trained with"})
    condition_scaling: str = field(default="none", metadata={  # a fresh model's conditioning scalar as the heads see it
        "flag": "--condition-scaling", "choices": CONDITION_SCALINGS,
        "help": "what a fresh model's conditioning image holds: none (default: the scalar itself, v_hat in m/s or "
                "d in m, as Sec. VI draws it) or cell (centred on the middle of the cell's boxes' values and divided "
                "by half their range, so -1 to 1 over the targets; for one box, or boxes alike, centred only). Only "
                "with --head-condition after-norm do the heads learn a dependence on it; on hammers the two did not "
                "help (docs/RESULTS.md, \"Heads that see the condition\"). A checkpoint keeps the scaling it was "
                "trained with"})
    bn_inference: str = field(default="eval", metadata={  # batch norm statistics at inference
        "flag": "--bn-inference", "choices": BN_INFERENCE,
        "help": "batch norm at inference: eval (default: the running statistics of training) or train (the "
                "statistics of the inference batch, all rotations of the heightmap; running statistics untouched)"})
    lr: float = field(default=TrainerConfig.lr, metadata={  # SGD learning rate (the paper's 1e-4)
        "flag": "--lr", "training": True, "type": float,
        "help": "the SGD learning rate of the network (default {default:g}, the paper's)"})
    throw_lr: float | None = field(default=None, metadata={  # the throwing head's own rate; None: lr
        "flag": "--throw-lr", "training": True, "type": float,
        "help": "the throwing head's learning rate, if not --lr (default: --lr); the perception module and the "
                "grasping head keep --lr. One update trains one pixel's residual, and grasps far from the centre of "
                "mass are few, so their residual is learned slowly (`tossingbot throw-labels --grasps-from`); 1e-3 "
                "did not help on hammers (docs/RESULTS.md, \"Learning: controlled ablations\")"})
    throw_priority: float = field(default=TrainerConfig.throw_priority, metadata={  # L_t's weight in the priority
        "flag": "--throw-priority", "training": True, "type": float, "metavar": "K",
        "help": "a replayed sample's priority is L_g + K L_t (default {default:g}: its loss, as in the paper). The "
                "throw loss of a far grasp's residual is small beside a grasp's cross-entropy (0.08 for 0.4 m/s), "
                "so at K = 1 the rare far grasps are replayed no more often than the rest; a larger K replays the "
                "throws the head fits worst more often, without changing any gradient. K = 10 did not help on hammers "
                "(docs/RESULTS.md, \"Learning: controlled ablations\")"})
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
                "bounced) or crossing (where the fall frames saw it come down through the box tops' height, a box's "
                "target where they did not)"})
    reset_below_probability: float = field(default=0.0, metadata={  # the network's "nothing left to grasp"
        "flag": "--reset-below-probability", "type": float, "metavar": "P",
        "help": "also reset the bin after " + str(LoopConfig.reset_after_hopeless) + " failed greedy grasps in a row "
                "whose predicted success was below P (0..1): the network sees nothing it would grasp, what is left "
                "lies against a wall or in a corner. Default in training 0: off, the bin is reset when it is empty "
                "(the paper's rule) or after " + str(LoopConfig.reset_after_failures) + " failed grasps in a row (a "
                "safety net; the authors' VPG code resets after more than 10 grasps in a row that leave the scene "
                "unchanged), since a network in training does not know yet what it cannot grasp. Default in test "
                "mode (eval, bench mpph) " + str(TEST_RESET_BELOW_PROBABILITY) + ", since 2026-12-23: a trained "
                "network's word; without it the seen-mix model at 10,000 steps spent 60 of 300 test steps in "
                "three runs of 20 grasps at the floor and grasped 53.0 %%, with it 75.3 %% (docs/RESULTS.md); give 0 "
                "for the paper's rule"})
    min_grasp_height: float = field(default=LoopConfig.min_grasp_height, metadata={  # the fingertips off the floor
        "flag": "--min-grasp-height", "type": float, "metavar": "M",
        "help": "the lowest a grasp takes the fingertips above the bin floor, m (default {default}; the grasp point "
                "is " + str(LoopConfig.grasp_depth) + " m below the pixel's surface, no lower than this). At the "
                "default a 1.2 cm disc is all but ungraspable (scripted grasps held it 0 of 10 at 0.012, 10 of 10 at "
                "0.006; a hammer's 2 cm handle 6 cm along it is held at both since the finger pads' torsional "
                "friction of 2026-12-24, 2 of 10 at 0.012 before it); but in a "
                "training pair on the seen mix (1,000 steps from the same weights) 0.006 grasped less in training (47 "
                "against 53 %% of greedy grasps) and more in the test (77 against 67 %%), with picks alike, and from "
                "scratch on hammers it grasped less (50 against 55 %%) and stopped the robot four times as often, so "
                "the default stays; give 0.006 for thin or flat objects, more where the bin floor's height is "
                "uncertain (docs/RESULTS.md)"})
    finger_landing: str = field(default=LoopConfig.finger_landing, metadata={  # the open fingers and the objects
        "flag": "--finger-landing", "choices": FINGER_LANDINGS,
        "help": "any (training's default: a grasp may bring an open finger pad down on whatever lies under it, the "
                "paper's primitive) or clear (test mode's default since 2026-12-24: a grasp is executable only where "
                "the heightmap under both open finger pads is no higher than the fingertips' grasp height plus "
                + str(LoopConfig.finger_landing_tolerance) + " m: a finger that comes down on an object pushes it "
                "away or stops on it)"})
    still_scene: str = field(default=LoopConfig.still_scene, metadata={  # a bin still moving at the capture
        "flag": "--still-scene", "choices": STILL_SCENES,
        "help": "off (default: the grasp is chosen on the heightmap as captured, the paper's loop) or wait (a second "
                "heightmap " + str(LoopConfig.still_interval) + " s of robot time after the first; if the scene "
                "changed between them, a rod or ball a grasp set rolling, the loop waits for two that agree, at most "
                + str(LoopConfig.still_timeout) + " s, and chooses on the last: the step's robot_time.settle_wait)"})
    failed_grasps: str = field(default=LoopConfig.failed_grasps, metadata={  # which failed grasps are tried again
        "flag": "--failed-grasps", "choices": FAILED_GRASPS,
        "help": "scene (default: a grasp that failed is not chosen again until the scene changes anywhere) or local "
                "(not until the heightmap around it, the open fingers' reach, changes: more than "
                + str(LoopConfig.local_change_pixels) + " pixels moved by more than "
                + str(LoopConfig.scene_change_height) + " m; a grasp that fails without disturbing its object is "
                "not repeated after a pick elsewhere)"})
    bin_reset: str = field(default="empty", metadata={  # when the bin is refilled
        "flag": "--bin-reset", "choices": BIN_RESETS,
        "help": "when the bin is refilled: empty (training's default: when no object is left, the paper's rule, "
                "or after " + str(LoopConfig.reset_after_failures) + " failed grasps in a row, VPG's) or ungraspable "
                "(also as soon "
                "as a heightmap shows no executable grasp on anything higher than the floor: what is left lies "
                "against a wall or in a corner, where the open fingers do not fit; no grasp is spent on the floor). In "
                "the shipped weights' 300-step test it cut the grasps at no object from 48 to 16 and grasped no better "
                "(docs/RESULTS.md)) or hopeless (also as soon as the network's best executable grasp is predicted "
                "below --reset-below-probability (test mode's " + str(TEST_RESET_BELOW_PROBABILITY) + "; at 0 it never "
                "fires): the refill after " + str(LoopConfig.reset_after_hopeless) + " such failed grasps, brought "
                "forward before the first; test mode's default since 2026-12-24; a network early in training, "
                "unsure everywhere, would refill the bin at every step)"})
    test_learning: str = field(default="none", metadata={  # test mode only: whether the network learns as it is tested
        "flag": "--test-learning", "testing": True, "choices": TEST_LEARNINGS,
        "help": "test mode's learning: none (default: the weights stay as loaded) or online (the authors' VPG test "
                "protocol: each test step's result trains the network once, at the run's learning rate, without "
                "replay, and every refill of the bin puts the weights back as loaded, so each bin fill is tested "
                "from the same network). With the shipped weights online grasped 76.3 against 75.3 %% of the seen "
                "mix's 300 test steps, within the noise (docs/RESULTS.md), so the test stays frozen by default"})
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
    updates_per_step: int = field(default=3, metadata={  # SGD updates per stored step; 0: as many as fit
        "flag": "--updates-per-step", "training": True, "metavar": "N",
        "help": "SGD updates per stored step: N > 0 (default {default}) trains exactly N per step on average (the "
                f"robot waits only while the learner is more than {UPDATE_SLACK_STEPS} steps' updates behind; "
                "checkpoints hold N x steps), so runs compare across machines; 0 as many as fit (with the learner "
                "at its lower priority, --learner-nice, only in the CPU time the robot leaves: under 3 per step on a "
                "2-core CPU). Runs begun before 2026-12-18 meant N extra synchronous updates after each step, "
                "beside the background training (0 the same as now)"})
    learner: str = field(default="process", metadata={  # where the Learner and the replay run
        "flag": "--learner", "choices": LEARNERS,
        "help": "where training runs: process (default: its own process, off the simulator's GIL; the robot "
                "infers with a copy of the weights it publishes) or thread (a thread beside the simulator: what "
                "runs begun before this option used, and resume with)"})
    publish_every: int = field(default=DEFAULT_PUBLISH_EVERY, metadata={  # updates between weight publications
        "flag": "--publish-every", "training": True, "metavar": "K",
        "help": "with --learner process: the learner publishes its weights to the robot's copy every K updates "
                "(default {default})"})
    learner_nice: int = field(default=15, metadata={  # the learner process's CPU priority offset (os.nice)
        "flag": "--learner-nice", "training": True, "metavar": "N",
        "help": "with --learner process: the learner lowers its CPU priority by N (0..19, default {default}) and "
                "trains on the CPU time the simulator and the inference leave; 0: the same priority (what runs begun "
                "before 2026-12-18 had, and resume with)"})
    landing: str = field(default="overlap", metadata={  # when a throw's landing is tracked
        "flag": "--landing", "choices": LANDINGS,
        "help": "when a throw's landing is tracked: overlap (default: during the next step's decision and grasp, as "
                "Algorithm 1 overlaps them; a step with a throw ends once the arm is home) or wait (before the step "
                "ends: the fall frames, then the object's rest; what runs begun before 2026-12-18 did, and resume "
                "with). A cell whose cameras are not read inside the servo loop (a real UR) always waits"})
    fall_frames: str = field(default="snapshot", metadata={  # how the frames of a throw's fall are taken
        "flag": "--fall-frames", "choices": FALL_FRAMES,
        "help": "the overhead camera's frames of a throw's fall: snapshot (default: the simulator records the scene "
                "and renders a frame only when the landing tracker looks at it, bit-identical to an eager render) or "
                "read (each rendered as it is taken: what runs begun before 2026-12-18 did); a real camera reads"})
    decide: str = field(default="direct", metadata={  # when the next step's heightmap is captured and inferred on
        "flag": "--decide", "choices": DECIDES,
        "help": "when the next step's decision begins: direct (default since 2026-12-19, below), home (its heightmap "
                "is captured with the arm home, then inferred on: the default before, which older runs resume with) "
                "or ahead (captured as soon as the arm, throwing or on its way home, is out of the "
                "side camera's view of the bin, and inferred on while the arm goes on: the robot waits only for what "
                "that motion does not cover; the same draws in the same order; slower on a 2-core CPU, where the "
                "inference then competes with the simulator: docs/BENCHMARKS.md) or direct (as ahead, and the arm goes "
                "on to the next grasp from where it is, not home: from the throw's end when the decision began during "
                f"the throw, else turning on its way home {LoopConfig.decision_latency} s of robot time after the "
                "capture (since 2026-12-19; "
                "the wall time beyond that is the cycle's), in a simulator, whose clock waits for the turn to be "
                "planned: less robot time per throw at the same training wall time, docs/BENCHMARKS.md). A cell "
                "whose cameras are not read inside the servo loop (a "
                "real UR) decides at home"})
    threads: int = field(default=1, metadata={  # torch intra-op threads for background training
        "flag": "--threads", "help": "torch threads for training (default {default}, beside the simulator)"})
    infer_threads: int = field(default=2, metadata={  # torch threads for inference: the simulator is idle then
        "flag": "--infer-threads", "help": "torch threads for inference (default {default}: the robot waits for it)"})
    precision: str = field(default="auto", metadata={  # network arithmetic: fp32, bf16 (autocast) or auto
        "flag": "--precision", "choices": PRECISIONS,
        "help": "network arithmetic: auto (bf16 autocast on CPUs with native bf16, else fp32), fp32 or bf16. Default "
                "in training auto (bf16 infers and trains about 3.5x faster); in test mode (eval, bench mpph) "
                + TEST_PRECISION + " since 2026-12-24: the same weights choose other grasps in other arithmetic "
                "(fp32 and bf16 parted at a test's ninth step), and on a CPU with native bf16 the shipped weights "
                "grasped 70.6 %% in bf16 against 75.8 %% in fp32 over three 300-step tests (throwing 87.9 against "
                "84.9 %% of grasps). A test's figures also differ between CPUs: compare models on one machine. "
                "Each step's log says which arithmetic it used (learner.precision; docs/RESULTS.md)"})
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
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"RunSettings.seed = {self.seed!r} must be an integer >= 0 (--seed)")
        check_grasp_labels(self.grasp_label, self.explored_miss_label)
        if self.throw_loss not in THROW_LOSSES:
            raise ValueError(f"RunSettings.throw_loss must be one of {THROW_LOSSES}, got {self.throw_loss!r}")
        for name, choices in (("off_box_label", OFF_BOX_LABELS), ("grasp_condition", GRASP_CONDITIONS),
                              ("grasp_symmetry", GRASP_SYMMETRIES), ("canvas_padding", CANVAS_PADDINGS),
                              ("head_condition", CONDITIONS), ("condition_scaling", CONDITION_SCALINGS),
                              ("bn_inference", BN_INFERENCE)):
            check_label_choice(f"RunSettings.{name}", getattr(self, name), choices)
        if self.explored_miss_label == "none" and self.throw_loss == "grasp-label" and self.grasp_label == "throw":
            raise ValueError("RunSettings.explored_miss_label 'none' with throw_loss 'grasp-label' leaves an explored "
                             "miss with no loss at all (no grasp label, and only hits train the throw): use "
                             "throw_loss 'all' or another explored_miss_label")
        check_huber_delta(self.huber_delta)
        TrainerConfig(lr=self.lr, throw_lr=self.throw_lr, throw_priority=self.throw_priority)  # names a bad value
        check_landing_estimate(self.landing_estimate)
        LoopConfig(reset_below_probability=self.reset_below_probability, min_grasp_height=self.min_grasp_height,
                   finger_landing=self.finger_landing, bin_reset=self.bin_reset,
                   still_scene=self.still_scene, failed_grasps=self.failed_grasps)  # names a bad value
        driver = cell_io_driver(self.driver)  # tossingbot.cell.drivers.CELL_IO_DRIVERS: ValueError names them
        if self.learner not in LEARNERS:
            raise ValueError(f"RunSettings.learner must be one of {LEARNERS}, got {self.learner!r}")
        for name, choices in (("landing", LANDINGS), ("fall_frames", FALL_FRAMES), ("decide", DECIDES),
                              ("grasp_wrist", GRASP_WRISTS), ("bin_reset", BIN_RESETS),
                              ("test_learning", TEST_LEARNINGS), ("throw_exploration", tuple(THROW_EXPLORATIONS))):
            if getattr(self, name) not in choices:
                raise ValueError(f"RunSettings.{name} must be one of {choices}, got {getattr(self, name)!r}")
        if isinstance(self.publish_every, bool) or not isinstance(self.publish_every, int) or self.publish_every < 1:
            raise ValueError(f"RunSettings.publish_every must be an integer >= 1 (updates), got {self.publish_every!r}")
        check_owner_settings(infer_threads=self.infer_threads, train_threads=self.threads,
                             updates_per_step=self.updates_per_step)
        check_nice(self.learner_nice)
        for k, least in (("checkpoint_every", 1), ("anneal_steps", 1)):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or v < least:
                raise ValueError(f"RunSettings.{k} must be an integer >= {least} (steps), got {v!r}")
        check_device(self.device)
        for k in ("pop_updates", "pop_scenes"):
            if not isinstance(getattr(self, k), int) or getattr(self, k) < 1:
                raise ValueError(f"RunSettings.{k} must be an integer >= 1, got {getattr(self, k)!r}")
        driver.check(self.cell, self.calibration)  # e.g. 'ur' needs a calibration file and a [driver.ur] section
        if self.driver == "sim":  # before anything is built: an unknown name, or a URDF the bin cannot hold
            from drivers.pybullet.objects import resolve_objects

            resolve_objects(self.objects)


def check_device(device: str) -> None:
    """``ValueError`` naming ``device`` unless torch knows it and this machine has it ('cpu', 'cuda', 'cuda:1')."""
    import torch

    try:
        d = torch.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(f"RunSettings.device (--device) = {device!r} is not a torch device: 'cpu', 'cuda' or "
                         f"'cuda:N'") from None
    if d.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"RunSettings.device (--device) = {device!r}: this machine has no CUDA device (use 'cpu')")
    if d.type not in ("cpu", "cuda"):
        raise ValueError(f"RunSettings.device (--device) = {device!r}: the network runs on 'cpu' or 'cuda', not "
                         f"{d.type!r}")


def label_rules(s: RunSettings) -> LabelRules:
    """The label rules a run with settings ``s`` labels its steps by (``tossingbot.learning.labels.label_step``)."""
    return LabelRules(grasp_label=s.grasp_label, explored_miss_label=s.explored_miss_label,
                      landing_estimate=s.landing_estimate, off_box_label=s.off_box_label,
                      grasp_condition=s.grasp_condition)


def trainer_config(s: RunSettings) -> TrainerConfig:
    """The ``TrainerConfig`` of a run with settings ``s``."""
    return TrainerConfig(lr=s.lr, throw_lr=s.throw_lr, throw_priority=s.throw_priority, grasp_label=s.grasp_label,
                         throw_loss=s.throw_loss, huber_delta=s.huber_delta,
                         precision=s.precision, pair_rotations=s.grasp_symmetry == "pair",
                         bn_inference=s.bn_inference)


def cell_condition_scaling(method: str, cell) -> tuple[float, float]:
    """(offset, scale) that map the conditioning scalar of ``method`` (v_hat in m/s, or d in m) over the boxes of
    ``cell`` (a ``tossingbot.cell.config`` cell) onto -1..1: the middle of their values and half their range
    (scale 1 when the boxes' values are alike within 1e-6, e.g. one box: centred only)."""
    m = get_method(method)
    values = [m.target_condition(p, cell.release)[1] for p in cell.boxes.targets]
    lo, hi = min(values), max(values)
    return (lo + hi) / 2, ((hi - lo) / 2 if hi - lo > 1e-6 else 1.0)


def fresh_model_config(s: RunSettings, stats, cell=None) -> dict:
    """``ModelConfig`` fields (besides the width) of a fresh model of a run with settings ``s``: its rotations
    (``grasp_symmetry``), its canvas padding (``canvas_padding``: the normalised floor of ``stats``, a
    ``HeightmapStats``) and its heads' conditioning (``head_condition``, and with ``condition_scaling`` "cell" the
    offset and scale of ``cell_condition_scaling`` over ``cell``'s boxes, which it then needs). A run from a
    checkpoint rebuilds the checkpoint's model instead."""
    pad = floor_pad_values(stats) if s.canvas_padding == "floor" else None
    out = {**rotation_config(s.grasp_symmetry), "pad_values": pad, "condition": s.head_condition}
    if s.condition_scaling == "cell":
        if cell is None:
            raise ValueError("condition_scaling 'cell' needs the run's cell for its boxes' conditioning values")
        out["condition_offset"], out["condition_scale"] = cell_condition_scaling(s.method, cell)
    return out


def load_settings(out_dir: Path) -> RunSettings:
    """The settings a run was started with (its ``run.json``), for ``--resume``. A setting added since the run
    started takes the value the run trained with, not today's default."""
    path = Path(out_dir) / "run.json"
    if not path.is_file():
        raise ValueError(f"{path} is missing: {out_dir} is not a run directory (a run writes run.json when it starts)")
    try:
        saved = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path} is not JSON ({e})") from None
    if not isinstance(saved, dict):
        raise ValueError(f"{path} holds a JSON {type(saved).__name__}, not the object of run settings a run writes")
    version = saved.pop("format_version", 1)
    return settings_from_saved(saved, version, str(path))


def settings_of_checkpoint(state: dict, where: str) -> RunSettings:
    """The settings a checkpoint's (or exported weights') run trained with (its ``settings`` and
    ``run_format_version``, recorded since 2026-12-18; older files are read as of this format), for
    ``run --continue-from``."""
    saved = state.get("settings")
    if not isinstance(saved, dict) or not saved:
        raise ValueError(f"{where} records no run settings (not a run's checkpoint or exported weights?)")
    return settings_from_saved(dict(saved), state.get("run_format_version", RUN_FORMAT_VERSION), where)


def settings_from_saved(saved: dict, version, where: str) -> RunSettings:
    """``RunSettings`` from a saved dict of run format ``version``: settings added since take the values that
    run trained with (``SETTINGS_ADDED``); an unknown setting or a format newer than this one is an error."""
    if not isinstance(version, int) or not 1 <= version <= RUN_FORMAT_VERSION:
        raise ValueError(f"{where}: format_version {version!r} is not one this version reads (1..{RUN_FORMAT_VERSION})")
    for k, v in SETTINGS_ADDED.items():
        saved.setdefault(k, v)
    if version < UPDATES_REDEFINED_IN:
        saved.setdefault("updates_per_step", 0)  # the default then
    n = saved.get("updates_per_step", 0)
    if version < UPDATES_REDEFINED_IN and n:
        raise ValueError(f"{where}: updates_per_step {n!r} meant {n} synchronous updates after each step on top of "
                         f"the background training (run format {version}); it now means {n} updates per step in "
                         f"all, which this run did not train with. To resume, set in run.json format_version "
                         f"{UPDATES_REDEFINED_IN} and updates_per_step 0 (as many as fit) or the run's mean updates "
                         f"per step (the last steps.jsonl line's learner.train_steps / steps)")
    unknown = sorted(set(saved) - {f.name for f in fields(RunSettings)})
    if unknown:
        raise ValueError(f"{where}: unknown settings {unknown} (written by a newer version?)")
    return RunSettings(**saved)


def save_settings(settings: RunSettings, out_dir: Path) -> Path:
    """Write ``out_dir/run.json``: the settings and the run format's version."""
    path = Path(out_dir) / "run.json"
    path.write_text(json.dumps({"format_version": RUN_FORMAT_VERSION, **asdict(settings)}, indent=1))
    return path


def eval_settings(s: RunSettings) -> RunSettings:
    """Test mode: no exploration, no background training (so the model stays in this process: no learner process to
    start); with ``test_learning`` "online" each step's own result trains the network once (``run_loop``)."""
    return replace(s, train=False, explore=False, learner="thread")

