"""A small ground-station link over the bus: upload references, arm, switch modes.

Each call waits for the autopilot's answer (HELI_*_ACK, COMMAND_ACK) and raises
:class:`Refused` with the result code, or :class:`TimedOut`. Used by the launcher to load a
scenario into the autopilot the same way a mission script does.
"""

from __future__ import annotations

import time

from helisitl.core.signals import Signal
from helisitl.protocol.codec import fields_from_row
from helisitl.protocol.constants import (
    AXIS_NAMES,
    CMD_ARM_DISARM,
    CMD_DO_SET_MODE,
    HELI_RESULT_ACCEPTED,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_NAMES,
    MODES,
    TRAJECTORY_AXES,
)
from helisitl.protocol.constants import HELI_RESULT_NAMES as RESULT_NAMES


class Refused(RuntimeError):
    def __init__(self, what: str, code: int, reason: str):
        super().__init__(f"{what} refused: {reason} (result {code})")
        self.code = code


class TimedOut(RuntimeError):
    pass


class GcsLink:
    def __init__(self, bus, target_system: int = 1, target_component: int = 1, timeout: float = 10.0):
        self.bus, self.target = bus, (target_system, target_component)
        self.timeout = timeout
        self.seq = 0
        self._acks = {name: bus.subscribe(name) for name in
                      ("HELI_TRAJECTORY_ACK", "HELI_BOUNDARY_ACK", "COMMAND_ACK", "HEARTBEAT")}  # fmt: skip

    def wait_heartbeat(self, timeout: float = 60.0):
        deadline = time.monotonic() + timeout
        sub = self._acks["HEARTBEAT"]
        while time.monotonic() < deadline:
            msg = sub.recv(timeout=0.5)
            if msg is not None and msg.get_srcSystem() == self.target[0] and msg.get_srcComponent() == self.target[1]:
                return msg
        raise TimedOut(f"no HEARTBEAT from system {self.target[0]} component {self.target[1]} in {timeout} s")

    def _wait(self, name: str, match, what: str):
        deadline = time.monotonic() + self.timeout
        sub = self._acks[name]
        while time.monotonic() < deadline:
            msg = sub.recv(timeout=0.2)
            if msg is not None and match(msg):
                return msg
        raise TimedOut(f"{what}: no {name} within {self.timeout} s")

    def set_trajectory(self, axis: int, signal: Signal, activation_usec: int = 0) -> None:
        self.seq = (self.seq + 1) & 0xFFFF
        c, n, a, w, p = fields_from_row(signal.row())
        self.bus.publish(self.bus.mav.heli_trajectory_encode(*self.target, self.seq, axis, activation_usec,
                                                             c, n, a, w, p))  # fmt: skip
        seq = self.seq
        ack = self._wait("HELI_TRAJECTORY_ACK", lambda m: m.seq == seq and m.axis == axis,
                         f"trajectory {AXIS_NAMES[axis]}")  # fmt: skip
        if ack.result != HELI_RESULT_ACCEPTED:
            raise Refused(f"trajectory {AXIS_NAMES[axis]}", ack.result, RESULT_NAMES[ack.result])

    def set_boundary(self, axis: int, lower: Signal, upper: Signal, activation_usec: int = 0) -> None:
        self.seq = (self.seq + 1) & 0xFFFF
        lo, up = fields_from_row(lower.row()), fields_from_row(upper.row())
        self.bus.publish(self.bus.mav.heli_boundary_encode(*self.target, self.seq, axis, activation_usec,
                                                           *lo, *up))  # fmt: skip
        seq = self.seq
        ack = self._wait("HELI_BOUNDARY_ACK", lambda m: m.seq == seq and m.axis == axis,
                         f"boundary {AXIS_NAMES[axis]}")  # fmt: skip
        if ack.result != HELI_RESULT_ACCEPTED:
            raise Refused(f"boundary {AXIS_NAMES[axis]}", ack.result, RESULT_NAMES[ack.result])

    def command(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.bus.publish(self.bus.mav.command_long_encode(*self.target, command, 0, *p))
        ack = self._wait("COMMAND_ACK", lambda m: m.command == command, f"command {command}")
        if ack.result != MAV_RESULT_ACCEPTED:
            raise Refused(f"command {command}", ack.result, MAV_RESULT_NAMES.get(ack.result, "?"))

    def arm(self, arm: bool = True) -> None:
        self.command(CMD_ARM_DISARM, 1.0 if arm else 0.0)

    def set_mode(self, name: str) -> None:
        if name not in MODES:
            raise ValueError(f"unknown mode {name!r} (modes: {', '.join(MODES)})")
        self.command(CMD_DO_SET_MODE, float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(MODES[name]))

    def load_scenario(self, sc) -> None:
        """Boundaries first (the SPA needs them), then the trajectory, each acknowledged."""
        for axis, name in enumerate(AXIS_NAMES):
            self.set_boundary(axis, sc.lower[name], sc.upper[name])
        for axis in TRAJECTORY_AXES:
            name = AXIS_NAMES[axis]
            self.set_trajectory(axis, sc.trajectory[name])
