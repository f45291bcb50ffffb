"""The learning methods of Sec. VII-B as registered objects: what differs between them, and nothing else.

A ``Method`` says how the throwing module is used: which scalar conditions the network (``condition``), how
the throwing head's output becomes a release speed, epsilon-greedily (``throw_speed``), how a throw is
labelled (``throw_label``), whether its throws train the throwing head (``trains_throw``) and what it does to a
fresh model before the first step (``pretrain``). Speeds are horizontal release speeds |v_xy| (m/s), the
quantity the throwing module predicts; distances are the horizontal distance d (m) from the release position
to the target.

- ``residual`` (Residual-physics, ours): |v_xy| = v_hat + delta, delta from the throwing head, which is
  conditioned on v_hat.
- ``physics`` (Physics-only): |v_xy| = v_hat, never explored; the grasping head is still learned (its
  throwing head is not trained).
- ``regression`` (Regression): |v_xy| = the throwing head's output, conditioned on d instead of v_hat.
- ``regression-pop`` (Regression-PoP): Regression whose throwing head was first pre-trained to output v_hat
  (physics), by ``tossingbot.learning.pretraining`` before a fresh run's first step; online it acts and
  learns as Regression.

The registry ``METHODS`` maps a method's name (the run setting ``method``, ``--method``, and the value in the
step log) to its object. A new method is one subclass of ``Method`` and one ``register_method`` call.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np

from planning.ballistics import BallisticRelease, plan_release

MIN_SPEED = 1e-3  # m/s: the slowest release speed a method's greedy choice is clipped to
#: ``throw_speed``'s ``explore`` from the run setting ``throw_exploration``: "method" (the method's own
#: ``explores_throws``), "epsilon" (every method, Physics-only included: the paper's "when executing a throw, the
#: robot has an epsilon chance to explore a random positive release velocity", Sec. VI) or "none" (no method)
THROW_EXPLORATIONS = {"method": None, "epsilon": True, "none": False}
EXPLORE_FLOOR = 0.2  # an explored speed is drawn uniformly from (EXPLORE_FLOOR v_max, v_max]


class Method(ABC):
    """One learning method. Subclasses set ``name`` and ``title`` and implement ``greedy_speed`` and
    ``throw_label``; the rest has defaults (conditioned on v_hat, throws explored, throws trained, no
    pre-training)."""

    name: str = ""  # the run setting and step-log value, e.g. "residual"
    title: str = ""  # the paper's name, e.g. "Residual-physics"
    conditions_on_distance: bool = False  # the network's scalar: d (m) if True, else v_hat (m/s)
    explores_throws: bool = True  # epsilon-greedy throws; False: always the greedy speed, no random draw
    trains_throw: bool = True  # its throw labels train the throwing head (False: ``throw_label`` is None)

    def condition(self, v_hat: float, d: float) -> float:
        """The scalar the network is conditioned on for a throw whose physics speed is ``v_hat`` (m/s) over the
        horizontal distance ``d`` (m): d for methods conditioned on distance, else v_hat. At the step's target it
        conditions inference and the grasp loss; at a labelled throw's landing point (that landing's v_hat and d)
        the throw loss (``tossingbot.learning.labels.label_step``)."""
        return float(d) if self.conditions_on_distance else float(v_hat)

    def target_condition(self, target, release) -> tuple[BallisticRelease, float]:
        """The physics release that lands on ``target`` (m, base frame) under the cell's release constants
        ``release`` (``c_d``, ``c_h`` in m, ``gravity`` in m/s^2), and the network's condition for a throw there
        (``condition`` of its v_hat and of the horizontal distance from the release point to the target)."""
        p = np.asarray(target, dtype=float)
        rel = plan_release(p, release.c_d, release.c_h, release.gravity)
        return rel, self.condition(rel.horizontal_speed, float(np.linalg.norm(p[:2] - rel.position[:2])))

    @abstractmethod
    def greedy_speed(self, v_hat: float, throw_out: float) -> float:
        """The release speed |v_xy| (m/s, before clipping) the method throws unexplored, from the physics
        speed ``v_hat`` (m/s) and the throwing head's output ``throw_out`` at the chosen grasp."""

    def throw_speed(self, v_hat: float, throw_out: float, epsilon: float, rng: np.random.Generator,
                    v_max: float, explore: bool | None = None) -> tuple[float, bool]:
        """(|v_xy| in m/s, explored). With probability ``epsilon`` (one ``rng.random()`` draw, only if throws
        are explored: ``explore``, or the method's ``explores_throws`` when it is None) a random speed
        ``rng.uniform(0.2 v_max, v_max)``; otherwise ``greedy_speed`` clipped to [1e-3, ``v_max``] m/s (no further
        draw)."""
        if (self.explores_throws if explore is None else explore) and rng.random() < epsilon:
            return float(rng.uniform(EXPLORE_FLOOR * v_max, v_max)), True
        return float(np.clip(self.greedy_speed(v_hat, throw_out), MIN_SPEED, v_max)), False

    @abstractmethod
    def throw_label(self, executed_speed: float, v_hat_at_landing: float) -> float | None:
        """The throw label (m/s) of a throw with |v_xy| = ``executed_speed`` that landed where physics says
        |v_xy| = ``v_hat_at_landing`` lands; None when the method trains no throw (``trains_throw`` False)."""

    @property
    def pretrains(self) -> bool:
        """Whether the method pre-trains a fresh model (it overrides ``pretrain``)."""
        return type(self).pretrain is not Method.pretrain

    def pretrain(self, learner, scenes: Callable[[int], list[tuple[np.ndarray, np.ndarray]]], cell, settings,
                 progress: Callable[[int, int, float], None] | None = None) -> dict | None:
        """Pre-train a fresh model before a run's first step; returns a JSON-ready summary, or None when the
        method has no pre-training (the default: nothing is done, ``scenes`` is not called).

        ``learner``: the run's ``tossingbot.learning.learner.Learner``; ``scenes(n)``: n (color (H, W, 3) uint8,
        height (H, W) m) heightmaps of fresh bin fills of the cell; ``cell``: the ``Cell``; ``settings``: the
        run's ``RunSettings``; ``progress(k, n, loss)``: called after update k of n."""
        return None

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


class ResidualPhysics(Method):
    """Residual-physics (ours): v_hat plus the throwing head's residual delta, conditioned on v_hat."""

    name, title = "residual", "Residual-physics"

    def greedy_speed(self, v_hat: float, throw_out: float) -> float:
        return v_hat + throw_out

    def throw_label(self, executed_speed: float, v_hat_at_landing: float) -> float:
        """The residual delta_bar = executed speed - v_hat at the landing point (m/s)."""
        return float(executed_speed - v_hat_at_landing)


class PhysicsOnly(Method):
    """Physics-only: always throws v_hat. Its throws are never explored (it has no throw to learn, so a random
    throw would only waste a good grasp) and train nothing (its throwing head is unused, so its replay
    priorities are its grasp losses alone); its grasps are learned as for the other methods."""

    name, title = "physics", "Physics-only"
    explores_throws = False
    trains_throw = False

    def greedy_speed(self, v_hat: float, throw_out: float) -> float:
        return v_hat

    def throw_label(self, executed_speed: float, v_hat_at_landing: float) -> None:
        return None


class Regression(Method):
    """Regression: the throwing head's output is the speed, conditioned on the distance d."""

    name, title = "regression", "Regression"
    conditions_on_distance = True

    def greedy_speed(self, v_hat: float, throw_out: float) -> float:
        return throw_out

    def throw_label(self, executed_speed: float, v_hat_at_landing: float) -> float:
        """The executed speed itself (m/s); the sample is conditioned on the landing point's distance."""
        return float(executed_speed)


class RegressionPoP(Regression):
    """Regression-PoP: Regression whose throwing head is first pre-trained on the physics v_hat(d)
    (``tossingbot.learning.pretraining``); online it acts and learns as Regression."""

    name, title = "regression-pop", "Regression-PoP"

    def pretrain(self, learner, scenes, cell, settings, progress=None) -> dict:
        """``pretrain_on_physics`` on ``settings.pop_scenes`` bin fills for ``settings.pop_updates`` updates,
        drawing from a generator seeded with ``settings.seed``; returns its summary."""
        from tossingbot.learning.pretraining import PhysicsPretraining, pretrain_on_physics

        heightmaps = scenes(settings.pop_scenes)
        cfg = PhysicsPretraining(updates=settings.pop_updates, seed=settings.seed)
        return pretrain_on_physics(learner, heightmaps, cell, cfg, progress=progress)


METHODS: dict[str, Method] = {}


def register_method(method: Method) -> Method:
    """Add ``method`` to ``METHODS`` under its name; returns it. Refuses a name already registered."""
    if not isinstance(method, Method):
        raise TypeError(f"register_method needs a Method instance, got {method!r}")
    if not method.name:
        raise ValueError(f"{type(method).__name__} has no name")
    if method.name in METHODS:
        raise ValueError(f"a method named {method.name!r} is already registered ({METHODS[method.name]!r})")
    METHODS[method.name] = method
    return method


def unregister_method(name: str) -> Method:
    """Remove the method named ``name`` from ``METHODS`` (a test's method, or one to replace); returns it."""
    get_method(name)
    return METHODS.pop(name)


@contextmanager
def registered(method: Method) -> Iterator[Method]:
    """``method`` registered for the duration of a ``with`` block, removed afterwards."""
    register_method(method)
    try:
        yield method
    finally:
        unregister_method(method.name)


def get_method(name: str) -> Method:
    """The registered method named ``name``; ValueError naming it and the registered names otherwise."""
    try:
        return METHODS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown method {name!r}; choose one of {', '.join(METHODS)}") from None


for _m in (ResidualPhysics(), PhysicsOnly(), Regression(), RegressionPoP()):
    register_method(_m)
del _m
