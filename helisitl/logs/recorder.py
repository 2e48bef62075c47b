"""The live recorder: everything that crosses a run's bus, into one MCAP file or a split log's parts.

A :class:`Recorder` drains the run's bus keys (one subscription to ``heli/<run>/**``) into a
:class:`~helisitl.logs.sink.McapSink` (channels and log times: :mod:`helisitl.logs.sink`, the file's
layout: :mod:`helisitl.logs.channels`) and counts on the way what it missed
(:mod:`helisitl.logs.loss`). ``heli-log record`` runs :func:`record` in its own process; a process that
has a Bus can record in a thread (:func:`start_recorder`). The file is finished on stop, on SIGINT or
SIGTERM, or when a watched peer (the launcher) leaves; it is flushed at least once per wall second, so a
SIGKILL loses at most about a second, and :func:`~helisitl.logs.logcopy.recover` rewrites such a file
with a valid index and footer.

Split (``split``, :mod:`helisitl.logs.parts`): numbered parts. A recorder started again on its run's split log
(killed, then ``heli-log record --run-id ID --split ...`` again) writes new parts after the ones there and
counts the control frames between the last step they hold and the first it hears: a ``heli-sitl.rejoin``
metadata record and the summary's ``lost_steps``. A file that refuses a write (a full or failing disk) ends
the recording: ``stats.write_failed`` says where and why, ``heli-log record`` exits with
:data:`~helisitl.protocol.constants.EXIT_LOG_WRITE`, and the parts before it are complete.

Cost (bench/bench_recorder.py replays a run's frames through :class:`McapSink`; bench/recorder_live.py samples
the live recorder's threads from /proc): raw frames go in at the full rate with little per-frame work (check,
read the stamp, one record written by the thin path of :mod:`helisitl.logs.mcapwriter`: mcap's own
``Writer.add_message`` was the largest single cost, ~1/3 of the main thread). The JSON twins for viewers cost
most of the rest (unpack, format, a second record; ODOMETRY's NaN covariance takes the slow JSON path), so
they are decimated per channel (:mod:`helisitl.logs.channels`); ``heli-log json`` rewrites a log with the JSON
at any rate from its raw channels. ``heli-log metrics`` reads only the raw channels. Live in the lockstep paper
run (250 Hz control frames, ~5.5 frames and ~0.7 bus samples per control frame) on a loaded 2-core machine:
~170 us of the main thread's CPU per control frame (~255 us with mcap's add_message) and ~25-50 us of
zenoh's threads delivering the samples.

Backlog: the subscription is zenoh's FIFO of :data:`INBOX_CAPACITY` samples; a recorder that falls behind holds
its backlog there (``stats.backlog_max``: the deepest, in samples; ``stats.rss_peak_mb``), at most that many
samples (~8 frames, ~1.2 KB, each: up to ~80 MB). A full FIFO stops zenoh reading the link, the
publishers' DROP then waits :data:`~helisitl.transport.config.DROP_WAIT_US` for room and drops: the loss is
counted by the sequence numbers (``lost``), never silent.

Why the ``mcap`` package and not foxglove-sdk (measured here on 2 cores; see
bench/bench_bus.py, section 4). Writing the two records of one frame (raw + JSON) costs
9-13 us of CPU with mcap and 2.5-4 us with foxglove-sdk. But the whole recorder, receiving from zenoh,
checking, converting to JSON (the precomputed layouts of :mod:`helisitl.protocol.jsonform`)
and writing, costs ~55 us of CPU per frame at 15k frames/s, and keeps up with 5 frames
per step at 3000 steps/s using ~50-70% of one core with mcap; foxglove-sdk would save
8-15% of a core of that. For it we would add a 19 MB dependency with a global
context and its own compression threads (competing with the simulator for the two
cores), lose true schemaless channels (it writes an empty schema record instead of
schema id 0) and the choice of ``publish_time``. mcap is already a dependency and pure
Python: it wins (and its per-message path is now thinner still: :mod:`.mcapwriter`). Message indexes are kept
(~16 bytes per message) because C++ readers such as PlotJuggler's need them to read in time order.

The names that lived here before the split stay importable from here (re-exported below).
"""

import logging
import resource
import signal
import threading
import time
from pathlib import Path

from helisitl.transport.bus import Bus, BusConfig, FrameSubscription, run_key
from helisitl.transport.memory import Trimmer

# re-exported: the names callers import from here (the split modules hold them)
from .channels import (  # noqa: F401
    CHUNK_SIZE,
    COMPRESSION,
    DEFAULT_JSON_RATES,
    FOXGLOVE_LOG_SCHEMA,
    JSON_RATE_HZ,
    LOG_DIR,
    PER_STEP_MESSAGES,
    RAW_ENCODING,
    RECORDER_METADATA,
    RUN_METADATA,
    WRITER_INDEXES,
    default_log_path,
    json_periods,
)
from .channels import new_writer as _new_writer  # noqa: F401
from .logcopy import RecoverResult, recover, rewrite_json  # noqa: F401
from .logread import LogReader, count_messages, read_messages  # noqa: F401
from .logread import read_messages as read_log  # noqa: F401 - the old name users import from here
from .loss import REORDER_WINDOW, VEHICLE_SYSID, SequenceGaps, StepGaps  # noqa: F401
from .parts import REJOIN_METADATA, Split, last_state_us
from .run_metadata import collect_run_metadata  # noqa: F401
from .sink import (  # noqa: F401
    CLOCK_COMPID,
    FLUSH_INTERVAL_S,
    MAX_CLOCK_STEP_NS,
    STAMP_AHEAD_NS,
    STAMP_BEHIND_NS,
    LogWriteFailed,
    McapSink,
    RecorderStats,
    sample_frames,
)

LINGER_S, LINGER_MAX_S = 0.2, 2.0
INBOX_CAPACITY = 1 << 16  # ~4 s of the lockstep mix at 3000 steps/s: room while a chunk compresses
DRAIN_LIMIT = 4096  # samples taken at once: a drain that gets fewer found the queue empty

log = logging.getLogger(__name__)


class Recorder:
    """Records one run from a :class:`Bus` until :meth:`stop` (thread-safe) is called."""

    def __init__(
        self,
        bus: Bus,
        path: str | Path | None = None,
        metadata: dict[str, str] | None = None,
        *,
        stop_when_gone: str | None = None,
        json_rate_hz: float | None = None,
        json_rates: dict[str, float] | None = None,
        vehicle_sysid: int = VEHICLE_SYSID,
        split: Split | None = None,
    ):
        self.bus = bus
        self.gaps = SequenceGaps(vehicle_sysid)
        self.steps = StepGaps.from_metadata(metadata)
        self.path = Path(path) if path is not None else default_log_path(bus.run_id)
        self._subscription: FrameSubscription = bus.subscribe_frames(
            run_key(bus.run_id), absolute=True, capacity=INBOX_CAPACITY
        )
        self._sink = McapSink(self.path, metadata, json_rate_hz=json_rate_hz, json_rates=json_rates, split=split)
        self._sink.on_sender_frame = self._note_frame  # the sink splits and validates once, for both
        self._rejoined_after = None  # restarted mid-run: the newest control step the earlier parts hold (us)
        if self._sink.writer.resumed and self.steps is not None:
            self._rejoined_after = last_state_us(self.path, f"/raw/{vehicle_sysid}/{CLOCK_COMPID}/ODOMETRY")
            if self._rejoined_after is not None:
                self.steps.resume(self._rejoined_after)
        self._stop = threading.Event()
        self._watch = bus.watch_peers(name=stop_when_gone) if stop_when_gone else None
        self._trimmer = Trimmer()  # what a backlog took goes back to the system (helisitl.transport.memory)
        self._backlog = 0  # samples taken since the queue was last found empty

    @property
    def stats(self) -> RecorderStats:
        return self._sink.stats

    def stop(self) -> None:
        self._stop.set()

    def _drain(self) -> int:
        write = self._sink.write
        wall_ns = time.time_ns()
        samples = self._subscription.drain_raw(DRAIN_LIMIT, relayed=True)
        for key, payload, relayed in samples:
            write(key, payload, wall_ns, not relayed)
        n = len(samples)
        self._backlog += n
        if n < DRAIN_LIMIT:  # the queue ran empty: the backlog, if any, is drained
            if self._backlog > self._sink.stats.backlog_max:
                self._sink.stats.backlog_max = self._backlog
            self._backlog = 0
        return n

    def _note_frame(self, frame: bytes, source) -> None:
        """A good frame of its key's own sender: its sequence number (and the simulator's state stamps)
        tell of loss; a frame claiming another sender's ids would fake or hide one (a burst of hostile
        frames once read as "lost at least 241056 frames")."""
        self.gaps.note(frame)
        if self.steps is not None and source.is_clock and source.name == "ODOMETRY":
            self.steps.note(frame)
            if self._rejoined_after is not None and self.steps.seen == 1:
                self._note_rejoin()

    def _note_rejoin(self) -> None:
        """The gap of a restarted recording, in control frames, once its first one is heard."""
        after, first, dt = self._rejoined_after, self.steps.last, self.steps.dt_us
        missing = max(0, (first - after) // dt - 1)
        self._sink.writer.add_metadata(REJOIN_METADATA, {"after_us": str(after), "first_us": str(first),
                                                         "missing_steps": str(missing)})  # fmt: skip
        log.warning("joined the run again: %d control frames missing (%.3f .. %.3f s)", missing, after * 1e-6,
                    first * 1e-6)  # fmt: skip
        self._rejoined_after = None

    def _watched_peer_gone(self) -> bool:
        event = self._watch.recv(0) if self._watch is not None else None
        return event is not None and not event.alive

    def _linger(self) -> None:
        # Asked to stop right as a run ends: frames may still be on their way. Keep
        # draining until the bus has been quiet for LINGER_S (at most LINGER_MAX_S).
        now = time.monotonic()
        quiet_until, give_up = now + LINGER_S, now + LINGER_MAX_S
        while now < give_up:
            if self._drain():
                quiet_until = time.monotonic() + LINGER_S
            elif now >= quiet_until:
                return
            else:
                time.sleep(0.005)
            now = time.monotonic()

    def run(self) -> RecorderStats:
        """Record until stopped; always finishes the file."""
        cpu0, process0, wall0 = time.thread_time(), time.process_time(), time.monotonic()
        try:
            while not self._stop.is_set():
                if self._drain() == 0:
                    if self._watched_peer_gone():
                        break
                    self._trimmer.maybe()  # idle, so the inbox is empty: at most every 30 s
                    time.sleep(0.005)  # idle: let samples batch up rather than wake per sample
                self._sink.maybe_flush()
            self._linger()
        except LogWriteFailed as exc:  # a full or failing disk: the recording ends here, said once
            log.error("%s", exc)
        finally:
            self._subscription.close()
            self._sink.stats.cpu_s = time.thread_time() - cpu0
            self._sink.stats.process_cpu_s = time.process_time() - process0
            self._sink.stats.wall_s = time.monotonic() - wall0
            stats = self._sink.stats
            stats.rss_peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
            log.info("recorded %d frames; backlog at most %d samples, peak RSS %.1f MB", stats.frames,
                     stats.backlog_max, stats.rss_peak_mb)  # fmt: skip
            self.gaps.close()
            self.gaps.into(stats)
            stats.lost_steps = self.steps.lost if self.steps is not None else 0
            if (stats.lost or stats.lost_steps) and not stats.write_failed:  # after a failed write: not loss
                log.error("lost at least %d frames of the vehicle (%s), %d control steps", stats.lost,
                          stats.lost_by_source, stats.lost_steps)  # fmt: skip
            stats = self._sink.finish()
        return stats


class RecorderThread:
    """A :class:`Recorder` running in a background thread of a process that has a Bus."""

    def __init__(self, recorder: Recorder):
        self.recorder = recorder
        self._result: RecorderStats | None = None
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    def _run(self):
        self._result = self.recorder.run()

    def stop(self, timeout: float = 10.0) -> RecorderStats | None:
        self.recorder.stop()
        self._thread.join(timeout)
        return self._result


def start_recorder(bus: Bus, path: str | Path | None = None, metadata: dict[str, str] | None = None) -> RecorderThread:
    """Record ``bus``'s run in a thread; ``.stop()`` finishes the file and returns the stats."""
    return RecorderThread(Recorder(bus, path, metadata))


def record(
    run_id: str,
    path: str | Path | None = None,
    *,
    config: BusConfig | None = None,
    metadata: dict[str, str] | None = None,
    stop_when_gone: str | None = None,
    name: str = "recorder",
    sysid: int = 0,
    compid: int = 0,
    json_rate_hz: float | None = None,
    json_rates: dict[str, float] | None = None,
    split: Split | None = None,
) -> RecorderStats:
    """Record a run in this process until SIGINT/SIGTERM (or the watched peer leaves); ``split``: as a set of
    parts (:mod:`.parts`).

    The recorder's liveliness token appears only once it is subscribed, so a launcher
    that waits for the peer ``recorder`` loses no frame.
    """
    with Bus(run_id, sysid, compid, name, config, liveliness=False) as bus:
        recorder = Recorder(
            bus,
            path,
            metadata,
            stop_when_gone=stop_when_gone,
            json_rate_hz=json_rate_hz,
            json_rates=json_rates,
            split=split,
        )
        previous = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                previous[sig] = signal.signal(sig, lambda *_: recorder.stop())
        try:
            bus.announce()
            return recorder.run()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)


__all__ = [
    "LogReader",
    "McapSink",
    "Recorder",
    "RecorderStats",
    "RecorderThread",
    "RecoverResult",
    "collect_run_metadata",
    "count_messages",
    "default_log_path",
    "read_log",
    "read_messages",
    "record",
    "recover",
    "rewrite_json",
    "start_recorder",
]
