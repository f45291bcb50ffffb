"""Shipped weights: export a run's checkpoint, start runs and evaluations from it, and pick it by default."""

import json

import pytest
import torch

from tossingbot.cli import build_parser, main
from tossingbot.cli.run_commands import checkpoint_to_load, settings_from_args
from tossingbot.learning import pretrained
from tossingbot.learning.checkpoint_file import load_checkpoint

FAST = ["--width", "0.0625", "--threads", "1"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "r"
    assert main(["run", "--steps", "1", "--out", str(out), "--seed", "4", "--from-scratch", *FAST]) == 0
    return out


def test_export_keeps_the_weights_and_drops_the_optimiser(run_dir, tmp_path):
    slim, info = tmp_path / "w.pt", tmp_path / "w.json"
    assert main(["export-weights", str(run_dir / "checkpoint.pt"), "--out", str(slim), "--json", str(info)]) == 0
    full, small = load_checkpoint(run_dir / "checkpoint.pt"), load_checkpoint(slim)
    assert "optimizer" in full and "optimizer" not in small
    assert small["model_config"]["width"] == 0.0625 and small["run_steps"] == 1
    for k, v in full["model"].items():
        assert torch.equal(v, small["model"][k]), k
    assert slim.stat().st_size < (run_dir / "checkpoint.pt").stat().st_size
    assert json.loads(info.read_text())["settings"]["method"] == "residual"
    again = tmp_path / "w2.pt"  # exporting exported weights again (to rewrite their JSON) keeps their step count
    assert pretrained.export_weights(slim, again)["run_steps"] == 1


def test_export_with_the_optimiser_keeps_it_for_a_continued_run(run_dir, tmp_path, capsys):
    from tossingbot.learning.learner import Learner
    from tossingbot.learning.model import build_model

    full, kept = load_checkpoint(run_dir / "checkpoint.pt"), tmp_path / "w.pt"
    assert main(["export-weights", str(run_dir / "checkpoint.pt"), "--out", str(kept), "--with-optimizer"]) == 0
    assert "with the optimiser's state" in capsys.readouterr().out
    state = load_checkpoint(kept)
    assert state["optimizer"]["state"].keys() == full["optimizer"]["state"].keys()
    learner = Learner(build_model("cpu", 0.0625, seed=0, **{k: state["model_config"][k] for k in (
        "num_rotations", "rotation_span")}), lambda x: x, device="cpu")
    learner.load_state_dict(state)  # the momentum buffers are the run's
    k = next(iter(full["optimizer"]["state"]))
    buf = learner.opt.state_dict()["state"][k]["momentum_buffer"]
    assert torch.equal(buf, full["optimizer"]["state"][k]["momentum_buffer"])
    slim = tmp_path / "slim.pt"
    pretrained.export_weights(run_dir / "checkpoint.pt", slim)
    assert main(["export-weights", str(slim), "--out", str(tmp_path / "x.pt"), "--with-optimizer"]) == 2
    assert "holds no optimiser state" in capsys.readouterr().err


def test_eval_from_exported_weights_rebuilds_the_network_and_checks_the_width(run_dir, tmp_path, capsys):
    slim = tmp_path / "w.pt"
    pretrained.export_weights(run_dir / "checkpoint.pt", slim)
    # no --width: the network is rebuilt at the weights' width (the CPU default would be 0.25)
    assert main(["eval", "--checkpoint", str(slim), "--steps", "1", "--threads", "1"]) == 0
    assert main(["eval", "--checkpoint", str(slim), "--steps", "1", "--width", "0.25"]) == 2
    assert "differs from the checkpoint" in capsys.readouterr().err


def test_the_shipped_weights_are_the_default_unless_told_otherwise(tmp_path, monkeypatch):
    parser = build_parser()
    monkeypatch.setattr(pretrained, "CHECKPOINT_DIR", tmp_path)

    def _checkpoint_from(argv: list[str]) -> str | None:
        args = parser.parse_args(argv)
        return checkpoint_to_load(args, settings_from_args(args).method)

    assert _checkpoint_from(["run"]) is None  # nothing ships in tmp_path
    (tmp_path / "residual-seen.pt").write_bytes(b"")
    assert _checkpoint_from(["run"]) == str(tmp_path / "residual-seen.pt")
    assert _checkpoint_from(["eval"]) == str(tmp_path / "residual-seen.pt")
    assert _checkpoint_from(["run", "--method", "physics"]) is None
    assert _checkpoint_from(["run", "--from-scratch"]) is None
    assert _checkpoint_from(["run", "--resume", "x"]) is None  # resume: the run's own checkpoint
    assert _checkpoint_from(["run", "--checkpoint", "c.pt"]) == "c.pt"


def test_unreadable_or_foreign_weights_are_clear_errors(tmp_path, capsys):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    assert main(["eval", "--checkpoint", str(bad), "--steps", "1"]) == 2
    assert "cannot be read" in capsys.readouterr().err
    with pytest.raises(ValueError, match="fields this code does not know"):
        pretrained.model_config_of({"model_config": {"width": 1.0, "dropout": 0.5}})
    with pytest.raises(ValueError, match="no 'model_config'"):
        pretrained.model_config_of({})


def test_nan_foreign_or_misshapen_weights_are_refused_before_anything_moves(run_dir, tmp_path, capsys):
    state = load_checkpoint(run_dir / "checkpoint.pt")
    name = next(k for k, v in state["model"].items() if v.is_floating_point())
    nan = {**state, "model": {**state["model"], name: torch.full_like(state["model"][name], float("nan"))}}
    torch.save(nan, tmp_path / "nan.pt")
    assert main(["eval", "--checkpoint", str(tmp_path / "nan.pt"), "--steps", "1"]) == 2
    assert f"weight '{name}' has" in capsys.readouterr().err
    short = {**state, "model": {k: v for k, v in state["model"].items() if k != name}}
    with pytest.raises(ValueError, match=r"its weights do not fit the network its config describes \(1 missing"):
        pretrained.model_of_checkpoint(short, "short.pt")
    torch.save([1, 2], tmp_path / "list.pt")
    with pytest.raises(ValueError, match=r"list.pt holds a list, not a checkpoint's dict"):
        load_checkpoint(tmp_path / "list.pt")


def test_the_run_steps_of_a_file_are_read_where_each_kind_keeps_them():
    assert pretrained.run_steps_of({"run_state": {"step": 3}, "run_steps": 9}) == 3  # a run's checkpoint
    assert pretrained.run_steps_of({"run_state": {"logged": 7, "actors": [{"step": 4}, {"step": 3}]}}) == 7
    assert pretrained.run_steps_of({"run_steps": 5}) == 5  # exported weights
    assert pretrained.run_steps_of({}) == 0


def _snapshot(run_dir, path, shift: float, run_steps: int, **changes):
    """Exported weights of ``run_dir`` with every floating-point tensor + ``shift``, at ``run_steps`` steps."""
    state = load_checkpoint(run_dir / "checkpoint.pt")
    pretrained.export_weights(run_dir / "checkpoint.pt", path)
    slim = load_checkpoint(path)
    slim["model"] = {k: v + shift if v.is_floating_point() else v + run_steps for k, v in state["model"].items()}
    slim["run_steps"], slim["train_steps"] = run_steps, 3 * run_steps
    for k, v in changes.items():
        slim[k] = v
    torch.save(slim, path)
    return slim


def test_averaged_weights_are_the_mean_of_a_runs_snapshots_and_say_so(run_dir, tmp_path, capsys):
    late, early = _snapshot(run_dir, tmp_path / "b.pt", 0.3, 20), _snapshot(run_dir, tmp_path / "a.pt", 0.1, 10)
    out, info = tmp_path / "avg.pt", tmp_path / "avg.json"
    # given newest first: the order does not matter, the file lists them oldest first
    assert main(["average-weights", str(tmp_path / "b.pt"), str(tmp_path / "a.pt"), "--out", str(out),
                 "--json", str(info)]) == 0
    assert "the mean of 2 snapshots at 10, 20 steps" in capsys.readouterr().out
    avg = load_checkpoint(out)
    for k, v in avg["model"].items():
        if v.is_floating_point():
            assert v.dtype == late["model"][k].dtype
            assert torch.allclose(v, (early["model"][k] + late["model"][k]) / 2, atol=1e-6), k
        else:  # counters (batch norm's tracked batches) are the newest snapshot's
            assert torch.equal(v, late["model"][k]), k
    assert "optimizer" not in avg and avg["run_steps"] == 20 and avg["train_steps"] == 60
    assert [a["run_steps"] for a in avg["averaged_from"]] == [10, 20]
    assert avg["averaged_from"][0]["path"] == str(tmp_path / "a.pt")
    assert json.loads(info.read_text())["averaged_from"][1]["train_steps"] == 60
    # exported again it keeps its record; tested, the eval's JSON names the snapshots
    assert pretrained.export_weights(out, tmp_path / "again.pt")["averaged_from"] == avg["averaged_from"]
    figures = tmp_path / "eval.json"
    assert main(["eval", "--checkpoint", str(out), "--steps", "1", "--threads", "1", "--out", str(tmp_path / "e"),
                 "--json", str(figures)]) == 0
    assert [a["run_steps"] for a in json.loads(figures.read_text())["checkpoint_averaged_from"]] == [10, 20]


def test_weights_that_cannot_be_averaged_are_refused_and_nothing_is_written(run_dir, tmp_path, capsys):
    a = tmp_path / "a.pt"
    slim = _snapshot(run_dir, a, 0.0, 10)
    out = tmp_path / "avg.pt"

    def refused(*paths, why: str) -> None:
        assert main(["average-weights", *map(str, paths), "--out", str(out)]) == 2
        assert why in capsys.readouterr().err
        assert not out.exists()

    refused(a, why="1 checkpoint(s) given; averaging needs two or more")
    refused(a, a, why="a checkpoint is given twice")
    refused(a, run_dir / "checkpoint.pt", tmp_path / "missing.pt", why="does not exist")
    _snapshot(run_dir, tmp_path / "rot.pt", 0.0, 20, model_config={**slim["model_config"], "num_rotations": 16,
                                                                     "rotation_span": 2 * torch.pi})
    refused(a, tmp_path / "rot.pt", why="model config differs in ['num_rotations', 'rotation_span']")
    _snapshot(run_dir, tmp_path / "phys.pt", 0.0, 20, settings={**slim["settings"], "method": "physics"})
    refused(a, tmp_path / "phys.pt", why="was trained as method 'residual'")
    bad = _snapshot(run_dir, tmp_path / "nan.pt", 0.0, 20)
    k = next(k for k, v in bad["model"].items() if v.is_floating_point())
    bad["model"][k] = bad["model"][k] * float("nan")
    torch.save(bad, tmp_path / "nan.pt")
    refused(a, tmp_path / "nan.pt", why="non-finite values")
    assert main(["average-weights", str(a), str(run_dir / "checkpoint.pt"), "--out", str(a)]) == 2
    assert "is one of the checkpoints averaged" in capsys.readouterr().err


def test_a_run_directory_is_never_overwritten_or_emptied_by_a_wrong_command(run_dir, tmp_path, capsys):
    import shutil

    from tossingbot.loop.log import truncate_log

    r = tmp_path / "r"
    shutil.copytree(run_dir, r)
    before = {p.name: p.read_bytes() for p in r.iterdir() if p.is_file()}
    # a fresh run into it
    assert main(["run", "--steps", "1", "--out", str(r), "--seed", "7", "--from-scratch", *FAST]) == 2
    assert "already holds a run (1 logged steps, checkpoint.pt, replay/): --resume it" in capsys.readouterr().err
    # exporting the weights over the checkpoint
    assert main(["export-weights", str(r / "checkpoint.pt"), "--out", str(r / "checkpoint.pt")]) == 2
    assert "is the checkpoint itself" in capsys.readouterr().err
    # resuming from exported weights, or without a checkpoint
    assert main(["export-weights", str(r / "checkpoint.pt"), "--out", str(tmp_path / "w.pt")]) == 0
    shutil.copy(r / "checkpoint.pt", tmp_path / "keep.pt")
    shutil.copy(tmp_path / "w.pt", r / "checkpoint.pt")
    assert main(["run", "--resume", str(r), "--steps", "1"]) == 2
    assert "has no run state (exported weights" in capsys.readouterr().err
    (r / "checkpoint.pt").unlink()
    assert main(["run", "--resume", str(r), "--steps", "1"]) == 2
    assert "but no checkpoint.pt to resume it from" in capsys.readouterr().err
    shutil.copy(tmp_path / "keep.pt", r / "checkpoint.pt")
    assert {p.name: p.read_bytes() for p in r.iterdir() if p.is_file()} == before
    # a log torn in the middle is corrupt, not trimmed; a torn last line is trimmed
    log = tmp_path / "steps.jsonl"
    log.write_text('{"step": 0}\n{"step": 1, "gra\n{"step": 2}\n')
    with pytest.raises(ValueError, match=r"line 2 of 3 is not a step record"):
        truncate_log(log, 3)
    assert log.read_text() == '{"step": 0}\n{"step": 1, "gra\n{"step": 2}\n'
    log.write_text('{"step": 0}\n{"step": 1}\n{"step": 2, "gr')
    truncate_log(log, 2)
    assert log.read_text() == '{"step": 0}\n{"step": 1}\n'


def test_plot_compares_runs_with_the_papers_measure(run_dir, tmp_path):
    import numpy as np

    from tossingbot.analysis.plots import paper_success_rate

    np.testing.assert_allclose(paper_success_rate([1, 1, 0, 1], j=2), [0.5, 1.0, 0.5, 0.5])
    out = tmp_path / "fig8.png"
    assert main(["plot", str(run_dir), str(run_dir), "--labels", "a", "b", "--out", str(out)]) == 0
    assert out.stat().st_size > 1000
    assert main(["plot", str(run_dir), "--labels", "a", "b", "--out", str(out)]) == 2


def test_plot_draws_a_run_known_only_by_its_progress_windows_and_refuses_other_json(run_dir, tmp_path, capsys):
    import json

    import numpy as np

    from tossingbot.analysis.plots import window_curve
    from tossingbot.analysis.progress import progress, read_progress_windows

    records = [{"step": 10 + k, "grasp_success": k % 2 == 0, "throw_success": k % 4 == 0} for k in range(8)]
    before, after = tmp_path / "before.json", tmp_path / "after.json"
    after.write_text(json.dumps({"r": progress(records[4:], window=2)}))
    before.write_text(json.dumps({"r": progress(records[:4], window=2)}))
    wins = read_progress_windows([after, before])
    assert [w["first"] for w in wins] == [10, 12, 14, 16]  # in step order, whatever the files' order
    steps, rate = window_curve(wins, "throw_success")
    np.testing.assert_array_equal(steps, [12, 14, 16, 18])
    np.testing.assert_allclose(rate, [0.5, 0.0, 0.5, 0.0])
    out = tmp_path / "fig8.png"
    assert main(["plot", str(run_dir), f"{before},{after}", "--labels", "log", "windows", "--out", str(out)]) == 0
    assert out.stat().st_size > 1000 and "windows (4 windows)" in capsys.readouterr().out
    two = tmp_path / "two.json"
    two.write_text(json.dumps({"a": progress(records, window=2), "b": progress(records, window=2)}))
    assert main(["plot", str(two), "--out", str(out)]) == 2
    assert "holds 2 runs" in capsys.readouterr().err
    (tmp_path / "bad.json").write_text("{not json")
    assert main(["plot", str(tmp_path / "bad.json"), "--out", str(out)]) == 2
    assert "not a readable progress JSON" in capsys.readouterr().err


def test_a_continued_runs_curve_is_the_rate_of_its_logged_attempts_until_its_window_is_full():
    import numpy as np

    from tossingbot.analysis.plots import fig8_curve

    fresh = [{"step": k, "throw_success": True} for k in range(4)]
    steps, rate, full = fig8_curve(fresh, j=2)
    np.testing.assert_allclose(rate, [0.5, 1.0, 1.0, 1.0])  # the paper's measure: / j from the start
    assert full.all()
    continued = [{"step": 100 + k, "throw_success": k != 1} for k in range(4)]
    steps, rate, full = fig8_curve(continued, j=3)
    np.testing.assert_allclose(rate, [1.0, 0.5, 2 / 3, 2 / 3])  # no ramp from the attempts its log lacks
    assert steps[0] == 100 and full.tolist() == [False, False, True, True]


def test_the_shipped_weights_load_and_match_the_code():
    """tossingbot/learning/checkpoints/residual-seen.pt: what `run` and `eval` start from by default."""
    import math
    from dataclasses import asdict

    from tossingbot.learning.model import MODEL_CONFIG_ADDED, ModelConfig, TossingNet

    path = pretrained.default_weights("residual")
    assert path is not None, f"no shipped weights in {pretrained.CHECKPOINT_DIR}"
    state = load_checkpoint(path)
    assert "optimizer" not in state and state["settings"]["method"] == "residual"
    # every field of the code's config but those added since it was saved, which it was trained without
    assert set(state["model_config"]) | set(MODEL_CONFIG_ADDED) == set(asdict(ModelConfig()))
    cfg = pretrained.model_config_of(state, str(path))
    recorded = state["model_config"]
    assert cfg.num_rotations == recorded["num_rotations"] and cfg.pad_values == recorded.get("pad_values")
    # the paper's 16 grasp orientations: 16 over a full turn, or 8 over a half turn read as both halves of a grasp
    assert (cfg.num_rotations, cfg.rotation_span) in {(16, 2 * math.pi), (8, math.pi)}
    model = TossingNet(cfg)
    model.load_state_dict(state["model"], strict=True)
    assert path.stat().st_size < 5_000_000  # small enough to commit


def test_eval_and_bench_mpph_print_and_write_their_figures(run_dir, tmp_path, capsys):
    slim = tmp_path / "w.pt"
    pretrained.export_weights(run_dir / "checkpoint.pt", slim)
    ev, mp = tmp_path / "eval.json", tmp_path / "mpph.json"
    assert main(["eval", "--checkpoint", str(slim), "--steps", "2", "--json", str(ev)]) == 0
    out = capsys.readouterr().out
    assert "eval (residual, objects seen, cell " in out and ", 2 test steps" in out  # the settings' defaults
    s = json.loads(ev.read_text())
    # the arithmetic the test inferred in, and the CPU path: other arithmetic chooses other grasps
    from tossingbot.learning.learner import resolve_precision

    assert s["precisions"] == ["fp32"] and ", fp32, no exploration" in out  # test mode's arithmetic, any CPU
    assert resolve_precision("fp32", "cpu") == "fp32"
    assert s["cpu_capability"] and s["torch"]
    from tossingbot.learning.checkpoint_file import load_checkpoint

    assert s["checkpoint"] == str(slim) and s["checkpoint_train_steps"] == load_checkpoint(slim)["train_steps"]
    # the test's rules, as run: test mode's defaults
    assert s["rules"] == {"finger_landing": "clear", "bin_reset": "hopeless", "reset_below_probability": 0.1,
                          "still_scene": "off", "failed_grasps": "local", "min_grasp_height": 0.012}
    assert "rules: finger_landing clear, bin_reset hopeless, reset_below_probability 0.1" in out
    assert s["steps"] == 2 and 0 <= s["grasp_success"] <= 1 and "per_object" in s
    # every step's grasp is charged to the object it went for, or to none (the simulator's truth)
    assert "grasping %" in out
    assert sum(v.get("grasps", 0) for v in s["per_object"].values()) + s["grasps_at_no_object"] == 2
    assert main(["bench", "mpph", "--checkpoint", str(slim), "--steps", "2", "--json", str(mp)]) == 0
    assert "MPPH" in capsys.readouterr().out
    m = json.loads(mp.read_text())
    assert m["steps"] == 2 and m["mpph"] >= 0 and m["cycle_time_s"]["mean"] > 0
    assert m["phases"]["perception_and_inference_wall"]["count"] == 2
    assert (m["bench"], m["method"], m["objects"], m["checkpoint"]) == ("mpph", "residual", ["seen"], str(slim))
    assert m["rules"] == s["rules"]  # the same test, the same rules recorded
