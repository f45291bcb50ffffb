"""What the emulated controller publishes each period, and how each RTDE output variable reads from it.

Units: rad, rad/s, rad/s^2, m, m/s, s; poses [x, y, z, rx, ry, rz] (axis-angle) in the base frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from drivers.ursim import variables as V

ZERO6 = (0.0,) * 6
ZERO3 = (0.0,) * 3


@dataclass(frozen=True)
class Snapshot:
    """One period's controller state (immutable; the control loop publishes a new one each period)."""

    timestamp: float = 0.0  # s since the controller started (simulated time of the backing robot)
    q: tuple = ZERO6  # rad
    qd: tuple = ZERO6  # rad/s
    target_q: tuple = ZERO6
    target_qd: tuple = ZERO6
    target_qdd: tuple = ZERO6
    tcp_pose: tuple = ZERO6  # m, rad (axis-angle)
    tcp_speed: tuple = ZERO6  # m/s, rad/s
    target_tcp_pose: tuple = ZERO6
    target_tcp_speed: tuple = ZERO6
    robot_mode: int = 7
    safety_mode: int = 1
    runtime_state: int = V.RUNTIME_STOPPED
    robot_status_bits: int = V.ROBOT_STATUS_POWER_ON
    safety_status_bits: int = V.SAFETY_STATUS_NORMAL
    digital_out_bits: int = 0  # bits 0-7 standard, 8-15 configurable, 16-17 tool
    digital_in_bits: int = 0  # bits 0-7 standard, 16-17 tool (driven by the backing cell's wiring)
    speed_scaling: float = 1.0
    execution_time: float = 0.0  # s the last period's work took
    payload: float = 0.0  # kg
    payload_cog: tuple = ZERO3  # m
    out_int: tuple = (0,) * V.N_REGISTERS
    out_double: tuple = (0.0,) * V.N_REGISTERS
    in_int: tuple = (0,) * V.N_REGISTERS
    in_double: tuple = (0.0,) * V.N_REGISTERS
    extra: dict = field(default_factory=dict)  # other input variables by name (speed slider, ...)


_CONST: dict[str, object] = {
    "target_current": ZERO6,
    "target_moment": ZERO6,
    "actual_current": ZERO6,
    "actual_current_window": ZERO6,
    "joint_control_output": ZERO6,
    "actual_TCP_force": ZERO6,
    "joint_temperatures": (30.0,) * 6,
    "joint_mode": (V.JOINT_MODE_RUNNING,) * 6,
    "safety_status": 1,
    "actual_tool_accelerometer": (0.0, 0.0, 9.81),
    "target_speed_fraction": 1.0,
    "actual_momentum": 0.0,
    "actual_main_voltage": 48.0,
    "actual_robot_voltage": 48.0,
    "actual_robot_current": 0.5,
    "actual_joint_voltage": (48.0,) * 6,
    "elbow_position": ZERO3,
    "elbow_velocity": ZERO3,
    "analog_io_types": 0,
    "standard_analog_input0": 0.0,
    "standard_analog_input1": 0.0,
    "standard_analog_output0": 0.0,
    "standard_analog_output1": 0.0,
    "io_current": 0.0,
    "euromap67_input_bits": 0,
    "euromap67_output_bits": 0,
    "euromap67_24V_voltage": 0.0,
    "euromap67_24V_current": 0.0,
    "tool_mode": 0,
    "tool_analog_input_types": 0,
    "tool_analog_input0": 0.0,
    "tool_analog_input1": 0.0,
    "tool_output_voltage": 24,
    "tool_output_current": 0.0,
    "tool_temperature": 30.0,
    "tcp_force_scalar": 0.0,
    "output_bit_registers0_to_31": 0,
    "output_bit_registers32_to_63": 0,
    "input_bit_registers0_to_31": 0,
    "input_bit_registers32_to_63": 0,
    "tool_output_mode": 0,
    "tool_digital_output0_mode": 0,
    "tool_digital_output1_mode": 0,
    "payload_inertia": ZERO6,
    "script_control_line": 0,
    "ft_raw_wrench": ZERO6,
    "joint_position_deviation_ratio": 0.0,
    "collision_detection_ratio": 0.0,
    "time_scale_source": 0,
}

_FIELDS: dict[str, str] = {
    "timestamp": "timestamp",
    "target_q": "target_q",
    "target_qd": "target_qd",
    "target_qdd": "target_qdd",
    "actual_q": "q",
    "actual_qd": "qd",
    "actual_TCP_pose": "tcp_pose",
    "actual_TCP_speed": "tcp_speed",
    "target_TCP_pose": "target_tcp_pose",
    "target_TCP_speed": "target_tcp_speed",
    "robot_mode": "robot_mode",
    "safety_mode": "safety_mode",
    "runtime_state": "runtime_state",
    "robot_status_bits": "robot_status_bits",
    "safety_status_bits": "safety_status_bits",
    "actual_digital_output_bits": "digital_out_bits",
    "actual_digital_input_bits": "digital_in_bits",
    "speed_scaling": "speed_scaling",
    "actual_execution_time": "execution_time",
    "payload": "payload",
    "payload_cog": "payload_cog",
}


def getter(name: str) -> Callable[[Snapshot], object]:
    """A function reading output variable ``name`` from a snapshot (call only for names ``output_type`` knows)."""
    if name in _FIELDS:
        attr = _FIELDS[name]
        return lambda s: getattr(s, attr)
    m = V.REGISTER_PATTERN.match(name)
    if m:
        direction, kind, idx = m.group(1), m.group(2), int(m.group(3))
        if kind == "bit":
            return lambda s: False
        attr = ("out_" if direction == "output" else "in_") + kind
        return lambda s: getattr(s, attr)[idx]
    if name in _CONST:
        value = _CONST[name]
        return lambda s: s.extra.get(name, value)
    raise KeyError(f"no getter for RTDE output variable {name!r}")
