"""Stand-ins and set-ups the tests share, so that each is written once: a bus for the autopilot process's
handlers, a replayed ground-station transport, messages as the autopilot receives them, a log's frames
decoded, and a hover flying on real processes.

Not a test module (no ``test_`` prefix): pytest puts ``tests/`` on the import path, so tests import it as
``fakes``. The ``hover`` and ``pilot`` fixtures built on it are in conftest.py.
"""

from __future__ import annotations

import time

import numpy as np

from gcs.transport import BusTransport
from gcs.vehicle import TextAssembler, Vehicle
from helisitl.core.wire_state import state_to_odometry
from helisitl.logs.logread import read_messages
from helisitl.protocol import constants as c
from helisitl.protocol import dialect
from helisitl.protocol.frames import FrameDecoder, FrameEncoder, LinkCounters, split_frames

MAV = dialect.new_mav(c.GCS_SYSID, c.GCS_COMPID)
GCS = (c.GCS_SYSID, c.GCS_COMPID)


def received(encoded, src=GCS):
    """An encoded message as the autopilot receives it (decoded, with its source ids)."""
    return MAV.decode(bytearray(encoded.pack(dialect.new_mav(*src))))


def command(cmd, *params, src=GCS):
    """A COMMAND_LONG to the vehicle, its missing parameters 0, as received."""
    p = [float(v) for v in params] + [0.0] * (7 - len(params))
    return received(MAV.command_long_encode(1, 1, cmd, 0, *p), src)


def hover_fields(sc) -> np.ndarray:
    """The ODOMETRY values of the scenario's initial state."""
    fields = np.empty(13)
    state_to_odometry(sc.x0, fields)
    return fields


class _NoInput:
    """A subscription nothing arrives on (the tests call the process's handlers themselves)."""

    counters = LinkCounters()

    def drain(self, limit=0):
        return []

    def wait(self, timeout):
        return None

    def try_recv(self):
        return None

    try_recv_more = try_recv


class _Batch:
    pending = None  # a RowBatcher's flush: its frames come at a flush (or when its batch is full)

    def __init__(self, into: list):
        self._into = into

    def add(self, frame, t_us):
        self._into.append(frame)

    def send_now(self, data):
        self._into.extend(split_frames(data))

    def flush(self):
        if self.pending is not None:
            self.pending()

    def bound(self, seq):
        pass


class FakeBus:
    """What :class:`autopilot.process.Autopilot` uses of a bus: what it publishes is decoded into
    ``sent``; the key patterns it subscribes to are kept in ``patterns``."""

    def __init__(self, sysid=1, compid=c.AUTOPILOT_COMPID):
        self.sysid, self.compid = sysid, compid
        self._encoder = FrameEncoder(sysid, compid)
        self.mav = self._encoder.mav
        self.batched: set = set()
        self.sent: list = []
        self.logged: list = []
        self.patterns: list[str] = []
        self._decoder = FrameDecoder()

    def subscribe(self, pattern, **kw):
        self.patterns.append(pattern)
        return _NoInput()

    def subscribe_values(self, name, source="*/*", **kw):
        self.patterns.append(f"{source}/mav/{name}")
        return _NoInput()

    def packer(self, name, by_fields=False):
        packer = self._encoder.packer(name)
        return packer.pack_fields if by_fields else packer  # (a FastPacker packs when called, as Bus.packer's)

    def frame_publisher(self, name):
        return lambda frame: self.sent.append(self._decoder.decode(frame))

    def lockstep_publisher(self, name):  # the private line to the simulator: what the vehicle answers
        return self.frame_publisher(name)

    def batcher(self, name, span_us=0):  # the log's batched copies: kept apart from what is sent
        return _Batch(self.logged)

    def publish(self, msg):
        frame = self._encoder.pack(msg)
        self.sent.append(self._decoder.decode(frame))
        return frame

    def log(self, text, level=20, **kw):
        pass

    def take(self, kind=None) -> list:
        """The messages published (of ``kind``) since the last take, oldest first."""
        out = [m for m in self.sent if kind is None or m.get_type() == kind]
        self.sent = [m for m in self.sent if not (kind is None or m.get_type() == kind)]
        return out


class _Dropped:
    pending = None

    def add(self, frame, t_us):
        pass

    def send_now(self, data):
        pass

    def flush(self):
        if self.pending is not None:
            self.pending()  # (the packing of a RowBatcher's frames is the process's work)

    def bound(self, seq):
        pass


class DroppingBus(FakeBus):
    """The per-frame frames packed as on the real bus, then dropped: what is measured (the hot-path test, the
    autopilot's CPU bench) is the process's own work."""

    def frame_publisher(self, name):
        return lambda frame: None

    def batcher(self, name, span_us=0):
        return _Dropped()

    def publish(self, msg):
        return self._encoder.pack(msg)


class _InstantAnswers:
    """A simulator's answer subscription and lockstep line at once: the answer to the last state put, at once."""

    def __init__(self, controls):
        self.stamp, self.controls = 0, controls

    def put(self, frame):
        self.stamp = int.from_bytes(frame[10:18], "little")  # ODOMETRY's time_usec, the payload's first field

    def wait(self, timeout):
        return (self.stamp, 0, *self.controls, 0)

    try_recv = wait


class _NoFrames:
    def drain_raw(self):
        return []


class AnsweringSimBus(DroppingBus):
    """What :class:`simulator.process.Simulator` uses of a bus, its line answering each state at once with
    ``controls`` (16 normalised values), everything else packed and dropped."""

    line_used, run_id = "local", "bench"

    def __init__(self, controls):
        super().__init__(compid=c.SIM_COMPID)
        self.answers = _InstantAnswers(controls)

    def subscribe_frames(self, name, **kw):
        return _NoFrames()

    def key(self, name, sysid=None, compid=None):
        return f"{sysid}/{compid}/mav/{name}"

    def subscribe_values(self, name, **kw):
        return self.answers

    def lockstep_publisher(self, name):
        return self.answers.put


def hover_controls(sc) -> tuple:
    """The 16 normalised controls that hold ``sc``'s vehicle in a hover (thrust, no torques)."""
    return (sc.mass * (1.0 + sc.uncertainty) * sc.g / sc.actuators["thrust_fullscale"], *(0.0,) * 15)


def wait_until(predicate, timeout: float = 10.0) -> bool:
    """Poll ``predicate`` every 20 ms of wall time until true or ``timeout`` s; its last answer."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


def acks(bus: FakeBus) -> list:
    """(command, result) of every COMMAND_ACK published since the last take."""
    return [(m.command, m.result) for m in bus.take("COMMAND_ACK")]


def texts(bus: FakeBus) -> list[str]:
    """The whole STATUSTEXTs published since the last take (chunks joined)."""
    assembler = TextAssembler()
    return [t for m in bus.take("STATUSTEXT") if (t := assembler.add(m)) is not None]


class Replay:
    """A ground-station transport replaying the vehicle's frames: ``batches`` of messages, one per poll."""

    def __init__(self, batches):
        self.mav, self.batches = MAV, list(batches)

    def poll(self):
        return self.batches.pop(0) if self.batches else []

    def send(self, msg):
        pass

    def close(self):
        pass


def decoded_frames(path, topics):
    """(topic, log time, message) of every raw frame on ``topics`` of a log that passes the receive checks."""
    check = FrameDecoder()
    for topic, t, data in read_messages(path, topics=topics):
        msg = check.decode(data)
        if msg is not None:
            yield topic, t, msg


def start_hover_flight(sitl, bus, clock_s: float) -> Vehicle:
    """The hover on real processes, armed, in mode trajectory: heli-autopilot and the lockstep heli-sim started
    by ``sitl``; returns a Vehicle on ``bus`` once it has heard ``clock_s`` simulated seconds go by."""
    sitl.start("autopilot.process", "--scenario", "hover", "--scenario-trajectory")
    v = Vehicle(BusTransport(bus), wall_factor=6.0)
    v.wait_heartbeat(60)
    v.action.arm()
    v.action.set_mode("trajectory")
    # paced at 2x: the loop alone runs the hover at ~30x, so a short run would end before the module's tests
    # did, and timeouts in simulated time would become a fraction of a wall second under load
    sitl.start("simulator.process", "--scenario", "hover", "--duration", "3600", "--speed", "2")
    v.wait_until(lambda x: x.time() is not None and x.time() > clock_s, timeout_sim=30, what="clock")
    return v
