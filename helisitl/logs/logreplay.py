"""``heli-log replay LOG --live [HOST:]PORT``: a finished log served to the Foxglove app, with playback control.

For a log too big to open in a browser: the server sends what a viewer looks at, at the pace it asks for.
It serves the log's JSON channels (the ``/mav/`` twins and the ``/log/`` lines, as recorded) and the 3-D
scene made anew from them (:class:`~helisitl.transport.live.scene.Scene`, the same as live), on the live
view's server (:class:`~helisitl.transport.live.server.LiveServer`) with ``Capability.PlaybackControl`` over
the log's time range: play, pause, seek and speed. Server time is the log time (simulated time).

:class:`Player` is the clock (sans-IO: it is told the wall time); :func:`replay` the shell: it reads the log
from the playback position (a seek reopens the reader there) and publishes each message when the player's
time reaches it.
"""

from __future__ import annotations

import json
import signal
import threading
import time
from pathlib import Path

from helisitl.transport.live.scene import SCENE_INPUTS, Scene
from helisitl.transport.live.server import LiveServer, parse_address
from helisitl.transport.live.topics import FOXGLOVE_LOG_SCHEMA, Publication

from .channels import JSON_PREFIX, LOG_PREFIX
from .logread import read_messages

TICK_S = 0.02  # wall seconds between two publications of what came due
TIME_EVERY_S = 0.05


class Player:
    """Playback time over ``[start, end]`` ns: paused at ``start`` until played; ``now(wall)`` advances it at
    ``speed`` while playing and stops at ``end`` (status "ended")."""

    def __init__(self, start: int, end: int, wall: float):
        self.start, self.end = start, max(start, end)
        self.speed = 1.0
        self.status = "paused"
        self._t, self._wall = start, wall
        self.seeks = 0  # how many times the position was moved (the shell reopens its reader)

    def now(self, wall: float) -> int:
        if self.status == "playing":
            self._t = min(self.end, self._t + int((wall - self._wall) * self.speed * 1e9))
            if self._t >= self.end:
                self.status = "ended"
        self._wall = wall
        return self._t

    def control(self, command: str, speed: float, seek_ns: int | None, wall: float) -> tuple[str, int, float, bool]:
        self.now(wall)
        if speed and speed > 0:
            self.speed = float(speed)
        seeked = seek_ns is not None
        if seeked:
            self._t = min(self.end, max(self.start, int(seek_ns)))
            self.seeks += 1
            if self.status == "ended" and self._t < self.end:
                self.status = "paused"
        if command == "play" and self._t < self.end:
            self.status = "playing"
        elif command == "pause" and self.status != "ended":
            self.status = "paused"
        return self.status, self._t, self.speed, seeked


class _Playback:
    """The server's :class:`~helisitl.transport.live.server.Playback`: the player behind a lock."""

    def __init__(self, player: Player):
        self.player, self.lock = player, threading.Lock()

    def control(self, command, speed, seek_ns):
        with self.lock:
            return self.player.control(command, speed, seek_ns, time.monotonic())


def log_range(path) -> tuple[int, int]:
    """(first, last) log time of the JSON channels, ns."""
    first = last = None
    for _topic, t, _data in read_messages(path, topics=(JSON_PREFIX, LOG_PREFIX)):
        first = t if first is None else first
        last = t
    if first is None:
        raise ValueError(f"{path}: no JSON channel to replay")
    return first, last


def publications(path, start_ns: int, scene: Scene):
    """The log's JSON messages from ``start_ns`` on, as publications, with the scene they move."""
    schemas: dict[str, dict] = {}
    for topic, t, data in read_messages(path, topics=(JSON_PREFIX, LOG_PREFIX)):
        if t < start_ns or not isinstance(data, dict):
            continue
        if topic.startswith(LOG_PREFIX):
            yield Publication(topic, "foxglove.Log", FOXGLOVE_LOG_SCHEMA, json.dumps(data), t)
            continue
        parts = topic[len(JSON_PREFIX) :].split("/")  # <s>/<c>/<NAME>
        name = parts[-1]
        schema = schemas.get(name)
        if schema is None:
            from helisitl.protocol.jsonform import layout_by_name

            schema = schemas[name] = layout_by_name(name).json_schema()
        yield Publication(topic, f"mavlink.{name}", schema, json.dumps(data), t)
        if name in SCENE_INPUTS and len(parts) == 3 and parts[0].isdigit() and parts[1].isdigit():
            yield from scene.note(name, (int(parts[0]), int(parts[1])), data, t)


def replay(path, address: str, *, insecure: bool = False, stop: threading.Event | None = None,
           ready=None) -> int:  # fmt: skip
    """Serve ``path`` at ``address`` ([HOST:]PORT) until ``stop`` is set (or SIGINT/SIGTERM)."""
    path = Path(path)
    host, port = parse_address(address)
    start, end = log_range(path)
    player = Player(start, end, time.monotonic())
    playback = _Playback(player)
    server = LiveServer(host, port, name=f"heli-sitl replay {path.name}", playback=playback,
                        playback_range=(start, end), insecure=insecure)  # fmt: skip
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    if ready is not None:
        ready(server)
    try:
        _serve(path, server, playback, stop)
    finally:
        server.close()
    return 0


def _serve(path, server: LiveServer, playback: _Playback, stop: threading.Event) -> None:
    player = playback.player
    seeks, stream, pending, last_time, told_end = -1, None, None, 0.0, False
    while not stop.is_set():
        with playback.lock:
            now = player.now(time.monotonic())
            moved, status = player.seeks != seeks, player.status
            seeks = player.seeks
        if moved or stream is None:  # (re)open the reader at the playback position
            stream, pending = publications(path, now, Scene()), None
            server.broadcast_time(now)
        due = []
        while True:
            if pending is None:
                pending = next(stream, None)
                if pending is None:
                    break
            if pending.log_ns > now:
                break
            due.append(pending)
            pending = None
        if due:
            server.publish(due)
        if time.monotonic() - last_time >= TIME_EVERY_S or moved:
            server.broadcast_time(now)
            last_time = time.monotonic()
        if (status == "ended") != told_end:  # the end told once (a seek back plays again)
            told_end = status == "ended"
            if told_end:
                server.broadcast_playback("ended", now, player.speed)
        time.sleep(TICK_S)


def replay_main(args) -> int:
    if args.live is None:
        print("heli-log replay: --live [HOST:]PORT is the only replay (the Foxglove WebSocket protocol)")
        return 2
    try:
        print(
            f"replaying {args.log} at ws://{args.live if ':' in args.live else '127.0.0.1:' + args.live} "
            "(Foxglove: Open connection -> Foxglove WebSocket -> that URL); paused until played",
            flush=True,
        )
        return replay(args.log, args.live, insecure=args.live_insecure)
    except ValueError as exc:
        print(f"heli-log replay: {exc}")
        return 2


__all__ = ["Player", "log_range", "publications", "replay", "replay_main"]
