"""A UR controller emulator: the real ur_rtde library (and ``drivers.ur``) drives a simulated robot.

Servers on one loopback address, backed by a robot with the ``drivers.pybullet.SimRobot`` API:
- RTDE, port 30004 (``rtde_server``, ``protocol``): protocol versions 1-2, controller version 5.11 (e-Series,
  so ur_rtde runs at 500 Hz), output recipes at any divisor of 500 Hz, input recipes, start/pause, text
  messages (warnings such as a protective stop are sent to the clients);
- dashboard, port 29999 (``dashboard``): PolyScope 5 replies; ``unlock protective stop`` is refused until 5 s
  after the stop (on the controller's clock); ``ursim stats`` (not a UR command) reports the loop's timing;
- script, ports 30001-30003 (``script_server``, ``programs``): ur_rtde's ``rtde_control`` program is
  recognised and emulated (``control_script``: its register handshake and commands moveJ, moveL, servoJ,
  speedJ, servoStop, speedStop, stopJ, stopL, protective stop, getStepTime, isSteady, setPayload, setTcp,
  stop script, ...); other programs run their digital-output and register-write statements only.
The control loop (``controller``) runs in real time at the robot's period: inputs, one iteration of the
program, ``robot.step_period()``, safety, outputs. Where the host cannot keep it in real time (a rendered frame,
other work on the cores), the servo targets a client streamed meanwhile wait and are applied one per period,
with the digital outputs in their place among them, while the loop catches up
(``EmulatorConfig.max_servo_lag``). A protective stop pauses the program: commands then fail
in ur_rtde until the stop is unlocked and the script re-uploaded.

Run it in its own process (``python -m drivers.ursim --robot-factory module:function --host 127.0.0.2``,
``process.emulator_process(robot_factory=...)``, or ``serve`` in a subprocess): ur_rtde's constructors hold the
GIL while they wait for the controller. The backing robot always comes from the caller (the application's
factory); the emulator has none of its own.
"""

from __future__ import annotations

from drivers.ursim.controller import EmulatorConfig
from drivers.ursim.server import Emulator, serve

__all__ = ["Emulator", "EmulatorConfig", "serve"]
