"""``LandingWatch``: a throw's landing as the overhead camera films it, polled while the arm does something else."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from tossingbot.cell.io import CellIO

REST_POLL = 0.05  # s between rest checks while the arm holds (as cell_io.settle() checks)


class LandingWatch:
    """A throw's landing as the overhead camera films it: the frame ``before`` the throw, the fall frames due at
    robot times ``times`` (``tossingbot.perception.landing.during_times`` after the release; taken by ``grab``),
    then, once the object has come to rest, the frame ``after`` and the simulator's truth (``truth``: a dict, or
    None on a real cell). ``released_at`` (robot time of the release, s) and ``flight_time`` (the planned flight's
    time to the target height, s) say where in the fall frames the object should cross that height. ``box_only``:
    the after frame is needed for the box the object ends in only, not its rest point (``CellIO.at_rest``).

    ``poll()`` takes the frames that are due and, with ``rest``, the after frame once ``CellIO.at_rest`` says so
    (from the last fall frame on): called after every control period of whatever the arm does meanwhile.
    ``finish()`` waits (robot time, the arm holding) for what is left.
    """

    def __init__(self, cell_io: CellIO, before, times: np.ndarray, grab, released_at: float = 0.0,
                 flight_time: float = 0.0, box_only: bool = False):
        self.cell_io, self.before, self.times, self._grab = cell_io, before, np.asarray(times, dtype=float), grab
        self.released_at, self.flight_time, self.box_only = float(released_at), float(flight_time), box_only
        self.during: list = []
        self.after = None
        self.truth: dict | None = None
        self.filmed_at: float | None = None  # robot time (s) of the last fall frame: the rest is awaited from it

    @property
    def done(self) -> bool:
        return self.after is not None

    def poll(self, _k: int | None = None, rest: bool = True) -> None:
        cell_io, during, times = self.cell_io, self.during, self.times
        now = cell_io.now()
        while len(during) < len(times) and now >= times[len(during)] - 1e-9:
            during.append(self._grab())
        if rest and self.after is None and len(during) == len(times):
            if self.filmed_at is None:
                self.filmed_at = now
            if cell_io.at_rest(self.filmed_at, self.box_only):
                self.take_after()

    def wait_for_frames(self) -> None:
        """Wait (robot time) until every fall frame is taken, each at the first control period at or after the time
        it is due (as ``poll`` takes them)."""
        cell_io = self.cell_io
        period = cell_io.robot.getStepTime()
        while len(self.during) < len(self.times):
            # at least one period: a cell waits whole periods, so a wait shorter than half of one passes no time
            # (and, before 2026-12-19, a frame due within half a period never came)
            cell_io.wait(max(self.times[len(self.during)] - cell_io.now(), period))
            self.poll(rest=False)

    def take_after(self) -> None:
        """The after frame and the truth, now."""
        self.after = self.cell_io.overhead.read()
        truth = self.cell_io.truth()
        self.truth = None if truth is None else asdict(truth)

    def finish(self) -> float:
        """Wait for the fall frames left, then for the object's rest, and take the after frame; returns the robot
        time waited (s)."""
        cell_io = self.cell_io
        t0 = cell_io.now()
        self.wait_for_frames()
        if self.filmed_at is None:
            self.filmed_at = cell_io.now()
        while not self.done:
            if cell_io.at_rest(self.filmed_at, self.box_only):
                self.take_after()
            else:
                cell_io.wait(REST_POLL)
        return cell_io.now() - t0
