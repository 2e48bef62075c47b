"""MAVLink 2 signing of the bus's frames (off by default).

With a key (``BusConfig.signing_key``, one per run: ``heli-sitl run --bus-signing`` draws it and hands
it to its children in the environment, :data:`SIGNING_KEY_ENV`, never on a command line), every frame a
process publishes is MAVLink 2 signed (:class:`FrameSigner`) and decoded subscriptions refuse frames that
are unsigned, signed with another key or replayed (``bad_signature``). Raw frame subscriptions
(recorder, bridge) pass frames on unchecked; JSON log records are not signed. Cost: bench/bus_signing.py.
"""

import hashlib
import os
import struct
import threading

from helisitl.protocol import dialect
from helisitl.protocol.frames import CRC_LEN, HEADER_V2, IFLAG_SIGNED, MAGIC_V2, SIGNATURE_LEN, signing_timestamp_now

SIGNING_KEY_ENV = "HELI_BUS_SIGNING_KEY"  # the run's bus signing key (64 hex digits), for the launcher's children


def signing_key_from_env() -> bytes | None:
    """The run's bus signing key from :data:`SIGNING_KEY_ENV` (None when unset; ValueError when malformed)."""
    text = os.environ.get(SIGNING_KEY_ENV)
    if not text:
        return None
    key = bytes.fromhex(text.strip())
    if len(key) != 32:
        raise ValueError(f"{SIGNING_KEY_ENV} must be 64 hex digits (a 32-byte key)")
    return key


class FrameSigner:
    """Signs packed MAVLink 2 frames with a key (MAVLink 2 signing: the signed flag, the CRC anew,
    link id, a 48-bit timestamp that only grows, and the first 6 bytes of SHA-256(key + frame)).
    A frame already signed (relayed from a signed UDP link) is signed anew; MAVLink 1 is left as is.
    Thread-safe. ``link_id`` tells apart two processes that speak with the same ids."""

    def __init__(self, key: bytes, link_id: int | None = None):
        if len(key) != 32:
            raise ValueError("a MAVLink signing key is 32 bytes")
        mod = dialect.load()
        self._key = key
        self._link = bytes((os.getpid() & 0xFF if link_id is None else link_id,))
        self._extra = {msgid: bytes((cls.crc_extra,)) for msgid, cls in mod.mavlink_map.items()}
        self._crc = mod.mcrf4xx
        self._x25 = mod.x25crc
        self._stamp = 0
        self._lock = threading.Lock()

    def _crc16(self, data: bytes, extra: bytes) -> int:
        if self._crc is not None:
            return self._crc(extra, self._crc(data, 0xFFFF))
        x = self._x25(data)
        x.accumulate(extra)
        return x.crc

    def sign(self, frame: bytes) -> bytes:
        if len(frame) < HEADER_V2 + CRC_LEN or frame[0] != MAGIC_V2:
            return frame
        end = len(frame) - CRC_LEN - (SIGNATURE_LEN if frame[2] & IFLAG_SIGNED else 0)
        extra = self._extra.get(frame[7] | (frame[8] << 8) | (frame[9] << 16))
        if extra is None:
            return frame
        head = bytes((MAGIC_V2, frame[1], IFLAG_SIGNED)) + frame[3:end]
        crc = self._crc16(head[1:], extra)
        with self._lock:
            self._stamp = stamp = max(self._stamp + 1, signing_timestamp_now())
        body = head + struct.pack("<HB", crc, self._link[0]) + stamp.to_bytes(6, "little")
        return body + hashlib.sha256(self._key + body).digest()[:6]
