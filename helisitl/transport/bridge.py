"""A MAVLink UDP endpoint on the bus, for standard tools (MAVProxy, QGroundControl, scripts).

The endpoint is a mavutil connection string: ``udpin:127.0.0.1:14550`` waits for a tool
to send first and answers whoever sent last; ``udpout:127.0.0.1:14550`` sends to a tool
listening there (QGroundControl listens on 14550). Only UDP: datagrams keep frame
boundaries, which is what lets the receive path drop a bad frame without losing the next.

Both directions, in two threads of a process that has a :class:`~helisitl.transport.bus.Bus`:

- UDP -> bus: each datagram goes through the shared receive path
  (:class:`~helisitl.protocol.frames.FrameDecoder`); good frames are published under
  their own source ids (``heli/<run>/<sysid>/<compid>/mav/<NAME>``), tagged so this
  bridge does not echo them back.
- bus -> UDP: frames of the run (all by default, or those matching ``pattern``) are sent
  unchanged, or re-signed when signing is on.

Signing (MAVLink 2): with a key, frames from UDP that are unsigned, signed with another
key, or replayed are dropped and counted as ``bad_signature``; frames to UDP are signed
with the key, keeping their source ids and sequence numbers.
"""

import hashlib
import select
import threading
import uuid

from helisitl.protocol import dialect
from helisitl.protocol.frames import FrameDecoder, FrameEncoder, LinkCounters
from helisitl.transport.bus import Bus


def signing_key(secret: str | bytes) -> bytes:
    """A 32-byte key from 64 hex digits, 32 raw bytes, or a passphrase (SHA-256, as MAVProxy's
    ``signing setup`` does)."""
    if isinstance(secret, bytes):
        if len(secret) != 32:
            raise ValueError("a raw MAVLink signing key is 32 bytes")
        return secret
    text = secret.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    return hashlib.sha256(text.encode()).digest()


class UdpBridge:
    """Relays frames between ``bus`` and a UDP MAVLink endpoint until :meth:`close`."""

    def __init__(self, bus: Bus, url: str, *, key: bytes | None = None, link_id: int = 0, pattern: str = "*"):
        if not url.startswith(("udpin:", "udpout:", "udp:", "udpbcast:")):
            raise ValueError(f"the bridge speaks UDP only (udpin:HOST:PORT or udpout:HOST:PORT), not {url!r}")
        self.bus = bus
        self.url = url
        self.conn = dialect.mavlink_connection(url, source_system=bus.sysid, source_component=bus.compid)
        self.udp_counters = LinkCounters()  # what came in from UDP
        self.bus_counters = LinkCounters()  # what came from the bus to go out
        self.sent_to_udp = 0
        self.sent_to_bus = 0
        self._key = key
        self._udp_decoder = FrameDecoder(self.udp_counters, signing_key=key)
        self._bus_decoder = FrameDecoder(self.bus_counters)
        self._signer = FrameEncoder(bus.sysid, bus.compid, signing_key=key, link_id=link_id) if key else None
        self._tag = b"bridge:" + uuid.uuid4().hex.encode()
        self._frames = bus.subscribe_frames(pattern)
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._udp_to_bus, name="bridge-udp-in", daemon=True),
            threading.Thread(target=self._bus_to_udp, name="bridge-udp-out", daemon=True),
        ]
        for t in self._threads:
            t.start()

    @property
    def counters(self) -> LinkCounters:
        return self.udp_counters

    def _udp_to_bus(self):
        port = self.conn.port
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([port], [], [], 0.1)
            except (OSError, ValueError):  # socket closed under us
                return
            if not ready:
                continue
            try:
                datagram = self.conn.recv()
            except OSError:
                continue
            if not datagram:
                continue
            for msg in self._udp_decoder.decode_datagram(datagram):
                self.sent_to_bus += 1
                self.bus.publish_frame(
                    msg.get_type(),
                    bytes(msg.get_msgbuf()),
                    sysid=msg.get_srcSystem(),
                    compid=msg.get_srcComponent(),
                    attachment=self._tag,
                )

    def _bus_to_udp(self):
        while not self._stop.is_set():
            item = self._frames.recv(timeout=0.1)
            if item is None or item.attachment == self._tag:
                continue
            if self._signer is None:
                if self._bus_decoder.validate(item.frame) is None:
                    continue
                frame = item.frame
            else:
                msg = self._bus_decoder.decode(item.frame)
                if msg is None:
                    continue
                frame = self._signer.repack_as_source(msg)
            self.sent_to_udp += 1
            self.conn.write(frame)

    def close(self, timeout: float = 2.0) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout)
        self._frames.close()
        self.conn.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def start_bridge(
    bus: Bus, url: str, *, key: str | bytes | None = None, link_id: int = 0, pattern: str = "*"
) -> UdpBridge:
    """Open a UDP endpoint for ``bus`` (e.g. ``udpin:127.0.0.1:14550``) and relay until closed.

    ``key``: MAVLink 2 signing key (see :func:`signing_key`); ``pattern``: which bus
    frames go out (a message name or a key expression relative to the run)."""
    raw_key = None if key is None else signing_key(key)
    return UdpBridge(bus, url, key=raw_key, link_id=link_id, pattern=pattern)
