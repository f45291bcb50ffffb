"""The real cell: a UR robot over ur_rtde (``drivers.ur.robot``), grippers (``rg2``, ``robotiq``) and a
RealSense camera (``realsense``; ``emulated_realsense`` runs that driver on rendered frames).

Importing this package imports no vendor SDK: ur_rtde and pyrealsense2 are imported when a driver connects.
``from drivers.ur import URRobot`` loads ``drivers.ur.robot`` on first use.
"""

from __future__ import annotations

import importlib

_LAZY = {"URRobot": "drivers.ur.robot", "URRobotConfig": "drivers.ur.robot"}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'drivers.ur' has no attribute {name!r}")
