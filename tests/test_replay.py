import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from tossingbot.learning.replay import ReplayBuffer, Sample


def sample(i: int, label: int = 1) -> Sample:
    rng = np.random.default_rng(i)
    return Sample(color=rng.integers(0, 255, (140, 180, 3), dtype=np.uint8),
                  height=rng.random((140, 180), dtype=np.float32) * 0.1, rotation=i % 16, row=i % 140, col=i % 180,
                  condition=1.5 + 0.01 * i, grasp_label=label, throw_label=0.1 * i if label else None,
                  meta={"step": i})


def test_round_trip_and_resume(tmp_path):
    rb = ReplayBuffer(tmp_path)
    for i in range(5):
        assert rb.add(sample(i, label=i % 2)) == i
    s = rb.get(3)
    ref = sample(3, label=1)
    np.testing.assert_array_equal(s.color, ref.color)
    np.testing.assert_array_equal(s.height, ref.height)
    assert (s.rotation, s.row, s.col, s.grasp_label, s.throw_label, s.meta) == (3, 3, 3, 1, pytest.approx(0.3),
                                                                                {"step": 3})
    rb.update_priority(2, 0.5)
    again = ReplayBuffer(tmp_path)  # resume from disk
    assert len(again) == 5 and again.ids == [0, 1, 2, 3, 4]
    assert again._priority[2] == 0.5 and again._priority[0] == float("inf")
    assert again.add(sample(5)) == 5


def test_rank_based_power_law(tmp_path):
    rb = ReplayBuffer(tmp_path, alpha=1.0, seed=0)
    for i in range(4):
        rb.add(sample(i))
    for i, pr in enumerate([0.1, 3.0, 0.5, 2.0]):
        rb.update_priority(i, pr)
    ids, p = rb.rank_probabilities()
    assert ids.tolist() == [1, 3, 2, 0]  # highest priority first
    np.testing.assert_allclose(p, np.array([1, 1 / 2, 1 / 3, 1 / 4]) / sum([1, 1 / 2, 1 / 3, 1 / 4]))
    counts = np.bincount([rb.sample().id for _ in range(2000)], minlength=4)
    assert counts[1] > counts[3] > counts[2] > counts[0]
    assert rb.sample().id in range(4)


def test_new_samples_are_replayed_first(tmp_path):
    rb = ReplayBuffer(tmp_path, alpha=5.0)
    for i in range(3):
        rb.add(sample(i))
        rb.update_priority(i, 1.0)
    rb.add(sample(3))
    ids, _ = rb.rank_probabilities()
    assert ids[0] == 3


def test_torn_index_line_and_orphan_sample_are_ignored(tmp_path):
    rb = ReplayBuffer(tmp_path)
    for i in range(3):
        rb.add(sample(i))
    with open(tmp_path / "index.jsonl", "a") as f:
        f.write('{"id": 3, "rotation": 1, "ro')  # a crash mid-line
    (tmp_path / "samples" / "000000004.npz").write_bytes(b"partial")  # an npz whose index line never came
    again = ReplayBuffer(tmp_path)
    assert again.ids == [0, 1, 2]
    assert again.add(sample(3)) == 3
    again.update_priority(3, 0.5)
    with open(tmp_path / "priorities.jsonl", "a") as f:
        f.write('{"id": 3, "prio')  # a crash mid-line of the priorities too
    assert again.add(sample(4)) == 4  # its line is not glued to the torn one: it is there after a reopen
    again.update_priority(4, 0.25)
    third = ReplayBuffer(tmp_path)
    assert third.ids == [0, 1, 2, 3, 4] and third.get(4).meta == {"step": 4}
    assert third._priority[3] == 0.5 and third._priority[4] == 0.25


def test_an_unreadable_sample_is_an_error_naming_its_file(tmp_path):
    rb = ReplayBuffer(tmp_path)
    rb.add(sample(0))
    (tmp_path / "samples" / "000000000.npz").write_bytes(b"PK\x03\x04 not a zip")
    with pytest.raises(ValueError, match=r"replay sample .*000000000.npz cannot be read"):
        ReplayBuffer(tmp_path).get(0)


def test_kill_minus_9_loses_at_most_the_step_in_flight(tmp_path):
    """A writer process is SIGKILLed while appending; everything it completed is there and readable."""
    code = textwrap.dedent(f"""
        import sys, numpy as np
        sys.path.insert(0, {str(os.getcwd())!r})
        from tests.test_replay import sample
        from tossingbot.learning.replay import ReplayBuffer
        rb = ReplayBuffer({str(tmp_path)!r})
        i = 0
        while True:
            rb.add(sample(i)); print(i, flush=True); i += 1
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    done = [int(proc.stdout.readline()) for _ in range(8)]
    proc.kill()
    proc.wait()
    rb = ReplayBuffer(tmp_path)
    assert set(done) <= set(rb.ids) and len(rb) <= done[-1] + 2
    for sid in rb.ids:
        rb.get(sid)  # every indexed sample loads
    lines = (tmp_path / "index.jsonl").read_text().splitlines()
    assert all(json.loads(x)["id"] in rb.ids for x in lines if x.endswith("}"))


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="alpha"):
        ReplayBuffer(tmp_path, alpha=float("nan"))
    rb = ReplayBuffer(tmp_path)
    with pytest.raises(IndexError, match="empty"):
        rb.sample()
    rb.add(sample(0))
    with pytest.raises(ValueError, match="priority"):
        rb.update_priority(0, -1.0)
