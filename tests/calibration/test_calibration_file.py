"""The calibration file: round trip, atomic write, and clear errors on every kind of bad content."""

import json

import numpy as np
import pytest

from calibration.calibration_file import CalibrationFileError, CameraCalibration
from drivers.interface import CameraIntrinsics

K = CameraIntrinsics(640, 480, 616.0, 617.0, 320.5, 239.5)


def _pose():
    c, s = np.cos(0.3), np.sin(0.3)
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, c, -s], [0, s, c]]
    T[:3, 3] = [0.1, -1.4, 0.45]
    return T


def _good(tmp_path):
    cal = CameraCalibration(camera="side", method="charuco", intrinsics=K, camera_to_base=_pose(), depth_scale=1.002,
                            residuals={"reprojection_rms_px": np.float64(0.27), "views": np.int64(20)})
    path = cal.save(tmp_path / "side.json")
    return cal, path


def test_round_trip_and_atomic_write(tmp_path):
    cal, path = _good(tmp_path)
    back = CameraCalibration.load(path)
    assert back.version == 1 and back.camera == "side" and back.method == "charuco"
    assert back.intrinsics == K
    np.testing.assert_array_equal(back.camera_to_base, cal.camera_to_base)
    assert back.depth_scale == 1.002 and back.residuals == {"reprojection_rms_px": 0.27, "views": 20}
    assert back.date == cal.date
    assert sorted(p.name for p in tmp_path.iterdir()) == ["side.json"]  # no temporary file left behind


def _corrupt(tmp_path, edit):
    _, path = _good(tmp_path)
    d = json.loads(path.read_text())
    edit(d)
    path.write_text(json.dumps(d))
    return path


def _flip(d):
    d["camera_to_base"][0][0] *= -1  # a reflection: det -1


def _skew(d):
    d["camera_to_base"][0][1] += 1e-3


@pytest.mark.parametrize("edit, field, words", [
    (lambda d: d.update(version=2), "version", "supported version is 1"),
    (lambda d: d.pop("camera_to_base"), "camera_to_base", "missing"),
    (lambda d: d.update(camera_to_base=[[1, 0, 0], [0, 1, 0], [0, 0, 1]]), "camera_to_base", "shape (4, 4)"),
    (lambda d: d["camera_to_base"][0].__setitem__(3, float("nan")), "camera_to_base", "finite"),
    (_skew, "camera_to_base[:3,:3]", "orthonormal within 1e-06"),
    (_flip, "camera_to_base[:3,:3]", "determinant must be +1"),
    (lambda d: d["camera_to_base"].__setitem__(3, [0, 0, 1, 1]), "camera_to_base[3]", "[0, 0, 0, 1]"),
    (lambda d: d["intrinsics"].update(fx=-616.0), "intrinsics.fx", "focal length must be > 0"),
    (lambda d: d["intrinsics"].update(width=640.5), "intrinsics.width", "integer"),
    (lambda d: d["intrinsics"].pop("cy"), "intrinsics.cy", "number"),
    (lambda d: d.update(depth_scale=3.0), "depth_scale", "(0.5, 2.0)"),
    (lambda d: d.update(depth_scale="1"), "depth_scale", "number"),
    (lambda d: d.update(date="yesterday"), "date", "ISO 8601"),
    (lambda d: d.update(camera=""), "camera", "non-empty"),
    (lambda d: d.update(extra=1), "extra", "unknown field"),
])
def test_invalid_content_names_file_field_value_and_limit(tmp_path, edit, field, words):
    path = _corrupt(tmp_path, edit)
    with pytest.raises(CalibrationFileError) as e:
        CameraCalibration.load(path)
    msg = str(e.value)
    assert str(path) in msg and f"'{field}'" in msg and words in msg
    assert isinstance(e.value, ValueError)


def test_unreadable_files(tmp_path):
    with pytest.raises(CalibrationFileError, match="no such file"):
        CameraCalibration.load(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text('{"version": 1, "camera": ')
    with pytest.raises(CalibrationFileError, match="not valid JSON"):
        CameraCalibration.load(bad)
    bad.write_text("[1, 2]")
    with pytest.raises(CalibrationFileError, match="JSON object"):
        CameraCalibration.load(bad)


def test_constructor_validates_too():
    with pytest.raises(CalibrationFileError, match="depth_scale"):
        CameraCalibration(camera="side", method="depth", intrinsics=K, camera_to_base=_pose(), depth_scale=0.4)
