"""`tossingbot progress`: a run's greedy grasp and throw success per window of steps, from its log."""

import json

import pytest

from tossingbot.analysis.progress import progress, windows
from tossingbot.cli import main


def record(k: int, grasp: bool, throw: bool, g_explored: bool = False, t_explored: bool = False,
           error: str | None = None) -> dict:
    return {"step": k, "method": "residual", "grasp": {"explored": g_explored}, "grasp_success": grasp,
            "throw": {"explored": t_explored} if grasp else None, "throw_success": throw, "error": error,
            "learner": {"train_steps": 3 * k}}


def log() -> list[dict]:
    out = []
    for k in range(10):  # steps 0-9: explored grasps all succeed, greedy ones at 1, 5, 9
        explored = k % 2 == 0
        grasp = explored or k % 4 == 1
        out.append(record(k, grasp, grasp and k % 3 == 0, g_explored=explored))
    for k in range(10, 15):  # steps 10-14: greedy, one protective stop, one explored throw
        out.append(record(k, k != 10, k in (11, 12, 13), t_explored=k == 13,
                          error="protective stop during the grasp" if k == 10 else None))
    return out


def test_windows_leave_exploration_out_of_the_greedy_rates_and_count_errors_as_failures():
    w0, w1 = windows(log(), window=10)
    assert (w0.first, w0.last, w0.steps) == (0, 9, 10)
    assert w0.greedy_grasps == 5 and w0.greedy_grasp_success == pytest.approx(3 / 5)  # 1, 5, 9 of 1, 3, 5, 7, 9
    assert w0.greedy_throws == 3 and w0.greedy_throw_success == pytest.approx(1 / 3)  # 9 hit; 0 and 6 explored
    assert w0.grasp_success == pytest.approx(8 / 10) and w0.throw_success == pytest.approx(3 / 10)  # 0, 6, 9
    assert (w1.first, w1.last, w1.steps, w1.failed) == (10, 14, 5, 1)
    assert w1.greedy_grasps == 5 and w1.greedy_grasp_success == pytest.approx(4 / 5)  # the stop is a failure
    assert w1.greedy_throws == 3 and w1.greedy_throw_success == pytest.approx(2 / 3)  # 13 explored: left out


def test_greedy_grasps_are_counted_by_the_object_they_went_for_where_the_log_names_it():
    from tossingbot.analysis.progress import format_progress

    assert windows(log(), window=10)[0].greedy_grasps_by_object is None  # a log from before the name was logged
    recs = log()
    for r, obj in zip(recs, ["ball", "rod", None, "rod", "ball"] * 3, strict=True):
        r["grasp"]["object"] = obj
    w0 = windows(recs, window=10)[0]
    # greedy steps 1, 3, 5, 7, 9 went for rod, rod, ball, None, ball; 1, 5 and 9 held
    assert w0.greedy_grasps_by_object == {"ball": [2, 2], "none": [1, 0], "rod": [2, 1]}
    text = format_progress("run", progress(recs, window=10))
    assert "greedy grasp % by object: ball 100 (n=2), none 0 (n=1), rod 50 (n=2)" in text


def test_an_empty_window_has_no_rate_and_bad_input_is_refused():
    w = windows([record(0, False, False, g_explored=True)], window=5)[0]
    assert w.greedy_grasps == 0 and w.greedy_grasp_success is None and w.greedy_throw_success is None
    with pytest.raises(ValueError, match="window must be >= 1 step, got 0"):
        windows(log(), window=0)
    with pytest.raises(ValueError, match="no steps"):
        progress([])


def test_progress_has_the_fig8_measure_and_the_cli_prints_and_writes_it(tmp_path, capsys):
    rep = progress(log(), window=10, j=10)
    assert rep["fig8_throw_success"] == pytest.approx(5 / 10)  # hits at 6, 9, 11, 12, 13 among the last 10
    assert rep["steps"] == 15 and rep["updates"] == 42 and len(rep["windows"]) == 2
    run = tmp_path / "run"
    run.mkdir()
    (run / "steps.jsonl").write_text("".join(json.dumps(r) + "\n" for r in log()))
    assert main(["progress", str(run), "--window", "10", "--j", "10", "--json", str(tmp_path / "p.json")]) == 0
    out = capsys.readouterr().out
    assert "15 steps, 42 updates" in out and "0.500" in out and "10-14" in out
    assert json.loads((tmp_path / "p.json").read_text())[str(run)]["windows"][1]["failed"] == 1
    assert main(["progress", str(tmp_path / "missing")]) != 0


def test_a_torn_last_line_of_a_live_run_is_left_out_and_a_torn_middle_line_is_an_error(tmp_path):
    from tossingbot.loop.log import read_log

    lines = [json.dumps(r) for r in log()]
    (tmp_path / "steps.jsonl").write_text("\n".join(lines) + "\n" + lines[0][:20])
    assert len(read_log(tmp_path)) == 15
    (tmp_path / "steps.jsonl").write_text("\n".join([lines[0], lines[1][:20], *lines[2:]]) + "\n")
    with pytest.raises(ValueError, match=r"steps.jsonl: line 2 of 15 is not JSON"):
        read_log(tmp_path)


def test_from_and_until_cut_the_log_so_runs_that_begin_at_different_steps_share_windows(tmp_path, capsys):
    rep = progress(log(), window=5, j=5, since=5, until=14)
    assert [(w["first"], w["last"]) for w in rep["windows"]] == [(5, 9), (10, 13)] and rep["steps"] == 9
    # 9 logged attempts from step 5 (hits at 6, 9, 11, 12, 13): their rate, not / j as if 1 more had missed
    assert progress(log(), window=5, j=10, since=5, until=14)["fig8_throw_success"] == pytest.approx(5 / 9)
    assert rep["windows"][0]["greedy_grasps"] == 3 and rep["windows"][0]["greedy_grasp_success"] == pytest.approx(2 / 3)
    with pytest.raises(ValueError, match=r"no steps in the steps asked for \(from 20, before None\)"):
        progress(log(), since=20)
    run = tmp_path / "run"
    run.mkdir()
    (run / "steps.jsonl").write_text("".join(json.dumps(r) + "\n" for r in log()))
    assert main(["progress", str(run), "--window", "5", "--from", "5"]) == 0
    out = capsys.readouterr().out
    assert "    5-9" in out and "0-4" not in out and "67 +- 27" in out  # 2 of 3 greedy grasps: SE 27 points
