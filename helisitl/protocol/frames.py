"""The one receive path for MAVLink frames, and the one way to turn a message into a frame.

Every frame from the bus or from UDP goes through :class:`FrameDecoder`. A frame that is
not whole (bad magic, truncated, trailing bytes, unknown incompatibility flags), fails
its CRC, carries an id outside the dialect, or (when a signing key is set) is unsigned,
badly signed or replayed is dropped and counted by reason in :class:`LinkCounters`; the
decoder keeps no state between datagrams, so a bad frame cannot desynchronise the next.

Why not ``MAVLink.parse_buffer``: it is a byte-stream parser, so a corrupted length
field swallows the following intact frame, and it hands back a message for an unknown
id (a flipped id bit has no CRC seed, so its CRC is never checked). Datagrams give us
frame boundaries for free; we check them and call the generated ``decode`` once.

Signatures are checked here rather than by pymavlink because pymavlink records a
stream's timestamp before comparing the signature, so one forged frame with a far-future
timestamp would make every later genuine frame look like a replay.
"""

import dataclasses
import hashlib
import hmac
import math
import re
import struct
import threading
import time

from helisitl.protocol import dialect
from helisitl.protocol.constants import FLOAT32_MAX

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
HEADER_V1 = 6
HEADER_V2 = 10
CRC_LEN = 2
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01
# New signing streams may start at most this far (10 us units) behind our clock: 1 minute.
_NEW_STREAM_SLACK = 6_000_000
_SIGNING_EPOCH = 1420070400  # 2015-01-01, the MAVLink signing epoch


@dataclasses.dataclass
class LinkCounters:
    """Receive-side counters, in the shape of HELI_LINK_STATS."""

    frames_ok: int = 0
    bad_crc: int = 0
    bad_length: int = 0
    bad_signature: int = 0
    unknown_id: int = 0
    resends: int = 0
    late: int = 0

    @property
    def dropped(self) -> int:
        return self.bad_crc + self.bad_length + self.bad_signature + self.unknown_id

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    def __add__(self, other: "LinkCounters") -> "LinkCounters":
        pairs = zip(dataclasses.astuple(self), dataclasses.astuple(other), strict=True)
        return LinkCounters(*(a + b for a, b in pairs))

    def to_link_stats(self, time_usec: int):
        """A HELI_LINK_STATS message carrying these counters (uint32 fields wrap)."""
        mod = dialect.load()
        wrap = 0xFFFFFFFF
        return mod.MAVLink_heli_link_stats_message(
            time_usec,
            self.frames_ok & wrap,
            self.bad_crc & wrap,
            self.bad_length & wrap,
            self.bad_signature & wrap,
            self.unknown_id & wrap,
            self.resends & wrap,
            self.late & wrap,
        )


def frame_length(buf, offset: int = 0) -> int | None:
    """Length of the frame starting at ``offset`` as its header announces, or None if no header."""
    if len(buf) - offset < 2:
        return None
    magic, payload_len = buf[offset], buf[offset + 1]
    if magic == MAGIC_V2:
        if len(buf) - offset < 3:
            return None
        signed = buf[offset + 2] & IFLAG_SIGNED
        return HEADER_V2 + payload_len + CRC_LEN + (SIGNATURE_LEN if signed else 0)
    if magic == MAGIC_V1:
        return HEADER_V1 + payload_len + CRC_LEN
    return None


def split_frames(buf) -> list:
    """The frames of one bus sample, in order. A sample is one frame, or several back to back (a
    ``FrameBatcher``'s: the per-frame messages of ~20 ms of simulated time in one sample). Bytes
    that do not start a whole frame come last, as one piece, for the caller's checks to count."""
    n = frame_length(buf)
    if n is None or n >= len(buf):
        return [buf]
    out, offset, size = [], 0, len(buf)
    while offset < size:
        n = frame_length(buf, offset)
        if n is None or n <= 0 or offset + n > size:
            out.append(buf[offset:])
            break
        out.append(buf[offset : offset + n])
        offset += n
    return out


def message_id(frame) -> int:
    if frame[0] == MAGIC_V2:
        return frame[7] | (frame[8] << 8) | (frame[9] << 16)
    return frame[5]


_EXTRA_BYTES = [bytes((i,)) for i in range(256)]


def crc16(data, crc_extra: int) -> int:
    """MAVLink's CRC-16/MCRF4XX over header+payload, then the message's CRC seed (public: the hostile
    frames re-sign the frames they break with it)."""
    mod = dialect.load()
    if mod.mcrf4xx is not None:  # fastcrc's C implementation (pymavlink uses it too)
        return mod.mcrf4xx(_EXTRA_BYTES[crc_extra], mod.mcrf4xx(bytes(data), 0xFFFF))
    x = mod.x25crc(bytes(data))
    x.accumulate(_EXTRA_BYTES[crc_extra])
    return x.crc


def signing_timestamp_now() -> int:
    """The MAVLink signing clock: 10 us units since 2015-01-01."""
    return int((max(time.time(), _SIGNING_EPOCH) - _SIGNING_EPOCH) * 100_000)


class FrameDecoder:
    """Checks and decodes whole frames; counts what it drops. One per receiving thread."""

    def __init__(self, counters: LinkCounters | None = None, signing_key: bytes | None = None):
        self.counters = counters if counters is not None else LinkCounters()
        self._mod = dialect.load()
        self._known = self._mod.mavlink_map
        self._mav = dialect.new_mav(0, 0)  # decode only; no key: signatures are checked here
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError("a MAVLink signing key is 32 bytes")
        self._key = signing_key
        self._stream_timestamps: dict[tuple[int, int, int], int] = {}

    def decode(self, frame) -> object | None:
        """The message in ``frame``, which must be exactly one frame; None if dropped."""
        n = frame_length(frame)
        if n is None or n != len(frame) or not self._flags_ok(frame):
            self.counters.bad_length += 1
            return None
        return self._decode_checked(bytearray(frame))

    def decode_datagram(self, datagram) -> list:
        """Every message in a datagram of back-to-back frames; a bad length drops the rest."""
        messages = []
        offset = 0
        while offset < len(datagram):
            n = frame_length(datagram, offset)
            if n is None or offset + n > len(datagram):
                self.counters.bad_length += 1
                break
            frame = bytearray(datagram[offset : offset + n])
            offset += n
            if not self._flags_ok(frame):
                self.counters.bad_length += 1
                continue
            msg = self._decode_checked(frame)
            if msg is not None:
                messages.append(msg)
        return messages

    def validate(self, frame) -> int | None:
        """The message id if ``frame`` is exactly one good frame, else None (counted).

        The same checks as :meth:`decode` without building a message object, for
        consumers that only need the bytes (the recorder)."""
        c = self.counters
        n = frame_length(frame)
        if n is None or n != len(frame) or not self._flags_ok(frame):
            c.bad_length += 1
            return None
        msgid = message_id(frame)
        cls = self._known.get(msgid)
        if cls is None:
            c.unknown_id += 1
            return None
        signed = frame[0] == MAGIC_V2 and frame[2] & IFLAG_SIGNED
        end = len(frame) - (SIGNATURE_LEN if signed else 0)
        crc = crc16(frame[1 : end - 2], cls.crc_extra)
        if crc != frame[end - 2] | (frame[end - 1] << 8):
            c.bad_crc += 1
            return None
        if self._key is not None and not self._signature_ok(bytearray(frame)):
            c.bad_signature += 1
            return None
        c.frames_ok += 1
        return msgid

    @staticmethod
    def _flags_ok(frame) -> bool:
        # MAVLink 2: a receiver must drop frames with incompatibility flags it does not know.
        return frame[0] != MAGIC_V2 or (frame[2] & ~IFLAG_SIGNED) == 0

    def _decode_checked(self, frame: bytearray):
        c = self.counters
        if message_id(frame) not in self._known:
            c.unknown_id += 1
            return None
        try:
            msg = self._mav.decode(frame)
        except self._mod.MAVError as err:
            if "CRC" in str(err):
                c.bad_crc += 1
            else:
                c.bad_length += 1
            return None
        except Exception:  # noqa: BLE001 - a hostile frame must never take the process down
            c.bad_length += 1
            return None
        if self._key is not None and not self._signature_ok(frame):
            c.bad_signature += 1
            return None
        c.frames_ok += 1
        return msg

    def _signature_ok(self, frame: bytearray) -> bool:
        if frame[0] != MAGIC_V2 or not frame[2] & IFLAG_SIGNED:
            return False
        expected = hashlib.sha256(self._key + frame[:-6]).digest()[:6]
        if not hmac.compare_digest(expected, bytes(frame[-6:])):
            return False
        link_id = frame[-13]
        stamp_low, stamp_high = struct.unpack_from("<IH", frame, len(frame) - 12)
        stamp = stamp_low | (stamp_high << 32)
        stream = (link_id, frame[5], frame[6])  # link id, source system, source component
        last = self._stream_timestamps.get(stream)
        if last is None:
            if stamp + _NEW_STREAM_SLACK < signing_timestamp_now():
                return False
        elif stamp <= last:
            return False  # replayed or reordered
        self._stream_timestamps[stream] = stamp
        return True


_INT_RANGES = {f"{sign}int{bits}_t": ((-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if sign == "" else
                                      (0, (1 << bits) - 1))
               for sign in ("", "u") for bits in (8, 16, 32, 64)}  # fmt: skip
_INT_RANGES["char"] = (0, 255)


def _fit(value, ftype: str):
    """``value`` made packable as ``ftype``: a float beyond float32 becomes +-inf (what rounding to
    float32 gives, so it stays visibly out of range), an integer is clamped, a non-finite integer 0."""
    if ftype in ("float", "double"):
        v = float(value)
        return math.copysign(math.inf, v) if ftype == "float" and math.isfinite(v) and abs(v) > FLOAT32_MAX else v
    lo, hi = _INT_RANGES.get(ftype, (None, None))
    if lo is None or isinstance(value, bytes | str):
        return value
    v = float(value)
    if not math.isfinite(v):
        return 0
    return int(min(max(int(v), lo), hi))


def _same(a, b) -> bool:
    return a == b or (a != a and b != b)  # NaN stays NaN: not a change


def fit_fields(msg) -> list[str]:
    """In place: every field of ``msg`` made packable (see :func:`_fit`); the names changed."""
    changed = []
    for name, ftype, length in zip(msg.fieldnames, msg.fieldtypes, msg.array_lengths, strict=True):
        value = getattr(msg, name)
        if length and not isinstance(value, bytes | str):
            fitted = [_fit(v, ftype) for v in value]
            if not all(_same(a, b) for a, b in zip(fitted, value, strict=False)):
                changed.append(name)
                setattr(msg, name, fitted)
        elif not length:
            fitted = _fit(value, ftype)
            if not _same(fitted, value):
                changed.append(name)
                setattr(msg, name, fitted)
    return changed


def _wire_types(cls) -> list[str]:
    """The struct code of every value of ``cls``'s payload in wire order (arrays expanded)."""
    codes = []
    for count, code in re.findall(r"(\d*)([a-zA-Z?])", cls.unpacker.format.lstrip("<")):
        codes += [code] * (int(count) if count and code != "s" else 1)
    return codes


def _field_counts(cls) -> list[int]:
    """How many wire values each field of ``ordered_fieldnames`` spans."""
    return [int(count) if count and code != "s" else 1
            for count, code in re.findall(r"(\d*)([a-zA-Z?])", cls.unpacker.format.lstrip("<"))]  # fmt: skip


_CODE_TYPES = {"f": "float", "d": "double", "b": "int8_t", "B": "uint8_t", "h": "int16_t", "H": "uint16_t",
               "i": "int32_t", "I": "uint32_t", "q": "int64_t", "Q": "uint64_t"}  # fmt: skip


_MAGIC_BYTE = bytes((MAGIC_V2,))
_HEAD_AFTER_MAGIC = struct.Struct("<6B3s")  # length, incompat and compat flags, seq, sysid, compid, message id
_CRC = struct.Struct("<H")


class FastPacker:
    """Packs one message type of a :class:`FrameEncoder` from its payload values in wire order
    (``ordered_fieldnames``, arrays flattened): one ``struct`` call and a C CRC, no message object.
    The bytes are pymavlink's (MAVLink 2, trailing zeros trimmed); a value that does not fit is
    fitted and reported as :meth:`FrameEncoder.pack` does. For the per-frame messages of the
    lockstep loop; needs an encoder without signing (use ``pack`` for signed links)."""

    def __init__(self, encoder: "FrameEncoder", name: str):
        mod = dialect.load()
        self.cls = getattr(mod, f"MAVLink_{name.lower()}_message")
        self.name = name
        self._struct = struct.Struct(self.cls.unpacker.format)
        self.wire_codes = _wire_types(self.cls)  # the struct code of each value (ArrayPacker's wire types)
        self._types = [_CODE_TYPES.get(c, "char") for c in self.wire_codes]
        counts = zip(self.cls.ordered_fieldnames, _field_counts(self.cls), strict=True)
        self._names = [name for name, k in counts for _ in range(k)]  # the field of each wire value
        self._crc = mod.mcrf4xx
        self._extra = bytes((self.cls.crc_extra,))
        self._encoder = encoder
        self._fields = list(zip(self.cls.ordered_fieldnames, _field_counts(self.cls), strict=True))  # (name, values)
        msgid = self.cls.id
        self._id_bytes = bytes((msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16))
        if self._crc is None or encoder.mav.signing.sign_outgoing:
            raise ValueError("FastPacker needs fastcrc and an unsigned link")

    def pack_fields(self, fields) -> bytes:
        """:meth:`pack` from a mapping of field names to values (an encoder's keyword arguments: arrays as
        sequences; a field left out is 0, as pymavlink's extension fields default)."""
        values = []
        for name, count in self._fields:
            if count == 1:
                values.append(fields.get(name, 0))
            else:
                values.extend(fields.get(name, (0,) * count))
        return self.pack(values)

    def pack(self, values, seq: int | None = None) -> bytes:
        """The frame of ``values``, numbered ``seq`` when it was taken already (:meth:`next_seq`)."""
        try:
            payload = self._struct.pack(*values)
        except (OverflowError, struct.error):
            fitted = [_fit(v, t) for v, t in zip(values, self._types, strict=True)]
            payload = self._struct.pack(*fitted)
            changed = dict.fromkeys(self._names[i] for i, (a, b) in enumerate(zip(fitted, values, strict=True))
                                    if not _same(a, b))  # fmt: skip
            self._encoder._report(self.name, list(changed))
        body = payload.rstrip(b"\0") or payload[:1]
        mav = self._encoder.mav
        if seq is None:
            seq = self.next_seq()
        # the header after the magic byte (what the CRC covers), then the CRC: one struct call each
        covered = _HEAD_AFTER_MAGIC.pack(len(body), 0, 0, seq, mav.srcSystem, mav.srcComponent, self._id_bytes) + body
        return _MAGIC_BYTE + covered + _CRC.pack(self._crc(self._extra, self._crc(covered, 0xFFFF)))

    __call__ = pack  # Bus.packer hands the packer out as its pack function

    def next_seq(self, count: int = 1) -> int:
        """The sender's next sequence number, taken (the encoder's, shared by all its packers); with ``count``
        that many consecutive ones (mod 256), the first returned."""
        enc = self._encoder
        with enc._lock:
            mav = enc.mav
            seq = mav.seq
            mav.seq = (seq + count) & 0xFF
        return seq

    @property
    def source(self) -> tuple[int, int]:
        """(system, component) the frames are sent as."""
        mav = self._encoder.mav
        return mav.srcSystem, mav.srcComponent


class FastReader:
    """The payload values (wire order, arrays flattened) of a frame of one message type, checked
    like :meth:`FrameDecoder.decode` (length, flags, id, CRC) without building a message object;
    None (counted in ``counters``) for a frame that fails. For the hot receive of the lockstep loop."""

    def __init__(self, name: str, counters: "LinkCounters"):
        mod = dialect.load()
        cls = getattr(mod, f"MAVLink_{name.lower()}_message")
        self._struct = struct.Struct(cls.unpacker.format)
        self._size = self._struct.size
        self._id = cls.id
        self._crc = mod.mcrf4xx
        self._extra = bytes((cls.crc_extra,))
        self.counters = counters

    def read(self, frame) -> tuple | None:
        c = self.counters
        n = frame_length(frame)
        if n is None or n != len(frame) or frame[0] != MAGIC_V2 or frame[2] != 0:
            c.bad_length += 1  # (signed or MAVLink 1 frames take the general decoder)
            return None
        if message_id(frame) != self._id:
            c.unknown_id += 1
            return None
        end = n - CRC_LEN
        if self._crc(self._extra, self._crc(frame[1:end], 0xFFFF)) != frame[end] | (frame[end + 1] << 8):
            c.bad_crc += 1
            return None
        payload = frame[HEADER_V2:end]
        if len(payload) < self._size:
            payload = payload + bytes(self._size - len(payload))  # MAVLink 2 trimmed trailing zeros
        c.frames_ok += 1
        return self._struct.unpack_from(payload)


class FrameEncoder:
    """Packs messages as one system/component; thread-safe (the sequence number is shared).

    A field value that does not fit its wire type (a float beyond float32's range, an integer out
    of range) never raises: it is fitted (:func:`fit_fields`) and ``on_fitted(name, fields)`` is
    called once per message name and field set, so the sender can report it."""

    def __init__(self, sysid: int, compid: int, signing_key: bytes | None = None, link_id: int = 0, on_fitted=None):
        self.mav = dialect.new_mav(sysid, compid)
        self._lock = threading.Lock()
        self.on_fitted = on_fitted
        self._reported: set[tuple] = set()
        if signing_key is not None:
            if len(signing_key) != 32:
                raise ValueError("a MAVLink signing key is 32 bytes")
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = link_id
            self.mav.signing.timestamp = signing_timestamp_now()

    def pack(self, msg) -> bytes:
        with self._lock:
            self._advance_signing_clock()
            try:
                frame = msg.pack(self.mav)
            except (OverflowError, struct.error, TypeError, ValueError):
                frame = self._pack_fitted(msg)
            self.mav.seq = (self.mav.seq + 1) % 256
        return bytes(frame)

    def _pack_fitted(self, msg):
        changed = fit_fields(msg)
        frame = msg.pack(self.mav)  # a field that still does not pack is a programming error: raise
        self._report(msg.get_type(), changed)
        return frame

    def _report(self, name: str, changed: list[str]) -> None:
        key = (name, tuple(changed))
        if key not in self._reported:
            self._reported.add(key)
            if self.on_fitted is not None:
                self.on_fitted(name, changed)

    def packer(self, name: str) -> FastPacker:
        """A :class:`FastPacker` for message ``name`` sharing this encoder's ids and sequence."""
        return FastPacker(self, name)

    def repack_as_source(self, msg) -> bytes:
        """Re-encode a received message keeping its source ids and sequence (e.g. to sign it)."""
        with self._lock:
            mav = self.mav
            own = mav.srcSystem, mav.srcComponent, mav.seq
            mav.srcSystem, mav.srcComponent = msg.get_srcSystem(), msg.get_srcComponent()
            mav.seq = msg.get_seq()
            try:
                self._advance_signing_clock()
                return bytes(msg.pack(mav))
            finally:
                mav.srcSystem, mav.srcComponent, mav.seq = own

    def _advance_signing_clock(self):
        # pymavlink only adds 1 per signed frame; a slow link would fall behind the wall
        # clock until a restarted receiver takes it for an old stream. Keep it current.
        signing = self.mav.signing
        if signing.sign_outgoing:
            signing.timestamp = max(signing.timestamp, signing_timestamp_now())
