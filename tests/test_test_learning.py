"""Test mode's online learning in the loop (``run_loop(learn_online=True)``): each step's own sample trains the
network once, except a step from before the bin's last refill, whose network was put back."""

from dataclasses import dataclass

import pytest

from tossingbot.loop.records import StepRecord
from tossingbot.loop.run_loop import run_loop


@dataclass
class _Decision:
    step: int
    reset: bool


class _Owner:
    def __init__(self):
        self.stored, self.learned, self.restores = [], [], 0

    def store(self, sample):
        self.stored.append(sample)

    def learn(self, sample):
        self.learned.append(sample)

    def restore(self):
        self.restores += 1

    def stats(self):
        return {"train_steps": len(self.learned)}

    def checkpoint(self, path, extra):
        pass


class _Loop:
    """Steps whose samples come one step late (a throw's landing is tracked during the next step), the bin
    refilled at the decisions in ``refills``, as ``PickAndThrow`` does."""

    def __init__(self, refills):
        self.owner, self.refills = _Owner(), set(refills)
        self.on_refill, self.last_grasp_view, self._late = None, None, None

    def decide(self, k):
        if k in self.refills and self.on_refill is not None:
            self.on_refill()
        return _Decision(k, k in self.refills)

    def _done(self, k):
        return StepRecord(step=k, method="residual", epsilon=0.0, target_box=0, grasp={}, grasp_success=False), k

    def execute_step(self, dec, track_now=False, decide_next=None):
        done, self._late = ([] if self._late is None else [self._late]), self._done(dec.step)
        if track_now:
            done, self._late = [*done, self._late], None
        return done

    def finish(self):
        done, self._late = ([] if self._late is None else [self._late]), None
        return done

    def resume_state(self, next_step):
        return {"step": next_step}


@pytest.mark.parametrize("learn_online", [True, False])
def test_each_step_learns_once_except_one_from_before_a_refill(tmp_path, learn_online):
    loop = _Loop(refills={3})
    loop.on_refill = loop.owner.restore
    records = run_loop(loop, 6, 0, tmp_path, checkpoint_every=100, learn_online=learn_online)
    assert [r.step for r in records] == [0, 1, 2, 3, 4, 5]
    assert loop.owner.stored == [0, 1, 2, 3, 4, 5]  # every sample is stored either way
    # step 2's sample arrives after step 3's refill put the network back: it would train the next fill's network
    assert loop.owner.learned == ([0, 1, 3, 4, 5] if learn_online else [])
    assert loop.owner.restores == 1


def test_a_training_run_refuses_test_mode_s_online_learning_and_a_bad_choice_is_named(tmp_path):
    from tossingbot.loop.run import run
    from tossingbot.loop.settings import RunSettings

    with pytest.raises(ValueError, match="test_learning 'online' is test mode's"):
        run(RunSettings(test_learning="online"), 1, tmp_path / "r")
    assert not (tmp_path / "r").exists()  # nothing written
    with pytest.raises(ValueError, match=r"test_learning must be one of \('none', 'online'\), got 'sometimes'"):
        RunSettings(test_learning="sometimes")
