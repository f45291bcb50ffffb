"""What the loop produces: a step's ``Decision`` (before anything moves) and its ``StepRecord`` (a line of
``steps.jsonl``, ``tossingbot.loop.log``)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planning.ballistics import BallisticRelease
from tossingbot.perception.heightmap import Heightmap


@dataclass
class StepRecord:
    """One line of the per-step log (JSONL)."""

    step: int
    method: str
    epsilon: float
    target_box: int
    grasp: dict  # the chosen grasp; "object" (logged since 2026-12-22): the simulator's name of what it went for
    # "aim" (since 2026-12-24): where on that object, in its frame before the grasp (tossingbot.cell.io.GraspAim)
    grasp_success: bool
    throw: dict | None = None
    landing: dict | None = None
    throw_success: bool = False
    truth: dict | None = None
    robot_time: dict = field(default_factory=dict)
    wall_time: float = 0.0
    learner: dict = field(default_factory=dict)
    reset: bool = False
    error: str | None = None


@dataclass
class Decision:
    """What the loop chose for one step before anything moved (``PickAndThrow.decide``).

    Attributes:
        step, epsilon, reset: the step index, its exploration rate, whether the bin was refilled first.
        heightmap: the side camera's ``Heightmap`` the choice was made on.
        target_box, target, release: the box chosen (index), its target point (m, base frame) and the physics
            release for it (``planning.ballistics.BallisticRelease``).
        condition: the scalar the network was conditioned on (the method's: v_hat m/s or d m).
        grasp_prob, throw_out: the inferred (R, H, W) maps.
        rotation, row, col, theta, position, explored: the chosen grasp (rotation index, pixel, angle rad,
            point m in the base frame) and whether it was a random (exploration) choice.
        robot_t0, wall_t0, perception_wall: robot clock (s) and wall clock (s) at the step's start, and the
            wall time (s) the robot waited for capture and inference: all of it when captured at home; when decided
            ahead, the part the robot time of the motion after the capture did not cover.
        ahead_wall: when decided ahead, the wall time (s) from the capture to the end of the inference; else None.
        landing_wait: robot time (s) spent before ``robot_t0`` finishing an earlier throw's landing (before a
            bin refill removed its object).
        resume_state: the loop's state before this decision (``PickAndThrow.resume_state``: what a run resumed
            at this step starts from).
        settle_wait: with ``LoopConfig.still_scene`` "wait", the robot time (s) waited for a bin that was still
            moving at the capture to come to rest before the heightmap this choice was made on; else 0.
    """

    step: int
    epsilon: float
    reset: bool
    heightmap: Heightmap
    target_box: int
    target: np.ndarray
    release: BallisticRelease
    condition: float
    grasp_prob: np.ndarray
    throw_out: np.ndarray
    rotation: int
    row: int
    col: int
    theta: float
    position: np.ndarray
    explored: bool
    robot_t0: float
    wall_t0: float
    perception_wall: float
    landing_wait: float = 0.0
    resume_state: dict = field(default_factory=dict)
    ahead_wall: float | None = None
    settle_wait: float = 0.0

