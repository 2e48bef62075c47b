"""``heli-gcs live --run-id ID [--live [HOST:]PORT] [--live-control]``: serve a running run to the Foxglove app.

One more reader of the run's bus, on the ground side: a lossy subscription to every key of the run (a viewer
that falls behind drops the oldest samples here, and the bus's DROP congestion control never lets this
process hold a publisher up), the samples turned into the log's channels and the 3-D scene by
:class:`~helisitl.transport.live.feed.LiveFeed`, served by :class:`~helisitl.transport.live.server.LiveServer`
with the simulator's clock as server time. Each step drains the inbox into the feed (events are published as
they come) and, at the display rate of the wall clock (``--live-rate``, 60 Hz by default), publishes the newest
message of each periodic channel and the server time: what the view costs is bounded by the wall clock, not by
the run's speed-up (see :mod:`helisitl.transport.live.feed` for the figures). With ``--live-control`` the
viewer's services and parameters go to the vehicle through :class:`~gcs.live.steering.Steering`. Stops on
SIGINT or SIGTERM.

A mission loaded before the view started crosses the bus no more, so the view downloads it once at start
(MISSION_REQUEST_LIST through the Vehicle API, in a thread of its own: the feed never waits for it); the
autopilot's answers reach the scene like any mission traffic, and the items downloaded become its waypoints.
A vehicle that does not answer leaves the scene without them (a warning on stderr), nothing else.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
import uuid

from helisitl.protocol.constants import FRAME_LOCAL_NED, GCS_COMPID, GCS_SYSID
from helisitl.transport.bus import Bus, config_from_args, run_key
from helisitl.transport.live.feed import DISPLAY_RATE_HZ, LiveFeed, parse_rate
from helisitl.transport.live.server import DEFAULT_HOST, DEFAULT_PORT, LiveServer, parse_address

INBOX_CAPACITY = 1 << 15  # samples held between two drains; lossy: the newest are kept
IDLE_S = 0.01
MISSION_TIMEOUT_S = 30.0  # simulated seconds for the first heartbeat and each answer of the download


def add_live_arguments(parser) -> None:
    parser.add_argument("--live", dest="live_address", default=f"{DEFAULT_HOST}:{DEFAULT_PORT}",
                        metavar="[HOST:]PORT", help="where the Foxglove WebSocket server listens "
                        f"(default {DEFAULT_HOST}:{DEFAULT_PORT}; port 0 picks a free one)")  # fmt: skip
    parser.add_argument("--live-control", action="store_true",
                        help="let the viewer arm, change mode, set boundaries, trajectories and gains")  # fmt: skip
    parser.add_argument("--live-insecure", action="store_true",
                        help="allow a host beyond loopback (the live view has no authentication)")  # fmt: skip
    parser.add_argument("--live-rate", type=_rate, default=DISPLAY_RATE_HZ, metavar="HZ",
                        help=f"messages per wall second of each periodic channel, the newest each time (default "
                        f"{DISPLAY_RATE_HZ:g}, at any speed-up; 'all' or 0: every message; events are never "
                        "decimated)")  # fmt: skip


def _rate(text: str) -> float | None:
    try:
        return parse_rate(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


class LiveView:
    """A run's bus served live; :meth:`run` until :meth:`stop`."""

    def __init__(self, bus, host: str, port: int, *, rate_hz: float | None = DISPLAY_RATE_HZ, control: bool = False,
                 insecure: bool = False, sysid: int = 1):  # fmt: skip
        self.bus = bus
        self.feed = LiveFeed(rate_hz, vehicle_sysid=sysid)
        self.steering = None
        if control:
            from gcs import Vehicle
            from gcs.live.steering import Steering
            from gcs.transport import BusTransport

            self.steering = Steering(Vehicle(BusTransport(bus, sysid, extra=("PARAM_VALUE",)), sysid))
        self._subscription = bus.subscribe_frames(run_key(bus.run_id), absolute=True, capacity=INBOX_CAPACITY,
                                                  lossy=True)  # fmt: skip
        self.server = LiveServer(host, port, control=self.steering, insecure=insecure,
                                 name=f"heli-sitl {bus.run_id}")  # fmt: skip
        self._stop = threading.Event()

    def stop(self) -> None:
        self._stop.set()

    def fetch_mission(self, sysid: int = 1, timeout_sim: float = MISSION_TIMEOUT_S) -> bool:
        """Download the vehicle's mission once (see the module's docstring); whether it answered."""
        from gcs import Vehicle
        from gcs.transport import BusTransport

        try:
            with Vehicle(BusTransport(self.bus, sysid), sysid) as v:
                v.wait_heartbeat(timeout_sim)
                items = v.mission.download(timeout_sim=timeout_sim)
        except Exception as exc:  # noqa: BLE001 - TimedOut, Refused, a bus closing: the view goes on without them
            print(f"heli-gcs live: no mission from the vehicle ({exc}); waypoints appear when one is sent",
                  file=sys.stderr, flush=True)  # fmt: skip
            return False
        self.feed.scene.set_waypoints([(it.x, it.y, it.z) for it in items if it.frame == FRAME_LOCAL_NED])
        return True

    def step(self) -> int:
        """Serve what has arrived; the samples taken."""
        samples = self._subscription.drain_raw(4096)
        feed, publish = self.feed, self.server.publish
        for key, payload in samples:
            publish(feed.sample(key, payload))
        now = time.monotonic_ns()
        if feed.due(now):  # the periodic channels and the time, at the display rate of the wall clock
            publish(feed.flush(now))
            self.server.broadcast_time(feed.clock_ns)
        return len(samples)

    def run(self) -> None:
        try:
            while not self._stop.is_set():
                if not self.step():
                    if self.steering is not None:
                        self.steering.idle()
                    time.sleep(IDLE_S)
        finally:
            self.close()

    def close(self) -> None:
        self._subscription.close()
        self.server.close()


def serve(a) -> int:
    """The ``heli-gcs live`` command (its arguments: :func:`add_live_arguments` and the bus's)."""
    try:
        host, port = parse_address(a.live_address)
        config = config_from_args(a)
    except ValueError as exc:
        print(f"heli-gcs live: {exc}", file=sys.stderr)
        return 2
    with Bus(a.run_id, GCS_SYSID, GCS_COMPID, f"live-{uuid.uuid4().hex[:6]}", config) as bus:
        try:
            view = LiveView(bus, host, port, rate_hz=a.live_rate, control=a.live_control,
                            insecure=a.live_insecure, sysid=a.sysid)  # fmt: skip
        except (ValueError, RuntimeError) as exc:  # exposure refused, the port taken
            print(f"heli-gcs live: {exc}", file=sys.stderr)
            return 2
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: view.stop())
        threading.Thread(target=view.fetch_mission, args=(a.sysid,), daemon=True, name="mission").start()
        steer = " (steering on: --live-control)" if a.live_control else ""
        print(f"live view of run {a.run_id}: {view.server.url}{steer}  (Foxglove: Open connection -> "
              f"Foxglove WebSocket -> {view.server.url})", flush=True)  # fmt: skip
        view.run()
    return 0


def build_parser():
    from helisitl.transport.bus import add_bus_arguments

    ap = argparse.ArgumentParser(prog="heli-gcs live", description="serve a running run to the Foxglove app "
                                 "(Foxglove WebSocket protocol), as one more reader of its bus")  # fmt: skip
    add_bus_arguments(ap, run_id_required=True)
    ap.add_argument("--sysid", type=int, default=1, help="the vehicle's system id")
    add_live_arguments(ap)
    return ap


def main(argv=None) -> int:
    return serve(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
