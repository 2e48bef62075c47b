"""The vehicle's state as the ground station last heard it: position, velocity, attitude, mode and arming,
the controller's references and bounds, and the one-line status ``heli-gcs status`` / ``watch`` print.
Nothing here sends: the values are those :meth:`Vehicle.pump` noted, waited for once if never heard."""

from __future__ import annotations

from helisitl.protocol.constants import (
    MAV_MODE_FLAG_SAFETY_ARMED,
    MISSION_STATE_NO_MISSION,
    MISSION_TOTAL_NONE,
    MODE_NAMES,
)


def mission_text(progress: tuple[int, int, int] | None) -> str:
    """The status line's mission part: `` mission=seq/total``, `` mission=none`` when the vehicle says it
    holds none (MISSION_CURRENT's total is then its invalid value, not a count), nothing if not heard."""
    if progress is None:
        return ""
    seq, total, state = progress
    if total == MISSION_TOTAL_NONE or state == MISSION_STATE_NO_MISSION:
        return " mission=none"
    return f" mission={seq}/{total}" if total else ""


class TelemetryService:
    def __init__(self, vehicle):
        self.v = vehicle

    def _latest(self, kind: str, timeout_sim: float = 10.0):
        v = self.v
        if kind not in v.last:
            v.wait_until(lambda x: kind in x.last, timeout_sim, kind)
        return v.last[kind]

    def position(self) -> tuple[float, float, float]:
        m = self._latest("LOCAL_POSITION_NED")
        return (m.x, m.y, m.z)

    def velocity(self) -> tuple[float, float, float]:
        m = self._latest("LOCAL_POSITION_NED")
        return (m.vx, m.vy, m.vz)

    def attitude(self) -> tuple[float, float, float]:
        """Roll, pitch, yaw in radians."""
        m = self._latest("ATTITUDE")
        return (m.roll, m.pitch, m.yaw)

    def heartbeat(self):
        return self._latest("HEARTBEAT")

    def mode(self) -> str:
        beat = self.heartbeat()
        return MODE_NAMES.get(beat.custom_mode, str(beat.custom_mode))

    def armed(self) -> bool:
        return bool(self.heartbeat().base_mode & MAV_MODE_FLAG_SAFETY_ARMED)

    def controller(self):
        """The latest HELI_CTRL_POS (desired, safe reference, bounds in force), or None: only on a
        vehicle connected with ``extra=("HELI_CTRL_POS",)`` or over UDP, and only while flying."""
        return self.v.last.get("HELI_CTRL_POS")

    def status_line(self) -> str:
        """time, mode, position, tracking errors (state - safe reference), margins to the bounds, mission
        progress, pacing; and how many SYSTEM_TIMEs not from the simulator were ignored, if any."""
        v = self.v
        t = v.time()
        pos = self.position()
        text = (f"t={t:.2f}s" if t is not None else "t=?") + f" mode={self.mode()}{' armed' if self.armed() else ''}"
        text += " pos=({:.2f},{:.2f},{:.2f})".format(*pos)
        ctrl = self.controller()
        if ctrl is not None:
            errors = [p - r for p, r in zip(pos, ctrl.pos_r, strict=True)]
            margins = [min(p - lo, hi - p) for p, lo, hi in zip(pos, ctrl.bound_low, ctrl.bound_up, strict=True)]
            text += " err=({:.3f},{:.3f},{:.3f})".format(*errors) + " margin=({:.2f},{:.2f},{:.2f})".format(*margins)
        else:
            text += " err=- margin=-"
        text += mission_text(v.mission.progress())
        rtf = self.real_time_factor()
        if rtf is not None:
            text += f" rtf=x{rtf:.2f}"
        if v.ignored_clock:
            text += f" ignored_system_time={v.ignored_clock}"  # not the simulator's: someone else's clock
        return text

    def real_time_factor(self) -> float | None:
        """The simulator's achieved real-time factor (simulated s per wall s, about the last wall
        second; below the ``--speed`` cap when the stack cannot keep up), or None if not heard."""
        msg = self.v.last.get("NAMED_VALUE_FLOAT:rtf")
        return None if msg is None else float(msg.value)
