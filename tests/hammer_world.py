"""A synthetic hammer on the simulated cell's boxes, for the learning tests (no physics engine).

The hammer (a 3 x 8 cm head, a 20 x 2.5 cm handle, its centre of mass 2 cm into the handle from the head) is drawn
into a 64 x 80 heightmap at 5 mm; the boxes, release constants and gravity are ``configs/sim.toml``'s, and a throw
lands by ballistics (``planning.ballistics.landing_point``) with the speed it loses in the fingers, which each test
decides (``World.land``'s ``off``). ``fresh_learner`` builds what a run trains with from ``RunSettings``, by the
run's own functions, with a small network (width ``WIDTH``).
"""

from __future__ import annotations

import math
import tempfile

import numpy as np

from planning.ballistics import landing_point, plan_release
from tossingbot.cell.config import CONFIG_DIR, load_cell
from tossingbot.learning.labels import StepLabels, label_step
from tossingbot.learning.learner import Learner
from tossingbot.learning.methods import get_method
from tossingbot.learning.model import build_model
from tossingbot.learning.replay import ReplayBuffer, Sample
from tossingbot.loop.settings import RunSettings, fresh_model_config, label_rules, trainer_config
from tossingbot.perception.heightmap import HeightmapStats, normalise

WIDTH = 0.0625  # the network's width multiplier: small, so that a test trains in seconds

H, W, RES = 64, 80, 0.005  # heightmap rows (y), columns (x), m per pixel
PHI = math.radians(30.0)  # the hammer's axis, from +x towards +y
COM_U = 0.05  # m: the centre of mass, along the axis from the head's outer face
LENGTH = 0.23  # m: head 3 cm + handle 20 cm
def hammer() -> tuple[np.ndarray, np.ndarray, list[tuple[int, int, float]]]:
    """(colour (H, W, 3) uint8, height (H, W) m, the grasp pixels on the axis as (row, col, u m))."""
    rows, cols = np.indices((H, W))
    x, y = (cols + 0.5 - W / 2) * RES, (rows + 0.5 - H / 2) * RES  # from the map centre, m
    a, b = np.cos(PHI), np.sin(PHI)
    u = a * x + b * y + LENGTH / 2  # along the axis, from the head's outer face
    v = -b * x + a * y  # across it
    head = (u >= 0) & (u < 0.03) & (np.abs(v) <= 0.04)
    handle = (u >= 0.03) & (u <= LENGTH) & (np.abs(v) <= 0.0125)
    color = np.full((H, W, 3), 90, np.uint8)  # the bin floor
    height = np.zeros((H, W), np.float32)
    color[handle], height[handle] = (150, 100, 50), 0.025
    color[head], height[head] = (70, 80, 110), 0.04
    on_axis = handle & (np.abs(v) <= RES / 2)
    grasps = [(int(i), int(j), float(u[i, j])) for i, j in zip(*np.nonzero(on_axis), strict=True)]
    return color, height, grasps


def holding_rotations(angles: list[float]) -> list[int]:
    """The rotations whose fingers close across the axis (within 25 deg of perpendicular): the grasps that hold."""
    return [r for r, th in enumerate(angles) if abs(math.sin(th - PHI)) > math.cos(math.radians(25.0))]


class World:
    """The cell's boxes and release, and the ballistic landing of an object thrown with a grasp offset."""

    def __init__(self):
        self.cell = load_cell()
        self.targets = self.cell.boxes.targets
        rel = self.cell.release
        self.releases = [plan_release(p, rel.c_d, rel.c_h, rel.gravity) for p in self.targets]

    def land(self, box: int, speed: float, off: float) -> tuple[np.ndarray, int | None]:
        """Where an object thrown at ``box`` with |v_xy| = ``speed`` (m/s) losing ``off`` comes down (m), and the
        box it is in (None: off the boxes)."""
        rel = self.releases[box]
        v_eff = max(speed - off, 1e-3)
        p = landing_point(rel.position, rel.velocity / rel.horizontal_speed * v_eff, 0.0, self.cell.release.gravity)
        b = self.cell.boxes
        d = p[None, :2] - self.targets[:, :2]
        c, s = np.cos(b.yaw), np.sin(b.yaw)
        inside = ((np.abs(c * d[:, 0] + s * d[:, 1]) <= b.size[0] / 2)
                  & (np.abs(-s * d[:, 0] + c * d[:, 1]) <= b.size[1] / 2))
        return p, (int(np.argmax(inside)) if inside.any() else None)

    def error(self, box: int, speed: float, off: float) -> float:
        """Horizontal distance (m) from the target to where the throw comes down."""
        return float(np.linalg.norm(self.land(box, speed, off)[0][:2] - self.targets[box, :2]))


def fresh_learner(world: World, seed: int, **overrides):
    """(learner, method, label rules, replay buffer) of a fresh run of ``RunSettings(**overrides)`` (Residual-physics
    unless ``method`` is given; width ``WIDTH``, fp32, seeded) in ``world``: the model, the trainer's settings and
    the label rules are the run's own (``fresh_model_config``, ``trainer_config``, ``label_rules``)."""
    settings = RunSettings(**{"method": "residual", "width": WIDTH, "precision": "fp32", "seed": seed, **overrides})
    stats = HeightmapStats.load(CONFIG_DIR / "heightmap_stats_sim.json")
    model = build_model("cpu", WIDTH, seed=seed, **fresh_model_config(settings, stats, world.cell))
    learner = Learner(model, lambda c, h: normalise(c, h, stats), trainer_config(settings))
    replay = ReplayBuffer(tempfile.mkdtemp(prefix="hammer-world-"), alpha=learner.cfg.replay_alpha, seed=seed)
    return learner, get_method(settings.method), label_rules(settings), replay


def label_throw(method, rules, world: World, box: int, target_condition: float, speed: float, explored: bool,
                in_box: int | None, p_hat: np.ndarray, crossing: np.ndarray) -> StepLabels:
    """The labels (``label_step``, the run's rules) of a held object thrown at ``box`` with |v_xy| = ``speed``
    (m/s) that came down in box ``in_box`` (None: off the boxes), its landing estimate ``p_hat`` and the fall frames'
    crossing ``crossing`` (m)."""
    return label_step(method, rules, target_condition=target_condition, holding=True, throw_success=in_box == box,
                      throw_explored=explored, executed_speed=speed, landing_box=in_box, p_hat=p_hat,
                      targets=world.targets, release_position=world.releases[box].position,
                      gravity=world.cell.release.gravity, crossing=crossing)


def store_and_train(learner: Learner, replay: ReplayBuffer, labels: StepLabels, color: np.ndarray,
                    height: np.ndarray, rotation: int, row: int, col: int, updates: int) -> bool:
    """Store the grasp (``rotation``, ``row``, ``col``) on the heightmap with ``labels`` and run ``updates`` SGD
    updates on prioritised samples, as a run's learner does; False (nothing stored) when nothing is labelled."""
    if labels.grasp_label is None and labels.throw_label is None:
        return False
    replay.add(Sample(color, height, rotation, row, col, labels.grasp_condition, labels.grasp_label,
                      labels.throw_label, throw_condition=labels.throw_condition))
    for _ in range(updates):
        s = replay.sample()
        replay.update_priority(s.id, learner.train_step(s)["priority"])
    return True


def command_line(argv: list[str], arms: dict, steps: int) -> tuple[list[str], list[int], int]:
    """(arm names, seeds, steps) of a learning test's command line ``[ARM ...] [seed=N ...] [steps=N]``: every arm,
    seed 0 and ``steps`` unless given."""
    seeds = [int(a[5:]) for a in argv if a.startswith("seed=")] or [0]
    steps = next((int(a[6:]) for a in argv if a.startswith("steps=")), steps)
    return [a for a in argv if not a.startswith(("seed=", "steps="))] or list(arms), seeds, steps
