"""The Foxglove WebSocket server of the live view (foxglove-sdk): the imperative shell around the feed.

:class:`LiveServer` serves :class:`~.topics.Publication` lists on channels made on first use (JSON, the
schema each publication names), broadcasts the server time (``Capability.Time``: simulated time, never the
wall clock) and, when given them, relays

- a ``control`` (:class:`Control`): services (JSON request and response) and parameters
  (``Capability.Services``, ``Capability.Parameters``), each answered by the object that asks the vehicle;
- a ``playback`` (:class:`Playback`): the protocol's playback control (play, pause, seek, speed) for a log.

A message's JSON is made once for all clients (the SDK sends the same bytes to each subscriber). Each client
has a bounded backlog (the SDK's, :data:`BACKLOG_MESSAGES`): a client that stops reading loses
its oldest data messages and nobody else is held up; the SDK's own threads do the sending. The SDK has no
authentication, so a server beyond loopback is refused unless asked for (``insecure``), the bus's rule for
its listen endpoints.
"""

from __future__ import annotations

import ipaddress
import json
import logging
from typing import Protocol

from foxglove.websocket import Capability, PlaybackControlRequest, PlaybackState, ServerListener

import foxglove

from .topics import Publication

DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8765
BACKLOG_MESSAGES = 1024  # per client (the SDK's default): over a second of every channel at the display rate
SUBPROTOCOL = "foxglove.sdk.v1"  # the only one the SDK's server accepts (anything else: HTTP 400)

log = logging.getLogger(__name__)


class Control(Protocol):
    """What the viewer may ask of the vehicle: services and parameters (gcs.live.steering implements it)."""

    def services(self) -> list[tuple[str, dict, dict]]:
        """(name, request JSON Schema, response JSON Schema) of each service."""

    def call(self, name: str, request: dict) -> dict:
        """The response of service ``name``; raises ValueError for a request that cannot be sent."""

    def get_parameters(self, names: list[str]) -> dict[str, float]:
        """Values by name (every known parameter when ``names`` is empty)."""

    def set_parameters(self, values: dict[str, float]) -> dict[str, float]:
        """The values in force after asking the vehicle to set ``values``."""


class Playback(Protocol):
    def control(self, command: str, speed: float, seek_ns: int | None) -> tuple[str, int, float, bool]:
        """(status "playing"|"paused"|"ended", current time ns, speed, did seek) after a client's request."""


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` (default host 127.0.0.1) as (host, port); ValueError for anything else."""
    host, sep, port = str(text).rpartition(":")
    host = host.strip("[]") if sep else DEFAULT_HOST
    if not port.isdigit() or not 0 <= int(port) <= 65535 or not host:
        raise ValueError(f"a live address is [HOST:]PORT, e.g. 127.0.0.1:8765, not {text!r}")
    return host, int(port)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_exposure(host: str, insecure: bool) -> None:
    if not is_loopback(host) and not insecure:
        raise ValueError(f"the live view would listen on {host}, beyond loopback, and it has no authentication: "
                         "pass --live-insecure to allow it (anyone who reaches the port sees the run, and with "
                         "--live-control steers it)")  # fmt: skip


def _schema(name: str, schema: dict) -> foxglove.Schema:
    return foxglove.Schema(name=name, encoding="jsonschema", data=json.dumps(schema).encode())


class _Listener(ServerListener):
    def __init__(self, control: Control | None, playback: Playback | None):
        self.control, self.playback = control, playback

    def on_get_parameters(self, client, param_names, request_id=None):
        if self.control is None:
            return []
        values = self.control.get_parameters(list(param_names))
        return [foxglove.Parameter(k, value=float(v)) for k, v in values.items()]

    def on_set_parameters(self, client, parameters, request_id=None):
        if self.control is None:
            return []
        wanted = {}
        for p in parameters:
            value = p.get_value()
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                wanted[p.name] = float(value)
        return [foxglove.Parameter(k, value=float(v)) for k, v in self.control.set_parameters(wanted).items()]

    def on_playback_control_request(self, request: PlaybackControlRequest):
        if self.playback is None:
            return None
        command = "play" if request.playback_command.name == "Play" else "pause"
        status, now, speed, seeked = self.playback.control(command, request.playback_speed, request.seek_time)
        status = {"playing": "Playing", "paused": "Paused", "ended": "Ended"}[status]
        return PlaybackState(status=getattr(foxglove.websocket.PlaybackStatus, status), current_time=now,
                             playback_speed=speed, did_seek=seeked, request_id=request.request_id)  # fmt: skip


class LiveServer:
    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, *, name: str = "heli-sitl",
                 control: Control | None = None, playback: Playback | None = None,
                 playback_range: tuple[int, int] | None = None, backlog: int = BACKLOG_MESSAGES,
                 insecure: bool = False):  # fmt: skip
        check_exposure(host, insecure)
        self.context = foxglove.Context()  # its own: two servers in one process never share channels
        self.control = control
        capabilities = [Capability.Time]
        services = None
        if control is not None:
            capabilities += [Capability.Services, Capability.Parameters]
            services = [self._service(*s) for s in control.services()]
        self.server = foxglove.start_server(
            name=name, host=host, port=port, capabilities=capabilities,
            server_listener=_Listener(control, playback), supported_encodings=["json"], services=services,
            context=self.context, playback_time_range=playback_range if playback is not None else None,
            message_backlog_size=backlog,
        )  # fmt: skip
        self.port = self.server.port
        self.host = host
        self._channels: dict[str, foxglove.Channel] = {}
        self._time = -1
        self.published = 0

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _service(self, name: str, request: dict, response: dict) -> foxglove.Service:
        def handle(req) -> bytes:
            try:
                body = json.loads(bytes(req.payload) or b"{}")
                if not isinstance(body, dict):
                    raise ValueError("a request is a JSON object")
            except (ValueError, UnicodeDecodeError) as exc:
                raise ValueError(f"{name}: the request is not a JSON object ({exc})") from None
            return json.dumps(self.control.call(name, body)).encode()

        schema = foxglove.ServiceSchema(
            name=name,
            request=foxglove.MessageSchema(encoding="json", schema=_schema(f"{name}.Request", request)),
            response=foxglove.MessageSchema(encoding="json", schema=_schema(f"{name}.Response", response)),
        )
        return foxglove.Service(name=name, schema=schema, handler=handle)

    def publish(self, publications: list[Publication]) -> None:
        for p in publications:
            channel = self._channels.get(p.topic)
            if channel is None:
                channel = self._channels[p.topic] = foxglove.Channel(
                    p.topic, schema=_schema(p.schema_name, p.schema), message_encoding="json", context=self.context
                )
            channel.log(p.data, log_time=p.log_ns)
        self.published += len(publications)

    def broadcast_time(self, t_ns: int | None) -> None:
        """Tell the clients the simulated time, when it moved (and whenever a log seeks: ``force``)."""
        if t_ns is not None and t_ns != self._time:
            self._time = t_ns
            self.server.broadcast_time(t_ns)

    def broadcast_playback(self, status: str, t_ns: int, speed: float, seeked: bool = False) -> None:
        name = {"playing": "Playing", "paused": "Paused", "ended": "Ended"}[status]
        self.server.broadcast_playback_state(PlaybackState(
            status=getattr(foxglove.websocket.PlaybackStatus, name), current_time=t_ns, playback_speed=speed,
            did_seek=seeked, request_id=None))  # fmt: skip

    def publish_parameters(self, values: dict[str, float]) -> None:
        if values and self.control is not None:
            self.server.publish_parameter_values([foxglove.Parameter(k, value=float(v)) for k, v in values.items()])

    def clear(self) -> None:
        """A new session for the clients (a replay that jumped back): they drop what they hold."""
        self.server.clear_session()

    def close(self) -> None:
        self.server.stop()
        for channel in self._channels.values():
            channel.close()
