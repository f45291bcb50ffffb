"""Deciding the next step ahead (``LoopConfig.decide`` "ahead"): as soon as the arm, throwing or on its way home,
is out of the side camera's view of the bin (``tossingbot.perception.arm_view.BinView``), the next step's
heightmap is captured, its target drawn (on a copy of the loop's generator) and its inference run in a worker
thread while the arm goes on. ``PickAndThrow.decide`` takes the result up when it is the decision it would make
now (no refill since, the same target draw) and makes the rest of its draws in the same order as when it
captures at home; otherwise the result is dropped. On a 2-core CPU the inference then competes with the
simulator, and deciding at home, the default, is faster (docs/BENCHMARKS.md, "The training loop"). With
``LoopConfig.decide`` "direct", a decision begun during the throw also spares the way home: ``PickAndThrow``
plans the next grasp from where the throw ended."""

from __future__ import annotations

import copy
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from drivers import profile
from tossingbot.learning.exploration import choose_target
from tossingbot.perception.heightmap import Heightmap

if TYPE_CHECKING:
    from tossingbot.loop.pick_and_throw import PickAndThrow


@dataclass
class AheadDecision:
    """The next step's decision begun during this step's motion (``DecideAhead.begin``)."""

    step: int
    heightmap: Heightmap
    target: tuple  # (box, target point, release, condition), drawn on ``rng``
    rng: np.random.Generator  # a copy of the loop's generator, advanced by the target's draw
    inference: Future  # -> ((grasp_prob, throw_out), wall clock when done)
    robot_t0: float  # robot clock (s) and wall clock (s) at the capture
    wall_t0: float


class DecideAhead:
    """The decision begun ahead for ``loop`` (at most one at a time) and the worker thread that infers it."""

    def __init__(self, loop: PickAndThrow):
        self.loop = loop
        self.pending: AheadDecision | None = None
        self._pool: ThreadPoolExecutor | None = None  # made on first use

    def take(self, k: int, reset: bool) -> AheadDecision | None:
        """The decision begun ahead for step ``k``, if it is the one made now: no refill since its capture, and its
        target the one drawn now (the same box and draws: the counts of hits unchanged since); else None. Either
        way nothing is pending afterwards."""
        ahead, self.pending = self.pending, None
        if ahead is None:
            return None
        fresh = copy.deepcopy(self.loop.rng)
        box = choose_target(self.loop.box_counts, fresh)
        if ahead.step != k or reset or box != ahead.target[0] or \
                fresh.bit_generator.state != ahead.rng.bit_generator.state:
            ahead.inference.result()  # let it finish (it may not be cancelled once running): then it is dropped
            return None
        return ahead

    def after_tick(self, q_traj, step: int | None, also=None, held_until: int = 0):
        """An ``after_tick`` for a motion after the grasp (joint targets ``q_traj``: the throw, the way home):
        ``also(k)`` every tick, and, with ``step`` (the next step's index) and from the first tick the arm, and an
        object in its fingers before tick ``held_until``, are out of the side camera's view
        (``BinView.first_clear_tick``), that step's decision begun (``begin``) unless one already is.
        None if there is nothing to do."""
        exit_k = None if step is None or self.pending is not None else \
            self.loop.view.first_clear_tick(q_traj, held_until=held_until)
        if exit_k is None:
            return also

        def tick(k: int) -> None:
            if also is not None:
                also(k)
            if k >= exit_k and self.pending is None:
                self.begin(step)

        return tick

    def begin(self, k: int) -> None:
        """Begin step ``k``'s decision now, with the arm out of the side camera's view: capture the heightmap, draw
        the target (on a copy of the generator), infer in the worker thread while the arm goes on."""
        loop = self.loop
        t0, w0 = loop.cell_io.now(), time.perf_counter()
        with profile.section("capture"):
            hm = loop.capture()
        rng = copy.deepcopy(loop.rng)
        target = loop.choose_target(rng)

        def infer() -> tuple:
            with profile.section("infer_ahead"):  # in its own thread, beside the motion
                maps = loop.owner.infer(hm.color, hm.height, target[3])
            return maps, time.perf_counter()

        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="decide-ahead")
        self.pending = AheadDecision(k, hm, target, rng, self._pool.submit(infer), t0, w0)

    def wait(self) -> None:
        """Wait for a pending inference to end (the model owner serves one caller at a time)."""
        if self.pending is not None:
            with profile.section("infer_wait"):
                self.pending.inference.result()
