"""``tossingbot run --video FILE``: an MP4 of the simulated cell, rendered at a fixed rate of simulated time.

A viewer camera (not one of the cell's cameras; it sees the bin, the arm and the boxes) renders every
``1 / fps`` s of simulated time from a post-period hook of the simulated robot, so the video plays at real
speed whatever the simulator's real-time factor. Frames are written with OpenCV's ``VideoWriter`` (mp4v).
Rendering costs wall time (about 20 ms per 320 x 240 frame here): a video slows a run down.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from drivers.pybullet.camera import SimCamera
from drivers.pybullet.spec import CameraSpec


@dataclass(frozen=True)
class VideoConfig:
    """Viewer camera pose (m, base frame), image size (px) and frame rate (frames per simulated second)."""

    position: tuple[float, float, float] = (1.9, -1.7, 1.3)
    look_at: tuple[float, float, float] = (0.45, 0.0, -0.15)
    width: int = 480
    height: int = 360
    fov_x_deg: float = 60.0
    fps: float = 15.0

    def __post_init__(self) -> None:
        if not (16 <= self.width <= 1920 and 16 <= self.height <= 1080):
            raise ValueError(f"video size {self.width} x {self.height} px must be within 16..1920 x 16..1080")
        if not 1.0 <= self.fps <= 60.0:
            raise ValueError(f"video fps {self.fps} must be within 1..60 frames per second")
        if not 10.0 <= self.fov_x_deg <= 120.0:
            raise ValueError(f"video fov_x_deg {self.fov_x_deg} must be within 10..120 deg")

    def camera_spec(self) -> CameraSpec:
        f = self.width / 2 / np.tan(np.radians(self.fov_x_deg) / 2)
        return CameraSpec("video", self.position, self.look_at, (0.0, 0.0, 1.0), self.width, self.height, f, f,
                          self.width / 2, self.height / 2, 0.1, 6.0)


class VideoRecorder:
    """Records ``sim`` (a ``drivers.pybullet.cell.SimCell``) to ``path`` until ``close()``."""

    def __init__(self, sim, path: str | Path, config: VideoConfig | None = None):
        self.config = cfg = config or VideoConfig()
        self.path = Path(path)
        if self.path.suffix.lower() != ".mp4":
            raise ValueError(f"video file {self.path} must end in .mp4")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._camera = SimCamera(sim.client, cfg.camera_spec(), sim.robot.getTimestamp, np.random.default_rng(0))
        self._writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), cfg.fps,
                                       (cfg.width, cfg.height))
        if not self._writer.isOpened():
            raise RuntimeError(f"OpenCV cannot write an mp4v video to {self.path}")
        self.frames = 0
        self._next = sim.robot.getTimestamp()
        self._open = True
        sim.robot.add_post_period_hook(self._on_period)

    def _on_period(self, t: float) -> None:
        if self._open and t >= self._next - 1e-9:
            self._writer.write(cv2.cvtColor(self._camera.read().color, cv2.COLOR_RGB2BGR))
            self.frames += 1
            self._next += 1.0 / self.config.fps

    def close(self) -> None:
        if self._open:
            self._open = False
            self._writer.release()
