"""The loop's settings (``LoopConfig``) and the choices its string settings take."""

from __future__ import annotations

from dataclasses import dataclass, field

from tossingbot.learning.exploration import Exploration
from tossingbot.learning.labels import LabelRules
from tossingbot.learning.methods import THROW_EXPLORATIONS, get_method

LANDINGS = ("overlap", "wait")  # LoopConfig.landing
FALL_FRAMES = ("snapshot", "read")  # LoopConfig.fall_frames
DECIDES = ("ahead", "direct", "home")  # LoopConfig.decide
GRASP_WRISTS = ("nearest", "exact")  # LoopConfig.grasp_wrist
BIN_RESETS = ("empty", "ungraspable", "hopeless")  # LoopConfig.bin_reset
FINGER_LANDINGS = ("any", "clear")  # LoopConfig.finger_landing
STILL_SCENES = ("off", "wait")  # LoopConfig.still_scene
FAILED_GRASPS = ("scene", "local")  # LoopConfig.failed_grasps


# m: the range of LoopConfig.min_grasp_height, the fingertips' lowest height above the bin floor: at least a
# tracking error's few mm off it, at most 5 cm (higher, the grasp point would sit above most objects)
MIN_GRASP_HEIGHT_RANGE = (0.002, 0.05)


def check_min_grasp_height(value, name: str = "LoopConfig.min_grasp_height") -> None:
    """A floor clearance (m) must be a number in ``MIN_GRASP_HEIGHT_RANGE``; the error names ``name`` (the setting or
    the option it came from), the value and the range."""
    lo, hi = MIN_GRASP_HEIGHT_RANGE
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not lo <= value <= hi:
        raise ValueError(f"{name} must be in [{lo}, {hi}] m (the fingertips' height above the bin floor), got "
                         f"{value!r}")


@dataclass(frozen=True)
class LoopConfig:
    """Settings of the loop. Lengths in m, times in s."""

    method: str = "residual"  # a registered method's name (tossingbot.learning.methods.METHODS)
    grasp_depth: float = 0.02  # the grasp point sits this far below the pixel's top surface
    approach_speed: float = 0.5  # m/s: the TCP runs into the grasp's descent at this speed, straight down, not
    #                              stopping above it first (planning.grasp.plan_grasp; 0: stop, as before 2026-12-19)
    # and the fingertips at least this far above the bin floor. At 0.012 they stop on a 1.2 cm disc's top and just
    # above the axis of a hammer's 2 cm handle (held since the pads' torsional friction of 2026-12-24; before it, 2
    # grasps in 10 6 cm along the handle), where scripted grasps hold at 0.006 (docs/BENCHMARKS.md); yet a training
    # pair on the seen mix grasped less at 0.006, and one from scratch on hammers grasped less and had four times the
    # protective stops (docs/RESULTS.md, "The grasp's floor clearance"), so 0.012 stays
    min_grasp_height: float = 0.012
    wall_margin: float = 0.02  # m kept between the open fingers and the bin walls
    # finger_landing: "any": a grasp may bring an open finger down on whatever lies under it (the paper's primitive);
    # "clear": a grasp is executable only where the heightmap under both open finger pads is no higher than the
    # fingertips' grasp height plus finger_landing_tolerance (a finger coming down on an object pushes it away or
    # stops on it: with "clear" the shipped weights grasped hammers 76 % of the time in the test against 66 %,
    # docs/RESULTS.md, "Test mode's grasping")
    finger_landing: str = "any"
    finger_landing_tolerance: float = 0.005  # m
    grasp_label: str = "throw"  # "throw" or "gripper"
    explored_miss_label: str = "throw"  # grasp label after a miss at an explored speed (labels.label_grasp)
    landing_estimate: str = "box"  # the throw label's landing point: "box" (the box's target), "rest" or "crossing"
    off_box_label: str = "none"  # a throw landed off the boxes: "none" (no label), "crossing" or "rest" (labels.py)
    grasp_condition: str = "target"  # the grasp loss's scalar: "target" (what inference sees) or "landing"
    exploration: Exploration = field(default_factory=Exploration)
    # throw_exploration: which methods' throws are epsilon-greedy ("method": each method's own, Physics-only's never;
    # "epsilon": every method's; "none": none), ``tossingbot.learning.methods.THROW_EXPLORATIONS``
    throw_exploration: str = "method"
    train: bool = True
    explore_min_height: float = 0.01  # m: random (exploration) grasps go where the heightmap shows something
    reset_after_failures: int = 20  # reset the bin after this many grasp failures in a row (objects out of reach)
    # reset the bin also after reset_after_hopeless failed greedy grasps in a row whose predicted success (the grasp
    # head's probability, 0..1) was below reset_below_probability: the network sees nothing it would grasp (what is
    # left lies against a wall or in a corner); 0: off (the paper resets only an empty bin)
    reset_below_probability: float = 0.0
    reset_after_hopeless: int = 3
    # bin_reset: "empty": the bin is refilled when it is empty (the paper's rule) or after a run of failures;
    # "ungraspable": also as soon as a heightmap shows nothing the primitive can grasp: no executable grasp
    # (GraspSpace.feasible, any rotation) on a pixel higher than explore_min_height (what is left lies against a wall
    # or in a corner, where the open fingers do not fit); "hopeless": also as soon as the network's best executable
    # grasp on a heightmap is predicted below reset_below_probability: the bin is refilled before a grasp the network
    # itself gives up on is spent (the refill at reset_after_hopeless such failures, brought forward; with
    # reset_below_probability 0 nothing is below it, and the rule never fires)
    bin_reset: str = "empty"
    retry_radius: int = 2  # px: in an unchanged scene, grasps this close to one that just failed (same angle) are
    #                        not chosen again (a deterministic test policy would repeat the failure)
    scene_change_height: float = 0.01  # m: a heightmap pixel that moved more than this ...
    scene_change_pixels: int = 50  # ... in more than this many pixels means the scene changed
    # failed_grasps: "scene": a failed grasp is not chosen again until the scene changes anywhere (more than
    # scene_change_pixels moved); "local": it is not chosen again while the heightmap around it (the open fingers'
    # reach, GraspSpace.patch_radius) is unchanged, whatever changes elsewhere: a test policy that alternates between
    # a grasp that fails without disturbing its object and picks elsewhere would repeat that failure every other step
    failed_grasps: str = "scene"
    local_change_pixels: int = 10  # with "local": more than this many moved pixels around a failed grasp free it
    # still_scene: "off": a decision is made on the heightmap as captured (the paper's loop); "wait": before the
    # choice a second heightmap is taken still_interval s of robot time after the first (the arm out of the side
    # camera's view), and if the scene changed between the two (a rod or ball a grasp set rolling), the loop waits
    # for two heightmaps still_interval apart that agree (at most still_timeout s) and infers on the last
    still_scene: str = "off"
    still_interval: float = 0.2  # s
    still_timeout: float = 2.0  # s
    landing: str = "overlap"  # "overlap": run_loop tracks a throw's landing during the next step; "wait": before
    #                           the step ends (the fall frames, then the object's rest: cell_io.settle())
    fall_frames: str = "snapshot"  # "snapshot": fall frames rendered only if the tracker looks at them (a camera
    #                                with snapshot(), the simulator's); "read": every one as it is taken
    # decide: "home": the next heightmap captured with the arm home; "ahead": run_loop captures it once the arm is out
    # of the side camera's view (throwing, or on its way home) and infers meanwhile; "direct": as "ahead", and the arm
    # goes on to the next grasp from where it is: from the throw's end when the decision began during the throw, else
    # turning from its way home decision_latency after the capture (where the cell's clock waits for its commands)
    decide: str = "direct"
    # grasp_wrist: "nearest": a grasp at theta executes theta or theta + pi, whichever has its joints nearer the cell's
    # grasp IK seed (one grasp, less wrist travel; which one depends on where the grasp is: ~15 % of grasps over the
    # default cell's bin turn, ~38 % at 0 and 157.5 deg); "exact": theta itself, the canvas's angle (the paper's
    # 16 rotations over 360 deg then execute 16 distinct wrist angles)
    grasp_wrist: str = "nearest"
    decision_latency: float = 0.25  # s of robot time a "direct" turn allows the decision (capture, inference, choice):
    #                                 a GPU's (docs/BENCHMARKS.md); the wall time a slower machine takes beyond it is
    #                                 the cycle's (the step's perception_wall), as at home

    def __post_init__(self) -> None:
        get_method(self.method)
        self.rules  # noqa: B018 -- validates the label settings
        if self.landing not in LANDINGS:
            raise ValueError(f"LoopConfig.landing must be one of {LANDINGS}, got {self.landing!r}")
        if self.fall_frames not in FALL_FRAMES:
            raise ValueError(f"LoopConfig.fall_frames must be one of {FALL_FRAMES}, got {self.fall_frames!r}")
        if self.throw_exploration not in THROW_EXPLORATIONS:
            raise ValueError(f"LoopConfig.throw_exploration must be one of {tuple(THROW_EXPLORATIONS)}, got "
                             f"{self.throw_exploration!r}")
        if self.grasp_wrist not in GRASP_WRISTS:
            raise ValueError(f"LoopConfig.grasp_wrist must be one of {GRASP_WRISTS}, got {self.grasp_wrist!r}")
        if self.bin_reset not in BIN_RESETS:
            raise ValueError(f"LoopConfig.bin_reset must be one of {BIN_RESETS}, got {self.bin_reset!r}")
        if self.failed_grasps not in FAILED_GRASPS:
            raise ValueError(f"LoopConfig.failed_grasps must be one of {FAILED_GRASPS}, got {self.failed_grasps!r}")
        n = self.local_change_pixels
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ValueError(f"LoopConfig.local_change_pixels must be an integer >= 0 (pixels), got {n!r}")
        if self.still_scene not in STILL_SCENES:
            raise ValueError(f"LoopConfig.still_scene must be one of {STILL_SCENES}, got {self.still_scene!r}")
        for name in ("still_interval", "still_timeout"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v <= 10:
                raise ValueError(f"LoopConfig.{name} must be a time in (0, 10] s, got {v!r}")
        if self.finger_landing not in FINGER_LANDINGS:
            raise ValueError(f"LoopConfig.finger_landing must be one of {FINGER_LANDINGS}, got {self.finger_landing!r}")
        tol = self.finger_landing_tolerance
        if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not 0 <= tol <= 0.05:
            raise ValueError(f"LoopConfig.finger_landing_tolerance must be a height in [0, 0.05] m, got {tol!r}")
        if self.decide not in DECIDES:
            raise ValueError(f"LoopConfig.decide must be one of {DECIDES}, got {self.decide!r}")
        if not (isinstance(self.approach_speed, (int, float)) and 0 <= self.approach_speed <= 0.5):
            raise ValueError(f"LoopConfig.approach_speed must be in [0, 0.5] m/s (the grasp's TCP speed cap), got "
                             f"{self.approach_speed!r}")
        check_min_grasp_height(self.min_grasp_height)
        p_min = self.reset_below_probability
        if not (isinstance(p_min, (int, float)) and not isinstance(p_min, bool) and 0 <= p_min < 1):
            raise ValueError(f"LoopConfig.reset_below_probability must be a probability in [0, 1) (0: off), got "
                             f"{self.reset_below_probability!r}")
        for name in ("reset_after_failures", "reset_after_hopeless"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"LoopConfig.{name} must be an integer >= 1 (grasps), got {v!r}")
        if not (isinstance(self.decision_latency, (int, float)) and 0 <= self.decision_latency <= 10):
            raise ValueError(f"LoopConfig.decision_latency must be a time in [0, 10] s, got {self.decision_latency!r}")

    @property
    def rules(self) -> LabelRules:
        """The label rules of these settings (``tossingbot.learning.labels.label_step``)."""
        return LabelRules(grasp_label=self.grasp_label, explored_miss_label=self.explored_miss_label,
                          landing_estimate=self.landing_estimate, off_box_label=self.off_box_label,
                          grasp_condition=self.grasp_condition)

