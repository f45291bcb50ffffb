"""``--driver ur`` end to end: the app's loop through the real drivers against the UR controller emulator.

The emulator (``drivers/ursim``, a subprocess) runs the simulated cell in real time; the loop drives it with
the real ur_rtde library (``URRobot``), the RG2 driver on the tool IO (tool DO0 grips, tool DI0 reports the
grip) and the RealSense driver fed with the emulator's rendered frames through an ``rs.software_device``.
The side camera is "calibrated" exactly: the calibration file holds the emulator's true pose.
Plus the validation of ``RunSettings``, ``[driver.ur]`` and the operator's bin refill.
"""

from __future__ import annotations

import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tossingbot.cell.config import CONFIG_DIR, ConfigError, load_cell
from tossingbot.cell.ur_config import URDriverConfig, load_ur_config
from tossingbot.loop.settings import RunSettings

SIM_CELL = CONFIG_DIR / "sim.toml"


def _cell_for(host: str, tmp: Path) -> Path:
    """The simulated cell with its [driver.ur] host pointing at ``host``."""
    text, n = re.subn(r'(\[driver\.ur\][^\[]*?\nhost = )"[^"]*"', rf'\1"{host}"', SIM_CELL.read_text())
    assert n == 1, "configs/sim.toml has no [driver.ur] host line"
    path = tmp / "cell.toml"
    path.write_text(text)
    return path


def _calibration_file(tmp: Path, *, host: str | None = None) -> Path:
    """A side-camera calibration: the emulator's true pose (``host``) or the configured camera's pose."""
    from calibration.calibration_file import CameraCalibration
    from drivers.interface import CameraIntrinsics

    if host is not None:
        from drivers.ursim.sim_client import SimServiceClient

        client = SimServiceClient(host)
        try:
            cam = client.info()["cameras"]["side"]
        finally:
            client.close()
        k, pose = CameraIntrinsics(**cam["intrinsics"]), np.asarray(cam["camera_to_base"])
    else:
        from drivers.pybullet.camera import camera_pose
        from tossingbot.cell.sim_spec import sim_spec

        spec = next(c for c in sim_spec(load_cell(SIM_CELL)).cameras if c.name == "side")
        k, pose = CameraIntrinsics(spec.width, spec.height, spec.fx, spec.fy, spec.cx, spec.cy), camera_pose(spec)
    return CameraCalibration("side", "truth", k, pose).save(tmp / "side.json")


class JointWatcher:
    """Samples the arm's joints through a receive-only ur_rtde interface (a second RTDE client)."""

    def __init__(self, host: str) -> None:
        import rtde_receive

        self.r = rtde_receive.RTDEReceiveInterface(host)
        self.q0 = np.array(self.r.getActualQ())
        self.max_change = np.zeros(6)
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.wait(0.02):
            self.max_change = np.maximum(self.max_change, np.abs(np.array(self.r.getActualQ()) - self.q0))

    def stop(self) -> None:
        self._stop.set()
        self._t.join()
        self.r.disconnect()


def test_driver_ur_runs_three_steps_of_the_loop_through_the_emulator(tmp_path):
    pytest.importorskip("rtde_control", reason="ur_rtde is not installed")
    pytest.importorskip("pyrealsense2", reason="pyrealsense2 (needs libusb-1.0-0) is not installed")
    from drivers.ursim.process import emulator_process, free_loopback_host
    from tossingbot.cell.sim_spec import SIM_ROBOT_FACTORY
    from tossingbot.loop.log import read_log
    from tossingbot.loop.run import run

    host = free_loopback_host()
    cell = _cell_for(host, tmp_path)
    # the emulator's INFO log (unlock refusals, loop notes) is shown when the test fails
    with emulator_process(host, ["--cell", str(cell), "--seed", "3"], robot_factory=SIM_ROBOT_FACTORY,
                          log_level="INFO") as h:
        cal = _calibration_file(tmp_path, host=h)
        watcher = JointWatcher(h)
        try:
            t0 = time.perf_counter()
            records = run(RunSettings(driver="ur", cell=str(cell), calibration=str(cal), seed=3), steps=3,
                          out_dir=tmp_path / "run", quiet=True)
            wall = time.perf_counter() - t0
        finally:
            watcher.stop()
    log = read_log(tmp_path / "run")
    print(f"3 steps through the emulator: {wall:.1f} s wall; grasps {[r['grasp_success'] for r in log]}; "
          f"errors {[r['error'] for r in log]}")
    assert len(records) == 3 and [r["step"] for r in log] == [0, 1, 2]
    assert all(isinstance(r["grasp_success"], bool) and isinstance(r["throw_success"], bool) for r in log)
    assert log[0]["reset"], "the emulator's bin starts empty: the first step must have refilled it"
    # grasps streamed through ur_rtde in real time on the controller's clock (a step may end in a logged fault)
    assert any(r["robot_time"].get("grasp", 0.0) > 1.0 for r in log), [r["robot_time"] for r in log]
    assert all(r["robot_time"]["total"] > 1.0 for r in log), [r["robot_time"] for r in log]
    assert float(np.max(watcher.max_change)) > 0.3, f"the arm did not move: {watcher.max_change}"
    for r in log:  # a throw was attempted exactly when the RG2's grip-detected line said so
        assert (r["throw"] is not None) == r["grasp_success"]
    # the emulator's simulator names what each executed grasp went for (a real cell logs no such key)
    assert any(r["grasp"].get("object") in ("ball", "cube", "rod", "hammer") for r in log), [r["grasp"] for r in log]
    assert (tmp_path / "run" / "checkpoint.pt").exists()


# ----------------------------------------------------------------------------- validation
def test_run_settings_name_the_missing_or_bad_driver_values(tmp_path):
    with pytest.raises(ValueError, match=r"driver 'real' must be one of sim, ur"):
        RunSettings(driver="real")
    with pytest.raises(ValueError, match=r"driver 'ur' needs the side camera's calibration file.*--calibration"):
        RunSettings(driver="ur")
    with pytest.raises(ValueError, match=r"calibration file .*nope\.json.* does not exist"):
        RunSettings(driver="ur", calibration=str(tmp_path / "nope.json"))
    bare = tmp_path / "bare.toml"
    bare.write_text(re.sub(r"\[driver\.ur\][^\[]*", "", SIM_CELL.read_text()))
    cal = _calibration_file(tmp_path)
    with pytest.raises(ConfigError, match=r"no \[driver\.ur\] section.*'host'"):
        RunSettings(driver="ur", cell=str(bare), calibration=str(cal))
    assert RunSettings(driver="ur", calibration=str(cal)).calibration == str(cal)


def _ur_cell(tmp_path: Path, section: str) -> Path:
    path = tmp_path / "cell.toml"
    path.write_text(re.sub(r"\[driver\.ur\][^\[]*", "", SIM_CELL.read_text()) + "\n[driver.ur]\n" + section)
    return path


@pytest.mark.parametrize("section, message", [
    ('gripper = "rg2"\n', r"missing key 'driver\.ur\.host'"),
    ('host = "h"\nhots = "x"\n', r"unknown key 'driver\.ur\.hots'"),
    ('host = "h"\ngripper = "2f85"\n', r"'gripper' = '2f85' must be one of rg2, robotiq"),
    ('host = "h"\ncameras = "kinect"\n', r"'cameras' = 'kinect' must be one of realsense, ursim"),
    ('host = "h"\ncameras = "realsense"\nside_serial = "1"\n',
     r"needs 'overhead_serial', 'overhead_calibration'"),
    ('host = "h"\ncameras = "realsense"\nside_serial = "1"\noverhead_serial = "1"\noverhead_calibration = "o.json"\n',
     r"both '1': two cameras"),
    ('host = "h"\ncameras = "ursim"\nsim_port = 70000\n', r"'sim_port' = 70000 must be a TCP port in 1\.\.65535"),
    ('host = "h"\ncameras = "ursim"\nsettle_time = -1\n', r"'settle_time' = -1 must be a number in \[0\.0, 10\.0\] s"),
    ('host = "h"\ncameras = "ursim"\nstall_periods = 1\n', r"'stall_periods' = 1 must be an integer in \[2, 500\]"),
    ('host = ""\ncameras = "ursim"\n', r"'host' = '' must be the UR controller's address"),
])
def test_driver_ur_section_errors_name_the_key_value_and_limit(tmp_path, section, message):
    path = _ur_cell(tmp_path, section)
    with pytest.raises(ConfigError, match=message) as e:
        load_ur_config(path)
    assert str(path) in str(e.value)


def test_the_real_cell_example_and_the_rehearsal_cell_load(tmp_path):
    real = load_ur_config(CONFIG_DIR / "ur5.toml")
    assert real.cameras == "realsense" and real.side_serial and real.overhead_serial
    assert real.overhead_calibration == CONFIG_DIR / "../calibration/overhead.json"  # relative to the cell file
    load_cell(CONFIG_DIR / "ur5.toml")
    sim = load_ur_config(SIM_CELL)
    assert (sim.cameras, sim.gripper) == ("ursim", "rg2")
    assert URDriverConfig(host="h", cameras="ursim").stall_periods == 5


def test_operator_refill_without_a_terminal_times_out_on_an_empty_bin_and_passes_a_full_one():
    from drivers.pybullet.camera import camera_pose
    from tossingbot.cell.sim_spec import build_sim_cell
    from tossingbot.cell.ur_io import BinEmpty, OperatorRefill

    cell = load_cell(SIM_CELL)
    sim = build_sim_cell(SIM_CELL, seed=1)
    try:
        cam = sim.cameras["side"]
        refill = OperatorRefill(cam, camera_pose(cam.spec), cell, empty_height=0.01, empty_pixels=40, timeout=1.0,
                                interactive=False, poll=0.2, out=open("/dev/null", "w"))
        assert refill.occupied_pixels() < 40  # the bare bin (its walls are left out)
        t0 = time.monotonic()
        with pytest.raises(BinEmpty, match=r"still empty .*refill_timeout = 1\.0 s"):
            refill()
        assert 1.0 <= time.monotonic() - t0 < 5.0
        sim.drop_objects(["seen"], 6)
        assert refill.occupied_pixels() > 200
        assert refill() is False  # full: no prompt, no wait
    finally:
        sim.close()
