"""Cheap wall-clock and CPU timers by name, for profiling the training loop (``tossingbot bench loop``).

Off by default: ``ACTIVE`` is None and an instrumented call costs one global lookup (``section`` returns a
shared no-op context; the hot paths of the simulator test ``ACTIVE is None`` themselves). ``profiling(Profile())``
switches it on in this process for the ``with`` block; the drivers and the loop then add to it:

- components (``Profile.add``): the physics (``stepSimulation``), renders (``getCameraImage``), the
  protective-stop contact query, planning, the landing tracker, ...; a component timed inside an open
  ``section`` is also attributed to that section (``Profile.inside``), so a section's own overhead is its wall
  time less the components inside it;
- sections (``Profile.section(name)``, a ``with`` block): the loop's phases (decide, the motions, the owner's
  requests, IO), each with its wall time and the CPU time of the thread that ran it (``time.thread_time``: the
  torch worker threads of an inference are not in it; ``Profile.process_cpu`` is the whole process);
- steps (``Profile.step``): one record per loop step (wall, process CPU, robot time, outcome), which
  ``tossingbot bench loop`` turns into medians.

Times are seconds. Threads may add concurrently (one lock; the open sections are per thread). Every timer reads
the thread's CPU clock (a system call, where a loaded machine preempts the thread) before the wall clock at both
ends, so the wall time a preemption costs counts in the interval that ran before it.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections import defaultdict
from collections.abc import Iterator

ACTIVE: Profile | None = None  # the profile being recorded in this process, or None (off)


class _Section:
    __slots__ = ("_c0", "_name", "_prof", "_w0")

    def __init__(self, prof: Profile, name: str):
        self._prof, self._name = prof, name

    def __enter__(self) -> _Section:
        self._prof._stack().append(self._name)
        self._c0 = time.thread_time()  # CPU first: a busy machine preempts at the syscall's return (not timed here)
        self._w0 = time.perf_counter()
        return self

    def __exit__(self, *exc) -> None:
        cpu = time.thread_time() - self._c0  # then wall: a preemption at this syscall's return counts here
        wall = time.perf_counter() - self._w0
        prof = self._prof
        stack = prof._stack()
        stack.pop()
        prof._record(prof.sections, self._name, wall, cpu, stack[-1] if stack else None)


class Profile:
    """Accumulated wall and CPU seconds and counts, by section and by component; see the module docstring."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._local = threading.local()
        self.sections: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0, 0])  # name -> [wall, cpu, count]
        self.components: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0, 0])
        self.inside: dict[tuple[str, str], list[float]] = defaultdict(lambda: [0.0, 0.0, 0])  # (section, name)
        self.steps: list[dict] = []
        self.marks: list[dict] = []
        self.wall0, self.cpu0 = time.perf_counter(), time.process_time()

    def _stack(self) -> list[str]:
        stack = getattr(self._local, "stack", None)
        if stack is None:
            stack = self._local.stack = []
        return stack

    def _record(self, table: dict, name: str, wall: float, cpu: float, parent: str | None, n: int = 1) -> None:
        with self._lock:
            row = table[name]
            row[0] += wall
            row[1] += cpu
            row[2] += n
            if parent is not None:
                row = self.inside[(parent, name)]
                row[0] += wall
                row[1] += cpu
                row[2] += n

    def section(self, name: str) -> _Section:
        """A ``with`` block timed as section ``name`` (nested sections count in their parent as components do)."""
        return _Section(self, name)

    def add(self, name: str, wall: float, cpu: float = 0.0, n: int = 1) -> None:
        """Add ``wall`` and ``cpu`` seconds (and ``n`` calls) to component ``name``, and to the innermost section
        open in this thread."""
        stack = self._stack()
        self._record(self.components, name, wall, cpu, stack[-1] if stack else None, n)

    def step(self, **record) -> None:
        """Append one loop step's record (JSON-ready values); an ``kind="iteration"`` record also marks the totals
        so far (``marks``: one ``totals()`` per iteration, e.g. to leave a warm-up iteration out)."""
        with self._lock:
            self.steps.append(record)
            if record.get("kind") == "iteration":
                self.marks.append(self._totals())

    def _totals(self) -> dict:
        return {"sections": {k: list(v) for k, v in self.sections.items()},
                "components": {k: list(v) for k, v in self.components.items()},
                "inside": {k: list(v) for k, v in self.inside.items()}}

    def totals(self) -> dict:
        """The accumulated tables now (copies): ``sections``, ``components`` {name: [wall, cpu, count]} and
        ``inside`` {(section, name): [wall, cpu, count]}."""
        with self._lock:
            return self._totals()

    def process_cpu(self) -> float:
        """CPU seconds of this process (every thread) since the profile was made."""
        return time.process_time() - self.cpu0

    def report(self) -> dict:
        """Everything recorded, JSON-ready: ``sections`` / ``components`` {name: {wall_s, cpu_s, count}},
        ``inside`` {section: {component: {...}}}, ``steps``, and the profile's wall and process CPU seconds."""
        def rows(table: dict) -> dict:
            return {k: {"wall_s": v[0], "cpu_s": v[1], "count": int(v[2])} for k, v in sorted(table.items())}

        with self._lock:
            inside: dict[str, dict] = {}
            for (sec, name), v in sorted(self.inside.items()):
                inside.setdefault(sec, {})[name] = {"wall_s": v[0], "cpu_s": v[1], "count": int(v[2])}
            return {"sections": rows(self.sections), "components": rows(self.components), "inside": inside,
                    "steps": list(self.steps), "wall_s": time.perf_counter() - self.wall0,
                    "process_cpu_s": self.process_cpu()}


class _Off:
    __slots__ = ()

    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc) -> None:
        return None


_OFF = _Off()


def section(name: str):
    """``ACTIVE.section(name)`` when profiling, else a no-op ``with`` block."""
    prof = ACTIVE
    return _OFF if prof is None else prof.section(name)


@contextlib.contextmanager
def profiling(profile: Profile) -> Iterator[Profile]:
    """Record into ``profile`` for the ``with`` block (this process; the previous profile, if any, after it)."""
    global ACTIVE
    previous, ACTIVE = ACTIVE, profile
    try:
        yield profile
    finally:
        ACTIVE = previous
