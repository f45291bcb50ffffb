"""throw-fit: a run's throwing head against its own replay's throw labels."""

from dataclasses import asdict

import numpy as np
import pytest

from tossingbot.analysis.throw_fit import format_throw_fit, throw_fit
from tossingbot.learning.checkpoint_file import save_checkpoint
from tossingbot.learning.learner import Learner, TrainerConfig
from tossingbot.learning.model import build_model
from tossingbot.learning.replay import ReplayBuffer, Sample
from tossingbot.loop.settings import RunSettings, save_settings


def _run_dir(tmp_path, labels):
    save_settings(RunSettings(objects=["hammers"], width=0.0625), tmp_path)
    model = build_model("cpu", width=0.0625, seed=0)
    state = Learner(model, lambda c, h: c, TrainerConfig()).state_dict()
    save_checkpoint(tmp_path / "checkpoint.pt", {**state, "model_config": asdict(model.config)})
    replay = ReplayBuffer(tmp_path / "replay")
    rng = np.random.default_rng(0)
    for label in labels:
        color = rng.integers(0, 255, (36, 44, 3), dtype=np.uint8)
        height = rng.random((36, 44)).astype(np.float32) * 0.05
        replay.add(Sample(color, height, 3, 10, 20, 1.5, 1, label, throw_condition=1.7))
    return tmp_path


def test_a_fresh_residual_fits_none_of_its_labels(tmp_path):
    """A fresh throwing head outputs 0 (its last layer starts at zero), so each bin's mean output is 0 whatever the
    labels; the bins count the newest samples with a throw label only."""
    run = _run_dir(tmp_path, [0.1, None, 0.3, 0.7, 0.05])
    r = throw_fit(run, samples=3)
    assert r["samples"] == 3 and r["label_mean"] == pytest.approx((0.3 + 0.7 + 0.05) / 3)
    assert [b["n"] for b in r["bins"]] == [1, 1, 1]
    assert r["eval_mean"] == r["train_mean"] == 0.0 and r["corr_eval"] is None  # a constant output: no correlation
    assert "correlation with the label: -" in format_throw_fit("run", r)
    with pytest.raises(ValueError, match="samples must be >= 1, got 0"):
        throw_fit(run, samples=0)


def test_a_replay_without_throw_labels_is_refused(tmp_path):
    with pytest.raises(ValueError, match="the replay holds no throw labels"):
        throw_fit(_run_dir(tmp_path, [None, None]))


def test_the_command_prints_the_fit_and_writes_json(tmp_path, capsys):
    import json

    from tossingbot.cli import main

    (tmp_path / "run").mkdir()
    run = _run_dir(tmp_path / "run", [0.1, 0.6])
    out = tmp_path / "fit.json"
    assert main(["throw-fit", str(run), "--json", str(out)]) == 0
    assert "against its 2 newest throw labels" in capsys.readouterr().out
    assert json.loads(out.read_text())[str(run)]["samples"] == 2
    assert main(["throw-fit", str(tmp_path / "nowhere")]) == 2  # no run.json: the error names it
