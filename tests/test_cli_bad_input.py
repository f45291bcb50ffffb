"""Bad input to the reporting, bench and tool commands: exit 2 with a message naming the value and its limit,
before anything is built or written (no traceback, no file replaced). None of these builds a simulator."""

import json

import pytest

from tossingbot.cli import main


def record(k: int) -> dict:
    return {"step": k, "method": "residual", "grasp": {"explored": False}, "grasp_success": k % 2 == 0,
            "throw": None, "throw_success": False, "error": None, "learner": {"train_steps": 3 * k}}


@pytest.fixture
def run(tmp_path):
    """A run directory with a three-step log and a run.json."""
    d = tmp_path / "run"
    d.mkdir()
    (d / "steps.jsonl").write_text("".join(json.dumps(record(k)) + "\n" for k in range(3)))
    (d / "run.json").write_text(json.dumps({"format_version": 1, "cell": "configs/sim.toml"}))
    return d


def fails(argv, capsys, *expected) -> str:
    """``main(argv)`` exits 2 (a ValueError-kind error, or argparse's) with every ``expected`` in its message."""
    try:
        code = main(argv)
    except SystemExit as e:  # argparse's own refusal
        code = e.code
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    for text in expected:
        assert text in err, err
    return err


def test_a_report_never_replaces_a_runs_own_files_or_writes_into_a_directory(run, tmp_path, capsys):
    before = (run / "steps.jsonl").read_text()
    fails(["progress", str(run), "--json", str(run / "steps.jsonl")], capsys,
          f"--json {run / 'steps.jsonl'} is a run's own steps.jsonl: the report would replace it")
    fails(["throw-labels", str(run), "--json", str(run / "run.json")], capsys, "is a run's own run.json")
    fails(["progress", str(run), "--json", str(tmp_path)], capsys, f"--json {tmp_path} is a directory")
    fails(["plot", str(run), "--out", str(run / "steps.jsonl")], capsys, "must end in .png, .pdf, .svg")
    fails(["plot", str(run), "--out", str(tmp_path / "curve")], capsys, "must end in .png, .pdf, .svg")
    assert (run / "steps.jsonl").read_text() == before and not list(tmp_path.glob("*.tmp"))
    assert main(["progress", str(run), "--json", str(run / "progress.json")]) == 0  # beside them is fine


@pytest.mark.parametrize("content, expected", [
    ('[{"step": 0}]\n', "line 1 of 1 is a JSON list, not a step record"),
    ("1\n2\n", "line 1 of 2 is a JSON int, not a step record"),
    ('{"step": 0, "grasp": {}}\n{"step": 1}\n', "line 1 of 2 has no 'grasp_success', 'throw_success'"),
    ('{"step": "0", "grasp": {}, "grasp_success": true, "throw_success": false}\n', "has step '0'"),
])
@pytest.mark.parametrize("command", [["progress"], ["throw-labels"], ["grasp-failures"], ["plot", "--out", "x.png"],
                                     ["grasp-histograms", "--out", "x.png"]])
def test_a_log_whose_lines_are_not_step_records_is_named(run, tmp_path, capsys, content, expected, command):
    (run / "steps.jsonl").write_text(content)
    argv = [command[0], str(run), *(str(tmp_path / a) if a == "x.png" else a for a in command[1:])]
    fails(argv, capsys, expected)
    assert not (tmp_path / "x.png").exists()


def test_what_is_not_a_run_directory_is_named(run, tmp_path, capsys):
    fails(["progress", str(run / "run.json")], capsys, "is not a run directory (it is a file)")
    fails(["progress", str(tmp_path / "gone")], capsys, "is not a run directory")
    (tmp_path / "empty").mkdir()
    fails(["progress", str(tmp_path / "empty")], capsys, "holds no steps.jsonl")
    fails(["throw-fit", str(run)], capsys, "holds no replay/")
    assert not (run / "replay").exists()
    (run / "steps.jsonl").write_text("")
    fails(["plot", str(run), "--out", str(tmp_path / "p.png")], capsys, "steps.jsonl holds no step: nothing to plot")
    assert not (tmp_path / "p.png").exists()


def test_throw_labels_names_a_bad_run_json_and_a_grasp_table_past_the_log(run, capsys):
    fails(["throw-labels", str(run), "--grasps-from", "5000"], capsys,
          "no logged step in the grasp table's steps 5000..the last (the log holds steps 0..2)")
    (run / "run.json").write_text("[1, 2]")
    fails(["throw-labels", str(run)], capsys, "run.json is not a run's settings")
    (run / "run.json").write_text("{")
    fails(["throw-labels", str(run)], capsys, "run.json cannot be read as JSON")


@pytest.mark.parametrize("argv, expected", [
    (["progress", "RUN", "--j", "0"], "argument --j: 0 is below 1"),
    (["progress", "RUN", "--window", "-5"], "argument --window: -5 is below 1"),
    (["plot", "RUN", "--out", "p.png", "--window", "0"], "argument --window: 0 is below 1"),
    (["throw-fit", "RUN", "--samples", "x"], "argument --samples: 'x' is not an integer"),
    (["bench", "planners", "--n", "0"], "--n = 0 must be an integer >= 1"),
    (["bench", "planners", "--seed", "-1"], "argument --seed: -1 is below 0 (a seed: an integer >= 0)"),
    (["bench", "grasps", "--trials", "0"], "--trials = 0 must be an integer >= 1"),
    (["bench", "grasps", "--trials", "-2"], "--trials = -2 must be an integer >= 1"),
    (["bench", "grasps", "--offsets", "0.8"], "--offsets: 0.8 must be a number within +-0.5 m of the centre of mass"),
    (["bench", "grasps", "--min-grasp-heights", "0.006", "nan"],
     "--min-grasp-heights must be in [0.002, 0.05] m (the fingertips' height above the bin floor), got nan"),
    (["bench", "inference", "--repeats", "0"], "--repeats = 0 must be an integer >= 1"),
    (["bench", "inference", "--threads", "0"], "--threads = 0 must be an integer >= 1"),
    (["bench", "inference", "--threads", "two"], "--threads 'two' must be comma-separated integers"),
    (["bench", "inference", "--devices", "gpu"], "--devices 'gpu': use cpu, cuda or cuda:N"),
    (["bench", "inference", "--widths", "inf"], "--widths = inf must be a finite number > 0"),
    (["bench", "landing", "--throws", "1", "--aim-spread", "nan"], "--aim-spread = nan must be a finite number >= 0"),
    (["bench", "control", "--periods", "0"], "--periods = 0 must be an integer >= 1"),
    (["record-heightmap-stats", "--n", "0", "--json", "s.json"], "argument --n: 0 is below 1"),
    (["make-cell", "--seed", "-3", "--out", "c.toml"], "argument --seed: -3 is below 0"),
    (["run", "--seed", "-1", "--steps", "1", "--out", "r"], "RunSettings.seed = -1 must be an integer >= 0"),
    (["run", "--min-grasp-height", "0.1", "--steps", "1", "--out", "r"],
     r"LoopConfig.min_grasp_height must be in [0.002, 0.05] m (the fingertips' height above the bin floor), got 0.1"),
    (["ursim", "--host", "0.0.0.0"], "--host 0.0.0.0 (0.0.0.0) is not a loopback address"),
    (["ursim", "--host", "nohost.invalid"], "--host 'nohost.invalid' is not an address this machine can listen on"),
])
def test_bad_numbers_and_addresses_are_refused_naming_the_value_and_the_limit(run, tmp_path, capsys, argv,
                                                                                expected, monkeypatch):
    monkeypatch.chdir(tmp_path)
    fails([str(run) if a == "RUN" else a for a in argv], capsys, expected)
    assert not any(tmp_path.glob("*.png")) and not (tmp_path / "s.json").exists() and not (tmp_path / "r").exists()


def test_bench_landing_writes_no_cell_before_its_throw_count_is_checked(tmp_path, capsys):
    cells = tmp_path / "cells"
    fails(["bench", "landing", "--cells", "1", "--throws", "0", "--cells-dir", str(cells)], capsys,
          "--throws = 0 must be an integer >= 1")
    assert not cells.exists()


def test_the_board_file_is_checked_before_its_directory_is_made(tmp_path, capsys):
    fails(["calibrate", "--print-board", str(tmp_path / "new" / "board.txt")], capsys,
          "board file must end in .png or .pdf, got 'board.txt'")
    assert not (tmp_path / "new").exists()
