import json
import subprocess
import sys

import numpy as np
import pytest

from tossingbot.cli import build_parser, main

CONTRACT = {"dt", "joint_names", "t", "q", "qd", "qdd", "release_index", "release_position", "release_velocity",
            "tcp_in_tool0", "limits"}


def test_plan_throw_writes_the_contract_fields(tmp_path, arm, cell, capsys):
    out = tmp_path / "throw.json"
    assert main(["plan-throw", "--box", "7", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert CONTRACT <= set(data) and set(data) - CONTRACT == {"extra"}
    n = len(data["t"])
    assert np.shape(data["q"]) == np.shape(data["qd"]) == np.shape(data["qdd"]) == (n, 6)
    assert data["dt"] == 0.002 and data["t"][1] == pytest.approx(0.002)
    assert data["joint_names"][0] == "shoulder_pan_joint"
    np.testing.assert_allclose(data["release_position"], data["extra"]["fk_release_position"], atol=1e-9)
    np.testing.assert_allclose(np.array(data["tcp_in_tool0"])[2, 3], arm.gripper.tcp_offset)
    assert set(data["limits"]) == {"position", "velocity", "acceleration", "jerk"}
    assert 0 < data["release_index"] < n
    assert "margin" in capsys.readouterr().out


def test_plan_throw_from_a_given_start_with_toppra(tmp_path, cell):
    out = tmp_path / "t.json"
    q = [str(v) for v in cell.home]
    assert main(["plan-throw", "--target", "1.2", "0.1", "0.0", "--from", *q, "--backend", "toppra",
                 "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    np.testing.assert_allclose(data["q"][0], cell.home, atol=1e-12)


@pytest.mark.parametrize("argv,match", [
    (["--target", "3.0", "0", "0"], "maximum feasible release speed"),
    (["--target", "0.3", "0.3", "0"], "release circle"),
    (["--target", "nan", "1", "0"], "finite"),
    (["--target", "1.2", "0.1", "-0.5"], "target z = -0.5000 m is below the table top (z = -0.2000 m"),
    (["--box", "0", "--from", "0", "0", "9", "0", "0", "0"], "outside"),
])
def test_plan_throw_errors_exit_2_with_the_reason(argv, match, capsys):
    assert main(["plan-throw", *argv]) == 2
    assert match in capsys.readouterr().err


def test_plan_throw_bad_cell_file(tmp_path, capsys):
    bad = tmp_path / "c.toml"
    bad.write_text("name = ")
    assert main(["plan-throw", "--box", "0", "--cell", str(bad)]) == 2
    assert "not valid TOML" in capsys.readouterr().err


def test_bench_planners_writes_figures(tmp_path):
    out = tmp_path / "b.json"
    assert main(["bench", "planners", "--n", "4", "--json", str(out)]) == 0
    rep = json.loads(out.read_text())
    for b in ("ruckig", "toppra"):
        r = rep["backends"][b]
        assert r["failure_rate"] == 0.0
        assert r["release_position_error_m"]["max"] < 1e-3
        assert r["release_velocity_error_rel"]["max"] < 5e-3
        assert r["planning_time_s"]["median"] > 0


def test_every_subcommand_has_help():
    ap = build_parser()
    sub = next(a for a in ap._actions if a.dest == "command")
    for name in sub.choices:
        r = subprocess.run([sys.executable, "-m", "tossingbot.cli", name, "--help"], capture_output=True, text=True)
        assert r.returncode == 0 and "usage" in r.stdout
    r = subprocess.run([sys.executable, "-m", "tossingbot.cli", "bench", "planners", "--help"],
                       capture_output=True, text=True)
    assert r.returncode == 0 and "--json" in r.stdout


def test_every_bench_of_the_registry_is_a_subcommand_with_its_shared_options():
    import importlib

    from tossingbot.bench.registry import BENCHES
    from tossingbot.cell.config import DEFAULT_CELL

    assert list(BENCHES) == ["planners", "grasps", "mpph", "inference", "throws", "landing", "control", "loop",
                             "actors"]
    for name, bench in BENCHES.items():
        module = importlib.import_module(bench.module)
        for fn in ("add_arguments", "run_from_args", "print_report"):
            assert callable(getattr(module, fn, None)), f"{bench.module} has no {fn}"
        args = build_parser().parse_args(["bench", name, "--json", "r.json"])
        assert args.bench == name and args.json == "r.json"
        if "seed" in bench.shared:
            assert args.seed == 0
        if "cell" in bench.shared:
            assert args.cell == str(DEFAULT_CELL)
    assert not hasattr(build_parser().parse_args(["bench", "inference"]), "cell")
    assert build_parser().parse_args(["bench", "control"]).cell == str(DEFAULT_CELL)


def test_a_bench_is_a_module_and_an_entry(tmp_path, monkeypatch, capsys):
    """The shared wiring: --seed and --cell defaults, the report printed and written to --json."""
    from tossingbot.bench.registry import BENCHES, Bench

    (tmp_path / "echo_bench.py").write_text(
        "def add_arguments(p):\n"
        "    p.add_argument('--times', type=int, default=2)\n"
        "def run_from_args(args):\n"
        "    return {'bench': 'echo', 'seed': args.seed, 'cell': args.cell, 'times': args.times}\n"
        "def print_report(rep):\n"
        "    print('echo', rep['seed'], rep['times'])\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(BENCHES, "echo", Bench("echo", "repeat the options", "echo_bench"))
    out = tmp_path / "r" / "echo.json"
    assert main(["bench", "echo", "--seed", "7", "--json", str(out)]) == 0
    assert capsys.readouterr().out == f"echo 7 2\nwrote {out}\n"
    rep = json.loads(out.read_text())
    assert rep["seed"] == 7 and rep["times"] == 2 and rep["cell"].endswith("sim.toml")
    with pytest.raises(ValueError, match=r"bench 'x': shared options \['robot'\] are not among \('seed', 'cell'\)"):
        Bench("x", "help", "echo_bench", shared=("seed", "robot"))


def test_dataclass_options_pass_only_what_was_given():
    import argparse
    from dataclasses import dataclass, field

    from tossingbot.cli.options import add_dataclass_options, dataclass_from_args

    @dataclass
    class Settings:
        rate: float = field(default=0.5, metadata={"flag": "--rate", "help": "per second (default {default})"})
        names: list[str] = field(default_factory=lambda: ["a"], metadata={"flag": "--names"})
        loud: bool = field(default=False, metadata={"flag": "--loud"})
        mode: str = field(default="x", metadata={"flag": "--mode", "choices": ("x", "y"), "training": True})
        internal: int = 3  # no flag: not an option

    p = argparse.ArgumentParser()
    add_dataclass_options(p, Settings)
    assert vars(p.parse_args([])) == {}  # nothing given: no values, so the dataclass's defaults apply
    assert dataclass_from_args(Settings, p.parse_args([])) == Settings()
    s = dataclass_from_args(Settings, p.parse_args(["--rate", "2", "--names", "b", "c", "--loud", "--mode", "y"]))
    assert s == Settings(rate=2.0, names=["b", "c"], loud=True, mode="y", internal=3)
    assert "per second (default 0.5)" in p.format_help()
    with pytest.raises(SystemExit):
        p.parse_args(["--mode", "z"])
    q = argparse.ArgumentParser()
    add_dataclass_options(q, Settings, where=lambda f: not f.metadata.get("training"))
    with pytest.raises(SystemExit):
        q.parse_args(["--mode", "y"])

    @dataclass
    class OnByDefault:
        on: bool = field(default=True, metadata={"flag": "--on"})

    with pytest.raises(ValueError, match=r"OnByDefault.on: a switch \(--on, store_true\) needs the default False"):
        add_dataclass_options(argparse.ArgumentParser(), OnByDefault)


def test_run_options_come_from_the_run_settings_and_eval_lacks_the_training_ones():
    from dataclasses import fields

    from tossingbot.cli.run_commands import settings_from_args
    from tossingbot.loop.settings import (
        TEST_BIN_RESET,
        TEST_FAILED_GRASPS,
        TEST_FINGER_LANDING,
        TEST_PRECISION,
        TEST_RESET_BELOW_PROBABILITY,
        RunSettings,
    )

    ap = build_parser()
    assert settings_from_args(ap.parse_args(["run"])) == RunSettings()
    # test mode resets the bin at a trained network's word; training keeps the paper's rule (off)
    assert RunSettings().reset_below_probability == 0.0
    # and infers in fp32, whatever the CPU (bf16 grasped less); training keeps auto
    assert RunSettings().precision == "auto" and TEST_PRECISION == "fp32"
    # and chooses grasps whose open fingers land clear, refilling the bin once the network gives up on every grasp;
    # training keeps the paper's primitive and its empty-bin rule
    assert (RunSettings().finger_landing, RunSettings().bin_reset) == ("any", "empty")
    assert (TEST_FINGER_LANDING, TEST_BIN_RESET) == ("clear", "hopeless")
    # and does not repeat a failed grasp while the heightmap around it is unchanged; training forgets it once the
    # scene changes anywhere
    assert (RunSettings().failed_grasps, TEST_FAILED_GRASPS) == ("scene", "local")
    for command in (["eval"], ["bench", "mpph"]):
        assert settings_from_args(ap.parse_args(command)) == RunSettings(
            reset_below_probability=TEST_RESET_BELOW_PROBABILITY, precision=TEST_PRECISION,
            finger_landing=TEST_FINGER_LANDING, bin_reset=TEST_BIN_RESET, failed_grasps=TEST_FAILED_GRASPS)
        assert settings_from_args(ap.parse_args([*command, "--reset-below-probability", "0", "--precision", "auto",
                                                 "--finger-landing", "any", "--bin-reset", "empty",
                                                 "--failed-grasps", "scene"])) == RunSettings()
    training = [f.metadata["flag"] for f in fields(RunSettings) if f.metadata.get("training")]
    assert training == ["--throw-exploration", "--lr", "--throw-lr", "--throw-priority", "--anneal-steps",
                        "--checkpoint-every", "--updates-per-step", "--publish-every", "--learner-nice",
                        "--pop-updates", "--pop-scenes"]
    s = settings_from_args(ap.parse_args(["run", "--grasp-label", "gripper", "--anneal-steps", "5", "--noise"]))
    assert (s.grasp_label, s.anneal_steps, s.noise) == ("gripper", 5, True)
    for command in (["eval"], ["bench", "mpph"]):
        for option in (["--anneal-steps", "5"], ["--throw-lr", "1e-3"]):
            with pytest.raises(SystemExit):
                ap.parse_args([*command, *option])
        assert settings_from_args(ap.parse_args([*command, "--drag", "0.2"])).drag == 0.2
        assert settings_from_args(ap.parse_args([*command, "--test-learning", "online"])).test_learning == "online"
    testing = [f.metadata["flag"] for f in fields(RunSettings) if f.metadata.get("testing")]
    assert testing == ["--test-learning"]
    with pytest.raises(SystemExit):  # a training run learns anyway: test mode's option is not run's
        ap.parse_args(["run", "--test-learning", "online"])


def test_building_the_command_line_imports_no_command_s_modules():
    code = ("import sys; from tossingbot.cli import build_parser; build_parser(); "
            "print(sorted(m for m in ('torch', 'pybullet', 'tossingbot.loop.settings') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stderr
