"""The dashboard server (port 29999): newline-terminated text commands, one reply line each.

Replies use the wording of a PolyScope 5 controller, which ur_rtde's ``DashboardClient`` parses
(e.g. ``Program running: true``, ``Protective stop releasing``, a bare serial number).
"""

from __future__ import annotations

import logging
import socket

from drivers.ursim import variables as V
from drivers.ursim.controller import Controller

log = logging.getLogger("drivers.ursim.dashboard")

WELCOME = "Connected: Universal Robots Dashboard Server"
UNLOCK_REFUSED = ("Cannot unlock protective stop until 5s after occurrence. Always inspect cause of protective "
                  "stop before unlocking")

ROBOT_MODES = {-1: "NO_CONTROLLER", 0: "DISCONNECTED", 1: "CONFIRM_SAFETY", 2: "BOOTING", 3: "POWER_OFF",
               4: "POWER_ON", 5: "IDLE", 6: "BACKDRIVE", 7: "RUNNING", 8: "UPDATING_FIRMWARE"}
SAFETY_MODES = {1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY", 5: "SAFEGUARD_STOP",
                6: "SYSTEM_EMERGENCY_STOP", 7: "ROBOT_EMERGENCY_STOP", 8: "VIOLATION", 9: "FAULT",
                10: "VALIDATE_JOINT_ID", 11: "UNDEFINED_SAFETY_MODE", 12: "AUTOMATIC_MODE_SAFEGUARD_STOP",
                13: "SYSTEM_THREE_POSITION_ENABLING_STOP"}
RUNTIME = {V.RUNTIME_STOPPING: "STOPPING", V.RUNTIME_STOPPED: "STOPPED", V.RUNTIME_PLAYING: "PLAYING",
           V.RUNTIME_PAUSING: "PAUSING", V.RUNTIME_PAUSED: "PAUSED", V.RUNTIME_RESUMING: "RESUMING"}


class Dashboard:
    """Turns one dashboard command line into its reply (thread-safe: work on the robot goes through
    ``Controller.call``)."""

    def __init__(self, controller: Controller) -> None:
        self.c = controller

    def handle(self, line: str) -> str:
        cmd = line.strip()
        low = cmd.lower()
        c = self.c
        s = c.snapshot
        if low == "running":
            return f"Program running: {'true' if c.runtime_state == V.RUNTIME_PLAYING else 'false'}"
        if low == "robotmode":
            return f"Robotmode: {ROBOT_MODES.get(s.robot_mode, str(s.robot_mode))}"
        if low == "safetymode":
            return f"Safetymode: {SAFETY_MODES.get(s.safety_mode, str(s.safety_mode))}"
        if low == "safetystatus":
            return f"Safetystatus: {SAFETY_MODES.get(s.safety_mode, str(s.safety_mode))}"
        if low == "programstate":
            return f"{RUNTIME.get(c.runtime_state, 'STOPPED')} {c.program_name}"
        if low == "polyscopeversion":
            return c.config.polyscope_version
        if low == "get serial number":
            return c.config.serial_number
        if low == "get robot model":
            return c.config.robot_model
        if low == "is in remote control":
            return "true"
        if low == "get operational mode":
            return "NONE"
        if low == "unlock protective stop":
            ok, why = c.call(c.unlock_protective_stop)
            if ok:
                return "Protective stop releasing"
            log.info("unlock protective stop refused: %s", why)
            return UNLOCK_REFUSED
        if low == "close safety popup":
            c.call(c.close_safety_popup)
            return "closing safety popup"
        if low == "stop":
            return "Stopped" if c.call(c.stop_program) else "Failed to execute: stop"
        if low == "pause":
            return "Pausing program" if c.call(c.pause_program) else "Failed to execute: pause"
        if low == "play":
            return "Starting program" if c.call(c.play_program) else "Failed to execute: play"
        if low.startswith("popup "):
            c.popup = cmd[6:]
            return "showing popup"
        if low == "close popup":
            c.popup = None
            return "closing popup"
        if low == "power on":
            return "Powering on"
        if low == "power off":
            return "Powering off"
        if low == "brake release":
            return "Brake releasing"
        if low == "restart safety":
            return "Restarting safety"
        if low == "get loaded program":
            return f"Loaded program: {c.program_name}" if c.program is not None else "No program loaded"
        if low == "isprogramsaved":
            return f"true {c.program_name}"
        if low.startswith("addtolog "):
            c.note(f"dashboard log: {cmd[9:]}")
            return "Added log message"
        if low.startswith("load "):
            return f"File not found: {cmd[5:]}"
        if low == "ursim stats":  # not a UR command: the emulator's own loop timing
            st = c.stats
            return (f"periods {st.periods} late {st.late_periods} resyncs {st.resyncs} "
                    f"max_lateness {st.max_lateness * 1e3:.2f} ms max_work {st.max_work * 1e3:.2f} ms "
                    f"max_servo_backlog {st.max_servo_backlog} merged_servo_targets {st.merged_servo_targets} "
                    f"timestamp {s.timestamp:.3f} s")
        if low == "quit":
            return "Disconnected"
        return f"could not understand: '{cmd}'"

    def serve(self, sock: socket.socket, peer: str = "") -> None:
        """Serve one client connection until it closes (own thread)."""
        with sock:
            try:
                sock.sendall((WELCOME + "\n").encode())
                buf = b""
                while True:
                    data = sock.recv(4096)
                    if not data:
                        return
                    buf += data
                    while b"\n" in buf:
                        line, buf = buf.split(b"\n", 1)
                        text = line.decode(errors="replace")
                        try:
                            reply = self.handle(text)
                        except Exception as e:  # a reply must go back whatever failed
                            log.exception("dashboard command %r failed", text)
                            reply = f"Failed to execute: {text.strip()} ({e})"
                        sock.sendall((reply + "\n").encode())
                        if text.strip().lower() == "quit":
                            return
            except OSError:
                return
