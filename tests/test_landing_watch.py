"""``LandingWatch``: a throw's fall frames taken at the first control period at or after each is due."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from tossingbot.loop.landing_watch import LandingWatch

DT = 0.002  # s: the control period


class PeriodCell:
    """A cell whose clock moves in whole control periods, as the simulator's does (``wait`` rounds to periods)."""

    def __init__(self, t0: float) -> None:
        self.k0, self.k, self.waits = round(t0 / DT), 0, 0
        self.robot = SimpleNamespace(getStepTime=lambda: DT)
        self.overhead = SimpleNamespace(read=lambda: "after")

    def now(self) -> float:
        return (self.k0 + self.k) * DT

    def wait(self, seconds: float) -> None:
        self.waits += 1
        assert self.waits < 1000, "the watch waits without the clock moving"
        self.k += int(round(seconds / DT))

    def at_rest(self, since: float, box_only: bool = False) -> bool:
        return self.now() - since >= 0.3

    def truth(self):
        return None


def test_frames_due_within_half_a_period_are_waited_for_and_each_is_taken_once_it_is_due():
    cell = PeriodCell(t0=10.0)
    t = cell.now()
    times = t + np.array([0.0009, 0.0031, 0.0049, 0.05, 0.0507])  # less than half a period ahead, and between
    taken = []
    watch = LandingWatch(cell, "before", times, lambda: taken.append(cell.now()) or f"frame {len(taken)}")
    waited = watch.finish()
    assert watch.done and watch.during == [f"frame {i}" for i in range(1, 6)]
    assert all(now >= due - 1e-9 and now - due < DT for now, due in zip(taken, times, strict=True))
    assert np.isclose(waited, cell.now() - t)
