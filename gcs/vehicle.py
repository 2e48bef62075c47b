"""The scripting API: a vehicle handle with one object per service (in the spirit of MAVSDK-Python).

    from gcs import Vehicle, MissionItem
    with Vehicle.connect("udpout:127.0.0.1:14550") as v:      # or "zenoh:RUN_ID@tcp/127.0.0.1:7447"
        v.mission.upload([MissionItem.waypoint(10, 0, -10), MissionItem.waypoint(10, 10, -10)])
        v.action.arm(); v.action.set_mode("mission")
        v.mission.wait_reached(1, timeout_sim=60)
        v.boundaries.set("X", lower="3 + 0.6*cos(0.02*t)", upper="14 + sin(0.1*t)")
        v.wait_until(lambda v: v.telemetry.position()[0] > 3, timeout_sim=30)

Every call returns or raises: :class:`Refused` (the vehicle said no; ``.code`` is its result
code and the message names it) or :class:`TimedOut` (no answer; the message says after how
much simulated time). Timeouts are in simulated seconds, with a wall-clock safety limit for a clock
that does not run (``wall_factor`` x the timeout + ``wall_grace`` s). Only the simulator moves the
clock: its SYSTEM_TIME (system ``target_system``, component SIM_COMPID; on the bus, its own key). Every
other SYSTEM_TIME, whoever sent it, is ignored and counted in ``ignored_clock``; telemetry stamps
never move it either. Protocol re-sends (MISSION_COUNT, item requests) are
paced in wall time like the autopilot's, since they are about the link.

No HEARTBEAT of type GCS is sent unless ``gcs_heartbeat=True``: the autopilot arms its
ground-station-lost failsafe on the first one, and a one-shot command-line call would set it
off seconds after it exits.

STATUSTEXT longer than one frame arrives in MAVLink 2 chunks (id, chunk_seq) and is joined
before it goes into ``texts`` (the newest 500); ``texts_received`` counts every text ever received,
so a reader can tell what is new once the deque is full.
"""

from __future__ import annotations

import math
import time
from collections import deque

from helisitl.core.signals import Signal, parse
from helisitl.protocol.codec import fields_from_row, row_from_fields
from helisitl.protocol.constants import ANGLE_AXES as _ANGLE_AXES
from helisitl.protocol.constants import (
    AXIS_ALL,
    AXIS_NAMES,
    CMD_ARM_DISARM,
    CMD_DO_SET_MODE,
    CMD_MISSION_START,
    HELI_RESULT_ACCEPTED,
    MAV_AUTOPILOT_INVALID,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_NAMES,
    MAV_STATE_ACTIVE,
    MAV_TYPE_GCS,
    MISSION_ACCEPTED,
    MISSION_RESULT_NAMES,
    MISSION_STATE_COMPLETE,
    MISSION_TYPE_MISSION,
    MODE_NAMES,
    MODES,
    SIM_COMPID,
    STATUSTEXT_LEN,
    TRAJECTORY_AXES,
)
from helisitl.protocol.constants import HELI_RESULT_NAMES as RESULT_NAMES

from .errors import Refused, TimedOut
from .items import MissionItem
from .transport import connect as connect_transport

ANGLE_AXES = set(_ANGLE_AXES)
RESEND_S = 1.0  # wall seconds before a protocol request is sent again
MAX_RESENDS = 5
MAX_PENDING_TEXTS = 16  # chunked STATUSTEXTs being joined at once (a lost last chunk is forgotten)


class TextAssembler:
    """Whole texts from STATUSTEXT frames: a frame with id 0 is a text of its own; frames sharing a
    nonzero id are chunks (by chunk_seq), and a chunk shorter than the field (a null) is the last."""

    def __init__(self):
        self._pending: dict[int, dict[int, bytes]] = {}

    def add(self, msg) -> str | None:
        """The text ``msg`` completes, or None while chunks are missing."""
        raw = bytes(getattr(msg, "_text_raw", msg.text.encode())).split(b"\0", 1)[0]
        text_id = getattr(msg, "id", 0)
        if not text_id:
            return raw.decode(errors="replace")
        parts = self._pending.pop(text_id, {})  # re-inserted: the dict's order is the age
        parts[msg.chunk_seq] = raw
        if len(raw) < STATUSTEXT_LEN:
            return b"".join(parts[k] for k in sorted(parts)).decode(errors="replace")
        self._pending[text_id] = parts
        while len(self._pending) > MAX_PENDING_TEXTS:
            del self._pending[next(iter(self._pending))]
        return None


def axis_index(axis) -> int:
    if isinstance(axis, int) and 0 <= axis < len(AXIS_NAMES):
        return axis
    names = {n.lower(): i for i, n in enumerate(AXIS_NAMES)}
    key = str(axis).strip().lower()
    if key not in names:
        raise ValueError(f"unknown axis {axis!r} (axes: {', '.join(AXIS_NAMES)})")
    return names[key]


def as_signal(value, axis: int) -> Signal:
    """Text or number, in degrees for the angle axes (the CLI's and the scenario files' unit)."""
    if isinstance(value, Signal):
        return value
    return parse(value, math.pi / 180 if axis in ANGLE_AXES else 1.0)


class Vehicle:
    def __init__(self, transport, target_system: int = 1, target_component: int = 1, *, gcs_heartbeat: bool = False,
                 wall_factor: float = 4.0, wall_grace: float = 10.0):  # fmt: skip
        self.transport, self.mav = transport, transport.mav
        self.target = (target_system, target_component)
        self.gcs_heartbeat, self.wall_factor, self.wall_grace = gcs_heartbeat, wall_factor, wall_grace
        self.sim_us: int | None = None
        self._ignored_clock = 0  # SYSTEM_TIMEs polled that were not the simulator's
        self.last: dict = {}
        self.reached: list[int] = []
        self.texts: deque = deque(maxlen=500)
        self.texts_received = 0  # every text so far: ``texts`` keeps only the newest
        self._assembler = TextAssembler()
        self._seq = 0
        self._beat_at = 0.0
        self.mission = MissionService(self)
        self.boundaries = BoundaryService(self)
        self.trajectory = TrajectoryService(self)
        self.action = ActionService(self)
        self.telemetry = TelemetryService(self)

    @classmethod
    def connect(cls, url: str = "zenoh", *, target_system: int = 1, extra: tuple = (), **kw) -> Vehicle:
        return cls(connect_transport(url, target_system, extra), target_system, **kw)

    def close(self) -> None:
        self.transport.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- receiving --------------------------------------------------------------------------
    def from_vehicle(self, msg) -> bool:
        return (msg.get_srcSystem(), msg.get_srcComponent()) == self.target

    def for_me(self, msg) -> bool:
        """An answer addressed to us (or to everyone)."""
        return getattr(msg, "target_system", 0) in (0, self.mav.srcSystem) and self.from_vehicle(msg)

    def from_simulator(self, msg) -> bool:
        return (msg.get_srcSystem(), msg.get_srcComponent()) == (self.target[0], SIM_COMPID)

    @property
    def ignored_clock(self) -> int:
        """SYSTEM_TIMEs not from the simulator, ignored: those polled and those the transport kept back."""
        return self._ignored_clock + getattr(self.transport, "ignored_clock", 0)

    def _note(self, msg) -> None:
        kind = msg.get_type()
        if kind == "SYSTEM_TIME":
            self._note_clock(msg)
            return
        if msg.get_srcSystem() != self.target[0]:
            return
        if self.from_vehicle(msg):
            self.last[kind] = msg
        elif kind == "NAMED_VALUE_FLOAT" and self.from_simulator(msg):  # its pacing: rtf (live), rtf_run
            self.last[f"{kind}:{msg.name}"] = msg
        if kind == "MISSION_ITEM_REACHED" and self.from_vehicle(msg):
            self.reached.append(msg.seq)
        elif kind == "STATUSTEXT" and self.from_vehicle(msg):
            text = self._assembler.add(msg)
            if text is not None:
                self.texts.append(text)
                self.texts_received += 1

    def _note_clock(self, msg) -> None:
        # a forged clock would end waits early or stretch them (t = 4e12 s once, through the UDP bridge)
        if not self.from_simulator(msg):
            self._ignored_clock += 1
            return
        stamp = msg.time_unix_usec
        if 0 < stamp < 1 << 62:
            self.sim_us = stamp if self.sim_us is None else max(self.sim_us, stamp)
        self.last["SYSTEM_TIME"] = msg

    def new_texts(self, seen: int) -> list[str]:
        """The texts received after the first ``seen`` (as many of them as ``texts`` still holds)."""
        new = min(self.texts_received - seen, len(self.texts))
        return list(self.texts)[len(self.texts) - new :] if new > 0 else []

    def pump(self) -> list:
        """Take in what has arrived; the messages, the autopilot's replies in the order it sent them (over
        UDP everything is: one socket), then on the bus the telemetry and the clock."""
        if self.gcs_heartbeat and time.monotonic() - self._beat_at >= 1.0:
            self._beat_at = time.monotonic()
            self.send(self.mav.heartbeat_encode(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE))
        msgs = self.transport.poll()
        for msg in msgs:
            self._note(msg)
        return msgs

    def send(self, msg) -> None:
        self.transport.send(msg)

    def time(self) -> float | None:
        """Simulated seconds (None until the vehicle's clock has been heard)."""
        return None if self.sim_us is None else self.sim_us * 1e-6

    def next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFFFF
        return self._seq

    # -- waiting ----------------------------------------------------------------------------
    def _deadline(self, timeout_sim: float):
        # the start is the first clock reading after the first poll: a vehicle not polled for a while
        # catches up on its clock there, which is no time spent waiting
        start_sim, start_wall = None, time.monotonic()
        wall_limit = self.wall_factor * timeout_sim + self.wall_grace

        def expired(what: str) -> None:
            nonlocal start_sim
            now = self.time()
            if start_sim is None:
                start_sim = now
            sim = 0.0 if now is None or start_sim is None else now - start_sim
            wall = time.monotonic() - start_wall
            if sim >= timeout_sim or wall >= wall_limit:
                clock = "" if now is not None else ", no simulated clock heard"
                raise TimedOut(f"{what}: timed out after {sim:.1f} s of simulated time ({wall:.1f} s wall{clock})")

        return expired

    def wait_for(self, match, what: str, timeout_sim: float = 10.0, resend=None):
        """The first message for which ``match(msg)`` is true. ``resend``: called every
        ``RESEND_S`` wall seconds without it, at most ``MAX_RESENDS`` times (protocol retries)."""
        expired = self._deadline(timeout_sim)
        sent_at, resends = time.monotonic(), 0
        while True:
            for msg in self.pump():
                if match(msg):
                    return msg
            expired(what)
            if resend is not None and resends < MAX_RESENDS and time.monotonic() - sent_at >= RESEND_S:
                resend()
                sent_at, resends = time.monotonic(), resends + 1
            time.sleep(0.002)

    def wait_until(self, predicate, timeout_sim: float = 30.0, what: str | None = None):
        """Wait until ``predicate(vehicle)`` is truthy; returns its value."""
        expired = self._deadline(timeout_sim)
        while True:
            self.pump()
            value = predicate(self)
            if value:
                return value
            expired(what or getattr(predicate, "__name__", "condition"))
            time.sleep(0.005)

    def sleep(self, seconds_sim: float) -> None:
        """Let ``seconds_sim`` of simulated time pass."""
        self.wait_until(lambda v: v.time() is not None, timeout_sim=10.0, what="simulated clock")
        until = self.time() + seconds_sim
        self.wait_until(lambda v: v.time() >= until, timeout_sim=seconds_sim + 1.0, what="sleep")

    def wait_heartbeat(self, timeout_sim: float = 30.0):
        return self.wait_for(lambda m: m.get_type() == "HEARTBEAT" and self.from_vehicle(m), "HEARTBEAT",
                             timeout_sim)  # fmt: skip

    def command(self, command: int, *params: float, what: str | None = None, timeout_sim: float = 10.0) -> None:
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        msg = self.mav.command_long_encode(*self.target, command, 0, *p)
        self.send(msg)
        ack = self.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command and self.for_me(m),
                            what or f"command {command}", timeout_sim)  # fmt: skip
        if ack.result != MAV_RESULT_ACCEPTED:
            raise Refused(what or f"command {command}", ack.result, MAV_RESULT_NAMES.get(ack.result, "?"))


class MissionService:
    def __init__(self, vehicle: Vehicle):
        self.v = vehicle

    def upload(self, items, timeout_sim: float = 10.0) -> None:
        """Send ``items`` (MissionItem list) with the mission protocol; raises Refused with the
        MAV_MISSION_RESULT the vehicle answered (the old mission then stays in force)."""
        v, items = self.v, list(items)
        count_msg = v.mav.mission_count_encode(*v.target, len(items), MISSION_TYPE_MISSION)
        v.send(count_msg)
        started = False

        def wanted(m):
            if not v.for_me(m) or getattr(m, "mission_type", MISSION_TYPE_MISSION) != MISSION_TYPE_MISSION:
                return False
            return m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")

        last_sent = None
        while True:
            resend = None if started else lambda: v.send(count_msg)  # COUNT again until the first request
            msg = v.wait_for(wanted, "mission upload", timeout_sim, resend=resend)
            if msg.get_type() == "MISSION_ACK":
                if msg.type == MISSION_ACCEPTED and (last_sent == len(items) - 1 or not items):
                    return
                if msg.type == MISSION_ACCEPTED:
                    continue  # a stale ack of an earlier upload
                why = MISSION_RESULT_NAMES.get(msg.type, str(msg.type))
                detail = next((t for t in reversed(v.texts) if t.startswith("mission refused")), "")
                raise Refused("mission upload", msg.type, why + (f" ({detail})" if detail else ""))
            if not 0 <= msg.seq < len(items):
                continue
            started = True
            v.send(items[msg.seq].to_msg(v.mav, v.target, msg.seq, current=int(msg.seq == 0)))
            last_sent = msg.seq

    def download(self, timeout_sim: float = 10.0) -> list[MissionItem]:
        v = self.v
        request_list = v.mav.mission_request_list_encode(*v.target, MISSION_TYPE_MISSION)
        v.send(request_list)
        count = v.wait_for(
            lambda m: m.get_type() == "MISSION_COUNT" and v.for_me(m) and m.mission_type == MISSION_TYPE_MISSION,
            "mission download (count)",
            timeout_sim,
            resend=lambda: v.send(request_list),
        ).count
        items = []
        for seq in range(count):
            request = v.mav.mission_request_int_encode(*v.target, seq, MISSION_TYPE_MISSION)
            v.send(request)
            msg = v.wait_for(
                lambda m, s=seq: m.get_type() == "MISSION_ITEM_INT" and v.for_me(m) and m.seq == s,
                f"mission download (item {seq})",
                timeout_sim,
                resend=lambda r=request: v.send(r),
            )
            items.append(MissionItem.from_msg(msg))
        v.send(v.mav.mission_ack_encode(*v.target, MISSION_ACCEPTED, MISSION_TYPE_MISSION))
        return items

    def clear(self, timeout_sim: float = 10.0) -> None:
        v = self.v
        msg = v.mav.mission_clear_all_encode(*v.target, MISSION_TYPE_MISSION)
        v.send(msg)
        ack = v.wait_for(lambda m: m.get_type() == "MISSION_ACK" and v.for_me(m), "mission clear", timeout_sim,
                         resend=lambda: v.send(msg))  # fmt: skip
        if ack.type != MISSION_ACCEPTED:
            raise Refused("mission clear", ack.type, MISSION_RESULT_NAMES.get(ack.type, "?"))

    def start(self, first: int = 0) -> None:
        """MAV_CMD_MISSION_START: fly from item ``first`` (switches to mode mission)."""
        self.v.command(CMD_MISSION_START, float(first), what="mission start")

    def set_current(self, seq: int, timeout_sim: float = 10.0) -> None:
        v = self.v
        msg = v.mav.mission_set_current_encode(*v.target, seq)
        v.send(msg)
        v.wait_for(lambda m: m.get_type() == "MISSION_CURRENT" and v.from_vehicle(m) and m.seq == seq,
                   f"mission set current {seq}", timeout_sim, resend=lambda: v.send(msg))  # fmt: skip

    def progress(self) -> tuple[int, int, int] | None:
        """(current item, item count, MISSION_STATE) from the last MISSION_CURRENT."""
        msg = self.v.last.get("MISSION_CURRENT")
        return None if msg is None else (msg.seq, msg.total, msg.mission_state)

    def wait_reached(self, seq: int, timeout_sim: float = 60.0) -> None:
        self.v.wait_until(lambda v: seq in v.reached, timeout_sim, f"mission item {seq} reached")

    def wait_complete(self, timeout_sim: float = 120.0) -> None:
        self.v.wait_until(lambda v: (p := v.mission.progress()) is not None and p[2] == MISSION_STATE_COMPLETE,
                          timeout_sim, "mission complete")  # fmt: skip


class BoundaryService:
    def __init__(self, vehicle: Vehicle):
        self.v = vehicle

    def set(self, axis, lower, upper, at: float | None = None, timeout_sim: float = 10.0) -> None:
        """Bounds of one axis from ``at`` (simulated s; None: now). Text or Signal; degrees for angles."""
        v, index = self.v, axis_index(axis)
        lo, up = fields_from_row(as_signal(lower, index).row()), fields_from_row(as_signal(upper, index).row())
        seq = v.next_seq()
        activation = 0 if at is None else int(round(at * 1e6))
        v.send(v.mav.heli_boundary_encode(*v.target, seq, index, activation, *lo, *up))
        ack = v.wait_for(lambda m: m.get_type() == "HELI_BOUNDARY_ACK" and v.for_me(m) and m.seq == seq
                         and m.axis == index, f"boundary {AXIS_NAMES[index]}", timeout_sim)  # fmt: skip
        if ack.result != HELI_RESULT_ACCEPTED:
            raise Refused(f"boundary {AXIS_NAMES[index]}", ack.result, RESULT_NAMES[ack.result])

    def get(self, axis=None, timeout_sim: float = 10.0) -> dict[str, tuple[Signal, Signal]]:
        """The bounds in force: {axis name: (lower, upper)} as Signals in SI units (radians)."""
        v = self.v
        axes = list(range(len(AXIS_NAMES))) if axis is None else [axis_index(axis)]
        v.send(v.mav.heli_boundary_request_encode(*v.target, AXIS_ALL if axis is None else axes[0]))
        got = {}

        def collect(m):
            if m.get_type() == "HELI_BOUNDARY" and v.for_me(m) and m.axis in axes:
                got[m.axis] = m
            return len(got) == len(axes)

        v.wait_for(collect, "boundary get", timeout_sim)
        out = {}
        for index in axes:
            m = got[index]
            lower = Signal.from_row(_row(m.lower_c, m.lower_n_terms, m.lower_a, m.lower_w, m.lower_p))
            upper = Signal.from_row(_row(m.upper_c, m.upper_n_terms, m.upper_a, m.upper_w, m.upper_p))
            out[AXIS_NAMES[index]] = (lower, upper)
        return out


def _row(c, n, a, w, p):
    return row_from_fields(c, n, a, w, p)


class TrajectoryService:
    def __init__(self, vehicle: Vehicle):
        self.v = vehicle

    def set(self, axis, signal, at: float | None = None, timeout_sim: float = 10.0) -> None:
        """Desired trajectory of X, Y, Z (m) or psi (text in degrees) from ``at`` (simulated s; None: now)."""
        v, index = self.v, axis_index(axis)
        if index not in TRAJECTORY_AXES:
            raise ValueError(f"a trajectory is set for X, Y, Z or psi, not {AXIS_NAMES[index]}")
        c, n, a, w, p = fields_from_row(as_signal(signal, index).row())
        seq = v.next_seq()
        activation = 0 if at is None else int(round(at * 1e6))
        v.send(v.mav.heli_trajectory_encode(*v.target, seq, index, activation, c, n, a, w, p))
        ack = v.wait_for(lambda m: m.get_type() == "HELI_TRAJECTORY_ACK" and v.for_me(m) and m.seq == seq
                         and m.axis == index, f"trajectory {AXIS_NAMES[index]}", timeout_sim)  # fmt: skip
        if ack.result != HELI_RESULT_ACCEPTED:
            raise Refused(f"trajectory {AXIS_NAMES[index]}", ack.result, RESULT_NAMES[ack.result])


class ActionService:
    def __init__(self, vehicle: Vehicle):
        self.v = vehicle

    def arm(self) -> None:
        self.v.command(CMD_ARM_DISARM, 1.0, what="arm")

    def disarm(self) -> None:
        self.v.command(CMD_ARM_DISARM, 0.0, what="disarm")

    def set_mode(self, name) -> None:
        number = name if isinstance(name, int) else MODES.get(str(name).lower())
        if number is None:
            raise ValueError(f"unknown mode {name!r} (modes: {', '.join(MODES)})")
        self.v.command(CMD_DO_SET_MODE, float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(number),
                       what=f"mode {MODE_NAMES.get(number, number)}")  # fmt: skip


class TelemetryService:
    def __init__(self, vehicle: Vehicle):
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
        progress = v.mission.progress()
        if progress is not None and progress[1]:
            text += f" mission={progress[0]}/{progress[1]}"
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
