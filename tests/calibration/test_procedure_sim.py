"""The whole procedure in the simulator against its true camera pose, a user's cell file, and a short run of the
app on the estimated pose. One calibration per module (about 12 s each on two cores)."""

import dataclasses
import json

import numpy as np
import pytest

from calibration.calibration_file import CalibrationFileError, CameraCalibration
from calibration.errors import BoardNotFound, CalibrationError
from calibration.procedure import CalibrationView, solve_views
from calibration.targets import BoardMount, CharucoBoardSpec
from tossingbot.cell.config import CONFIG_DIR

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def side(tmp_path_factory):
    from tossingbot.cli.calibrate import run_calibrate

    out = tmp_path_factory.mktemp("cal") / "side.json"
    rep, outcome = run_calibrate("sim", camera="side", method="both", noise=False, poses=20, seed=0, out=out,
                                 quiet=True)
    return rep, outcome, out


def test_noise_free_side_camera_within_1mm_and_0_1deg(side):
    rep, outcome, _ = side
    assert rep["views"] == 20 and rep["views_with_board"] == 20 and not rep["failures"]
    ch, dp = rep["methods"]["charuco"], rep["methods"]["depth"]
    assert ch["translation_error_mm"] < 1.0 and ch["rotation_error_deg"] < 0.1
    assert ch["reprojection_rms_px"] < 0.5 and ch["held_out_unit"] == "px" and ch["held_out"] < 0.6
    assert dp["translation_error_mm"] < 3.0 and dp["rotation_error_deg"] < 0.3  # reported beside it
    assert abs(dp["depth_scale"] - 1.0) < 0.005 and dp["held_out_unit"] == "mm"
    # the estimated board mount agrees with the plate the simulator carries
    B_true = BoardMount().board_in_tcp(CharucoBoardSpec())
    B = np.array(ch["residuals"]["board_in_tcp"])
    assert np.linalg.norm(B[:3, 3] - B_true[:3, 3]) < 2e-3
    # the poses were spread: orientations about non-parallel axes, positions over the view
    tcp = np.array([v.T_base_tcp[:3, 3] for v in outcome.views])
    assert np.all(np.ptp(tcp, axis=0) > 0.1)


def test_calibration_file_written_and_loadable(side):
    rep, outcome, out = side
    cal = CameraCalibration.load(out)
    assert cal.camera == "side" and cal.method == "charuco" and cal.depth_scale == 1.0
    np.testing.assert_allclose(cal.camera_to_base, outcome.results["charuco"].camera_to_base)
    assert cal.intrinsics.width == 640 and "held_out_rms_px" in cal.residuals
    assert rep["calibration_file"] == str(out)


def test_board_not_seen_is_a_clear_error(side):
    _, outcome, _ = side
    K = outcome.intrinsics
    blank = [CalibrationView(q=v.q, T_base_tcp=v.T_base_tcp, color=v.color, depth=v.depth, timestamp=0.0,
                             failure="board not found: 0 ChArUco corners") for v in outcome.views]
    with pytest.raises(BoardNotFound, match="found in 0 of 20 views"):
        solve_views(blank, K, CharucoBoardSpec(), BoardMount())
    with pytest.raises(CalibrationError):
        solve_views(outcome.views[:2], K, CharucoBoardSpec(), BoardMount())


def test_user_cell_camera_pose_with_noise(tmp_path):
    from tossingbot.cli import main

    text = (CONFIG_DIR / "sim.toml").read_text()
    old = "position = [0.0, -1.45, 0.45]   # m\nlook_at = [0.0, -0.50, -0.20]   # m"
    assert old in text
    cell = tmp_path / "cell.toml"
    cell.write_text(text.replace(old, "position = [0.35, -1.40, 0.55]\nlook_at = [0.05, -0.50, -0.20]"))
    js = tmp_path / "cal.json"
    assert main(["calibrate", "--cell", str(cell), "--noise", "--poses", "16", "--seed", "1", "--json", str(js),
                 "--out", str(tmp_path / "side.json")]) == 0
    rep = json.loads(js.read_text())
    truth = np.array(rep["truth_camera_to_base"])
    assert np.allclose(truth[:3, 3], [0.35, -1.40, 0.55])  # the user's camera, not the default one
    ch = rep["methods"]["charuco"]
    assert ch["translation_error_mm"] < 3.0 and ch["rotation_error_deg"] < 0.3
    assert rep["methods"]["depth"]["translation_error_mm"] < 5.0


def test_run_on_the_calibrated_pose(side, tmp_path):
    from tossingbot.cell.config import load_cell
    from tossingbot.loop.run import build_io, run
    from tossingbot.loop.settings import RunSettings

    _, _, out = side
    s = RunSettings(calibration=str(out), width=0.0625)
    io = build_io(s, load_cell(s.cell), seed=0)
    try:
        np.testing.assert_allclose(io.side_pose, CameraCalibration.load(out).camera_to_base)
        assert not np.allclose(io.side_pose, io.side.extrinsics, atol=1e-9, rtol=0)  # the estimate, not truth
    finally:
        io.close()
    records = run(s, 2, tmp_path / "run", quiet=True)
    assert len(records) == 2
    assert json.loads((tmp_path / "run" / "run.json").read_text())["calibration"] == str(out)


def test_run_refuses_another_cameras_file(side, tmp_path):
    from tossingbot.cell.config import load_cell
    from tossingbot.cell.drivers import sim_side_pose

    _, _, out = side
    cal = CameraCalibration.load(out)
    cal.camera = "overhead"
    other = cal.save(tmp_path / "overhead.json")
    with pytest.raises(CalibrationFileError, match="'side' camera"):
        sim_side_pose(str(other), load_cell())


def test_a_calibration_with_other_intrinsics_or_a_pose_that_cannot_see_the_bin_is_refused(side, tmp_path):
    import dataclasses

    from tossingbot.cell.config import load_cell
    from tossingbot.cell.drivers import sim_side_pose
    from tossingbot.cell.validation import CellError, check_calibrated_side

    _, _, out = side
    cell, cal = load_cell(), CameraCalibration.load(out)
    assert check_calibrated_side(cell, cal, str(out)).side["floor_visible"] > 0.9  # the estimate sees the bin
    cal.intrinsics = dataclasses.replace(cal.intrinsics, fx=500.0)
    with pytest.raises(CalibrationFileError, match=r"'intrinsics.fx' = 500.0 px is not the simulated side camera's "
                                                   r"616.0 px \(tolerance 6.16 px\)"):
        sim_side_pose(str(cal.save(tmp_path / "fx.json")), cell)
    cal = CameraCalibration.load(out)
    cal.camera_to_base = cal.camera_to_base.copy()
    cal.camera_to_base[1, 3] = 2.0  # a rigid pose, behind the bin
    with pytest.raises(CellError, match=r"calibration file away.json: the side camera where it puts it cannot be "
                                        r"used .*\n  camera side \(at .*, 2.000, .*\): .* it is behind the camera"):
        check_calibrated_side(cell, cal, "away.json")


def test_check_cell_reads_the_drivers_section_and_checks_a_calibration_file(side, tmp_path, capsys):
    from tossingbot.cli import main

    _, _, out = side
    sim = str(CONFIG_DIR / "sim.toml")
    assert main(["check-cell", sim, "--calibration", str(out)]) == 0
    assert "its pose sees the bin" in capsys.readouterr().out
    cal = CameraCalibration.load(out)
    cal.intrinsics = dataclasses.replace(cal.intrinsics, fx=500.0)
    assert main(["check-cell", sim, "--calibration", str(cal.save(tmp_path / "fx.json"))]) == 2
    assert "'intrinsics.fx' = 500.0 px is not the simulated side camera's" in capsys.readouterr().err
    assert main(["check-cell", str(CONFIG_DIR / "ur5.toml"), "--driver", "ur"]) == 0
    assert "[driver.ur]: controller 192.168.1.10, gripper rg2, cameras: RealSense side 000000000001" \
        in capsys.readouterr().out
    bad = tmp_path / "ur.toml"
    bad.write_text((CONFIG_DIR / "ur5.toml").read_text().replace('host = "192.168.1.10"', 'host = ""'))
    assert main(["check-cell", str(bad), "--driver", "ur"]) == 2
    assert "'host' = '' must be the UR controller's address" in capsys.readouterr().err
    none = tmp_path / "none.toml"
    none.write_text(_cell_text())
    assert main(["check-cell", str(none), "--driver", "ur"]) == 2
    assert "no [driver.ur] section" in capsys.readouterr().err


def _cell_text(without=("[driver",)) -> str:
    """configs/sim.toml without the tables whose headers start with any of ``without``."""
    keep, out = True, []
    for line in (CONFIG_DIR / "sim.toml").read_text().splitlines():
        if line.startswith("["):
            keep = not line.startswith(without)
        if keep:
            out.append(line)
    return "\n".join(out) + "\n"


def test_ur_driver_devices_and_argument_checks(tmp_path, capsys):
    from drivers.ur.realsense import RealSenseCamera
    from drivers.ur.robot import URRobot
    from tossingbot.cli import main
    from tossingbot.cli.calibrate import _ur_devices

    cell = tmp_path / "ur.toml"
    cell.write_text(_cell_text() + '\n[driver.ur]\nhost = "192.0.2.7"\nside_serial = "123456789012"\n')
    robot, cam = _ur_devices(cell, "side", None, None)  # built, not connected: no robot here
    assert isinstance(robot, URRobot) and robot.config.host == "192.0.2.7"
    assert isinstance(cam, RealSenseCamera) and cam.config.serial == "123456789012"
    robot, cam = _ur_devices(cell, "side", "10.0.0.2", "999")
    assert robot.config.host == "10.0.0.2" and cam.config.serial == "999"
    no_robot = tmp_path / "no_robot.toml"
    no_robot.write_text(_cell_text())
    assert main(["calibrate", "--driver", "ur", "--cell", str(no_robot)]) == 2
    assert "no robot address" in capsys.readouterr().err
    emulated = tmp_path / "emulated.toml"
    emulated.write_text(_cell_text() + '\n[driver.ur]\nhost = "127.0.0.2"\ncameras = "ursim"\n')
    assert main(["calibrate", "--driver", "ur", "--cell", str(emulated)]) == 2
    assert "RealSense" in capsys.readouterr().err
    bare = tmp_path / "bare.toml"
    bare.write_text(_cell_text(without=("[driver", "[cameras")))
    assert main(["calibrate", "--driver", "ur", "--cell", str(bare)]) == 2
    assert "--prior-position" in capsys.readouterr().err
