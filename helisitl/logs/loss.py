"""Loss accounting of a recording (nothing lost silently): what never reached the recorder.

Publishers drop rather than wait for a recorder that falls behind (:mod:`helisitl.transport.bus`), so
the recorder counts what it missed from the MAVLink sequence number of each source (``<sysid>/<compid>``
of the bus key; one encoder per process): a jump of the 8-bit number by n > 1 is n - 1 frames lost, and a
frame that arrives late (a number just behind the last) takes one back. The count is a lower bound (a gap
of a multiple of 256 frames reads as none). ``loss_events`` counts the gaps that stayed gaps: the jumps of
a number of which at least one frame never came (0 when nothing is lost); ``late_frames`` counts the frames
that came behind a newer one and filled a jump (the batches of :class:`SequenceGaps` make thousands a run,
none of them lost). Frames the bridge relays
from UDP are not counted (that link loses frames of its own). ``lost`` in the finished file's
``heli-sitl.recorder`` metadata sums the vehicles' sources: system :data:`VEHICLE_SYSID` and every system
whose simulator (component ``SIM_COMPID``) was heard, so each vehicle of a fleet in one world counts;
``lost.<s>/<c>`` gives each source (per system id: :meth:`SequenceGaps.lost_by_sysid`).

Exact for the lockstep: given the run's control period (metadata ``dt``, as the launcher passes it),
:class:`StepGaps` counts the simulator's ODOMETRY control frames missing between the first and the last
one recorded (a re-sent state counts once), per vehicle: each system id's frames by their own stamps (a
world's N vehicles share every stamp). The launcher fails a run whose recorder lost frames or steps.

Only good frames of a key's own sender are counted (:class:`~helisitl.logs.sink.McapSink` hands them
over): a burst of hostile frames claiming other ids must neither fake a loss nor hide one.
"""

from helisitl.protocol.constants import SIM_COMPID
from helisitl.protocol.frames import HEADER_V2, MAGIC_V1, MAGIC_V2

VEHICLE_SYSID = 1  # the vehicle's system id: its sources' loss is ``lost`` (module doc)
REORDER_WINDOW = 120  # a sender's frame this many numbers behind its newest may still come (SequenceGaps)


class SequenceGaps:
    """Frames missing from each source, from the 8-bit MAVLink sequence numbers (module doc).

    A sender's frames reach the recorder out of order: the per-frame messages come in ~20 ms
    batches per name (:class:`helisitl.transport.bus.FrameBatcher`), telemetry as it is sent. So a
    number skipped is only missing until it arrives; it is lost once the newest number is
    :data:`REORDER_WINDOW` past it, or when the recording ends without it."""

    def __init__(self, vehicle_sysid: int = VEHICLE_SYSID):
        self.vehicle_sysid = vehicle_sysid
        self._high: dict[tuple[int, int], int] = {}  # source -> its newest sequence number, unwrapped
        # source -> {number skipped, still in the window: the jump it was skipped in (numbered per source)}
        self._missing: dict[tuple[int, int], dict[int, int]] = {}
        self._jumps: dict[tuple[int, int], int] = {}  # source -> jumps so far
        self._lost_jump: dict[tuple[int, int], int] = {}  # source -> the newest jump that lost a frame
        self.lost: dict[tuple[int, int], int] = {}
        self.events = 0  # jumps that lost at least one frame
        self.late = 0  # frames that came behind a newer one and filled a jump

    def note(self, frame) -> None:
        if len(frame) < 7:
            return
        if frame[0] == MAGIC_V2:
            seq, source = frame[4], (frame[5], frame[6])
        elif frame[0] == MAGIC_V1:
            seq, source = frame[2], (frame[3], frame[4])
        else:
            return
        high = self._high.get(source)
        if high is None:
            self._high[source], self._missing[source] = seq, {}
            self._jumps[source] = self._lost_jump[source] = 0
            self.lost.setdefault(source, 0)
            return
        delta = ((seq - high + 128) & 0xFF) - 128  # -128 .. 127 from the newest
        missing = self._missing[source]
        if delta < 0:
            if missing.pop(high + delta, None) is not None:  # a late frame, no longer missing (else a repeat)
                self.late += 1
            return
        if delta == 0:
            return
        if delta > 1:
            jump = self._jumps[source] = self._jumps[source] + 1
            missing.update(dict.fromkeys(range(high + 1, high + delta), jump))
        high += delta
        self._high[source] = high
        if missing:
            floor = high - REORDER_WINDOW
            gone = [n for n in missing if n < floor]
            if gone:
                self._count_lost(source, [missing.pop(n) for n in gone])

    def _count_lost(self, source: tuple[int, int], jumps: list[int]) -> None:
        """Frames of ``source`` that never came, by the jump each was skipped in: they expire in the order of
        their numbers, so a jump already counted can only be the newest counted."""
        self.lost[source] += len(jumps)
        new = set(jumps) - {self._lost_jump[source]}
        self.events += len(new)
        self._lost_jump[source] = max(self._lost_jump[source], *jumps)

    def close(self) -> None:
        """The recording ends: what is still missing never came."""
        for source, missing in self._missing.items():
            if missing:
                self._count_lost(source, list(missing.values()))
                missing.clear()

    def vehicles(self) -> set[int]:
        """The vehicles' system ids: :attr:`vehicle_sysid` and every system whose simulator was heard."""
        return {self.vehicle_sysid} | {sysid for sysid, compid in self.lost if compid == SIM_COMPID}

    def lost_by_sysid(self) -> dict[int, int]:
        """Frames lost per vehicle (its sources summed)."""
        vehicles = self.vehicles()
        out = dict.fromkeys(sorted(vehicles), 0)
        for (sysid, _), n in self.lost.items():
            if sysid in vehicles:
                out[sysid] += n
        return out

    def into(self, stats) -> None:
        """Write the counts into ``stats`` (a :class:`~helisitl.logs.sink.RecorderStats`)."""
        stats.lost = sum(self.lost_by_sysid().values())
        stats.loss_events = self.events
        stats.late_frames = self.late
        stats.lost_by_source = {f"{s}/{c}": n for (s, c), n in sorted(self.lost.items()) if n}


class StepGaps:
    """The simulator's control frames missing, from the ODOMETRY stamps and the control period, per vehicle
    (the frame's system id). ``first``, ``last`` and ``seen`` are :data:`VEHICLE_SYSID`'s (the one a rejoined
    recording resumes); the other vehicles' are in ``others``."""

    def __init__(self, dt_us: int):
        self.dt_us = dt_us
        self.first = self.last = None
        self.seen = 0
        self.others: dict[int, list] = {}  # sysid -> [first, last, seen]

    @classmethod
    def from_metadata(cls, metadata: dict | None) -> "StepGaps | None":
        try:
            dt_us = round(float((metadata or {})["dt"]) * 1e6)
        except (KeyError, TypeError, ValueError):
            return None
        return cls(dt_us) if dt_us > 0 else None

    def resume(self, last_us: int) -> None:
        """Count from the step after ``last_us``, the newest an earlier recording of the run had: the steps
        between it and this recording's first are lost."""
        self.first, self.last, self.seen = last_us + self.dt_us, last_us, 0

    def note(self, frame) -> None:
        if len(frame) < HEADER_V2 + 1 or frame[0] != MAGIC_V2:
            return
        stamp = int.from_bytes(frame[HEADER_V2 : HEADER_V2 + min(8, frame[1])], "little")  # time_usec leads
        if frame[5] != VEHICLE_SYSID:
            self._note_other(frame[5], stamp)
        elif self.last is None:
            self.first = self.last = stamp
            self.seen = 1
        elif stamp > self.last:  # a re-sent state (same stamp) or a late one counts once
            self.last = stamp
            self.seen += 1

    def _note_other(self, sysid: int, stamp: int) -> None:
        counts = self.others.get(sysid)
        if counts is None:
            self.others[sysid] = [stamp, stamp, 1]
        elif stamp > counts[1]:
            counts[1] = stamp
            counts[2] += 1

    def _missing(self, first, last, seen) -> int:
        return 0 if last is None else max(0, (last - first) // self.dt_us + 1 - seen)

    def lost_by_sysid(self) -> dict[int, int]:
        """Control frames missing per vehicle heard."""
        out = {VEHICLE_SYSID: self._missing(self.first, self.last, self.seen)} if self.last is not None else {}
        out.update({sysid: self._missing(*counts) for sysid, counts in sorted(self.others.items())})
        return out

    @property
    def lost(self) -> int:
        return sum(self.lost_by_sysid().values())
