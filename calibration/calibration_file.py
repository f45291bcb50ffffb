"""The calibration file the app reads: a versioned JSON holding one camera's calibration.

Frames and units:
    ``camera_to_base`` is the 4x4 homogeneous transform that maps a point from the camera frame
    (OpenCV convention: x right, y down, z forward along the optical axis; metres) into the robot base
    frame (z up, origin at the base; metres): ``p_base = camera_to_base @ [p_cam, 1]``.
    ``intrinsics`` are pinhole, in pixels, for the image the camera delivers (depth aligned to colour).
    ``depth_scale`` multiplies the camera's depth readings: ``z_true = depth_scale * z_measured``
    (1.0 when the camera's depth is trusted as is; the paper's depth method estimates it).

File layout (version 1)::

    {"version": 1, "camera": "side", "method": "charuco", "date": "2025-01-01T12:00:00+00:00",
     "intrinsics": {"width": 640, "height": 480, "fx": .., "fy": .., "cx": .., "cy": ..},
     "camera_to_base": [[..4..], [..4..], [..4..], [0, 0, 0, 1]],
     "depth_scale": 1.0,
     "residuals": {...free-form numbers...}}

``CameraCalibration.load(path)`` validates everything and raises ``CalibrationFileError`` (a
``ValueError``) naming the file, the field, the offending value and the limit it breaks.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from drivers.interface import CameraIntrinsics

FORMAT_VERSION = 1
ROTATION_TOLERANCE = 1e-6  # max |R^T R - I| entry and |det R - 1|
DEPTH_SCALE_RANGE = (0.5, 2.0)  # open interval
METHODS = ("charuco", "depth", "manual", "truth")


class CalibrationFileError(ValueError):
    """A calibration file is missing, unreadable or holds an invalid value."""


def _now_iso() -> str:
    return datetime.now(timezone.utc).replace(microsecond=0).isoformat()


def _fail(where: str, field_name: str, value: Any, limit: str) -> CalibrationFileError:
    v = value
    if isinstance(v, np.ndarray):
        v = v.tolist()
    text = repr(v)
    if len(text) > 200:
        text = text[:200] + "..."
    return CalibrationFileError(f"{where}: field '{field_name}' = {text}: {limit}")


def check_rigid(T: np.ndarray, where: str = "camera_to_base", field_name: str = "camera_to_base") -> np.ndarray:
    """Return ``T`` as a float 4x4 array after checking it is a finite rigid transform (raises otherwise)."""
    try:
        T = np.array(T, dtype=float)
    except (TypeError, ValueError) as e:
        raise _fail(where, field_name, T, f"must be a 4x4 array of numbers ({e})") from None
    if T.shape != (4, 4):
        raise _fail(where, field_name, T, f"must have shape (4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise _fail(where, field_name, T, "all entries must be finite")
    if np.max(np.abs(T[3] - [0.0, 0.0, 0.0, 1.0])) > 1e-12:
        raise _fail(where, f"{field_name}[3]", T[3], "last row must be [0, 0, 0, 1]")
    R = T[:3, :3]
    ortho = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if ortho > ROTATION_TOLERANCE:
        raise _fail(where, f"{field_name}[:3,:3]", R,
                    f"rotation must be orthonormal within {ROTATION_TOLERANCE:g} (max |R^T R - I| = {ortho:.3g})")
    det = float(np.linalg.det(R))
    if abs(det - 1.0) > ROTATION_TOLERANCE:
        raise _fail(where, f"{field_name}[:3,:3]", R,
                    f"rotation determinant must be +1 within {ROTATION_TOLERANCE:g} (got {det:.9g})")
    return T


def _intrinsics_from(d: Any, where: str) -> CameraIntrinsics:
    if isinstance(d, CameraIntrinsics):
        d = {k: getattr(d, k) for k in ("width", "height", "fx", "fy", "cx", "cy")}
    if not isinstance(d, dict):
        raise _fail(where, "intrinsics", d, "must be an object with width, height, fx, fy, cx, cy")
    out: dict[str, Any] = {}
    for k in ("width", "height"):
        v = d.get(k)
        integral = isinstance(v, (int, np.integer)) or (isinstance(v, float) and v.is_integer())
        if isinstance(v, bool) or not integral:
            raise _fail(where, f"intrinsics.{k}", v, "must be an integer number of pixels")
        if v <= 0:
            raise _fail(where, f"intrinsics.{k}", v, "must be > 0")
        out[k] = int(v)
    for k in ("fx", "fy", "cx", "cy"):
        v = d.get(k)
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
            raise _fail(where, f"intrinsics.{k}", v, "must be a number (pixels)")
        if not math.isfinite(float(v)):
            raise _fail(where, f"intrinsics.{k}", v, "must be finite")
        out[k] = float(v)
    for k in ("fx", "fy"):
        if out[k] <= 0:
            raise _fail(where, f"intrinsics.{k}", out[k], "focal length must be > 0")
    return CameraIntrinsics(**out)


def _json_safe(x: Any) -> Any:
    """Residuals as plain JSON (numpy scalars/arrays -> numbers/lists; non-finite floats -> None)."""
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, np.ndarray):
        return _json_safe(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    return x


@dataclass
class CameraCalibration:
    """One camera's calibration.

    Attributes:
        camera: the camera's name in the cell ('side', 'overhead', ...).
        method: how it was obtained ('charuco', 'depth', 'manual', 'truth').
        intrinsics: pinhole intrinsics (px) of the aligned colour/depth image.
        camera_to_base: 4x4 camera (OpenCV frame) -> robot base frame (m).
        depth_scale: ``z_true = depth_scale * z_measured``; in (0.5, 2).
        residuals: figures of merit from the solver (reprojection RMS px, held-out residual m, ...).
        date: ISO 8601 time the calibration was made (UTC).
        version: file format version (1).
    """

    camera: str
    method: str
    intrinsics: CameraIntrinsics
    camera_to_base: np.ndarray
    depth_scale: float = 1.0
    residuals: dict = field(default_factory=dict)
    date: str = field(default_factory=_now_iso)
    version: int = FORMAT_VERSION

    def __post_init__(self) -> None:
        self.validate("CameraCalibration")

    def validate(self, where: str) -> None:
        """Check every field; raise ``CalibrationFileError`` naming ``where`` (a file or a class)."""
        if isinstance(self.version, bool) or not isinstance(self.version, int) or self.version != FORMAT_VERSION:
            raise _fail(where, "version", self.version, f"supported version is {FORMAT_VERSION}")
        if not isinstance(self.camera, str) or not self.camera:
            raise _fail(where, "camera", self.camera, "must be a non-empty string")
        if not isinstance(self.method, str) or not self.method:
            raise _fail(where, "method", self.method, f"must be a non-empty string (one of {METHODS})")
        if not isinstance(self.date, str):
            raise _fail(where, "date", self.date, "must be an ISO 8601 string")
        try:
            datetime.fromisoformat(self.date)
        except ValueError:
            raise _fail(where, "date", self.date, "must be an ISO 8601 date-time") from None
        self.intrinsics = _intrinsics_from(self.intrinsics, where)
        self.camera_to_base = check_rigid(self.camera_to_base, where)
        ds = self.depth_scale
        if isinstance(ds, bool) or not isinstance(ds, (int, float, np.floating, np.integer)):
            raise _fail(where, "depth_scale", ds, "must be a number")
        ds = float(ds)
        lo, hi = DEPTH_SCALE_RANGE
        if not math.isfinite(ds) or not lo < ds < hi:
            raise _fail(where, "depth_scale", ds, f"must be finite and in ({lo}, {hi})")
        self.depth_scale = ds
        if not isinstance(self.residuals, dict):
            raise _fail(where, "residuals", self.residuals, "must be an object")

    # ------------------------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        K = self.intrinsics
        return {
            "version": self.version,
            "camera": self.camera,
            "method": self.method,
            "date": self.date,
            "intrinsics": {"width": K.width, "height": K.height, "fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy},
            "camera_to_base": np.asarray(self.camera_to_base, dtype=float).tolist(),
            "depth_scale": float(self.depth_scale),
            "residuals": _json_safe(self.residuals),
        }

    def save(self, path: str | os.PathLike) -> Path:
        """Write the JSON atomically (temporary file in the same folder, fsync, rename). Returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        text = json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n"
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
            raise
        return path

    @classmethod
    def from_dict(cls, d: Any, where: str = "calibration") -> CameraCalibration:
        if not isinstance(d, dict):
            raise _fail(where, "<root>", type(d).__name__, "must be a JSON object")
        required = ("version", "camera", "method", "date", "intrinsics", "camera_to_base", "depth_scale")
        for k in required:
            if k not in d:
                raise _fail(where, k, None, "is missing")
        unknown = sorted(set(d) - {*required, "residuals"})
        if unknown:
            raise _fail(where, unknown[0], d[unknown[0]], f"unknown field (known: {', '.join(required)}, residuals)")
        obj = cls.__new__(cls)
        obj.version = d["version"]
        obj.camera = d["camera"]
        obj.method = d["method"]
        obj.date = d["date"]
        obj.intrinsics = d["intrinsics"]
        obj.camera_to_base = d["camera_to_base"]
        obj.depth_scale = d["depth_scale"]
        obj.residuals = d.get("residuals", {})
        obj.validate(where)
        return obj

    @classmethod
    def load(cls, path: str | os.PathLike) -> CameraCalibration:
        """Read and validate a calibration file; raise ``CalibrationFileError`` on any problem."""
        path = Path(path)
        where = f"calibration file {str(path)!r}"
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise CalibrationFileError(f"{where}: no such file") from None
        except (OSError, UnicodeDecodeError) as e:
            raise CalibrationFileError(f"{where}: cannot be read ({e})") from None
        try:
            d = json.loads(text, parse_constant=lambda c: float(c))
        except json.JSONDecodeError as e:
            raise CalibrationFileError(f"{where}: not valid JSON ({e})") from None
        return cls.from_dict(d, where)
