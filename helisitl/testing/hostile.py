"""Hostile MAVLink frames for tests and benches: seeded, fast, labelled.

Kinds (:data:`KINDS`). The first six are broken frames that the receive path must drop and count
(:class:`~helisitl.protocol.frames.LinkCounters`); the last one is well formed and must be refused
by what handles it, changing nothing:

    random       random bytes (half of them behind a plausible MAVLink 2 header)
    bitflip      a good frame with 1-3 bits flipped
    truncated    a good frame cut short (at least one byte kept)
    oversized    a good frame with junk after it, or a header with kilobytes of junk
    bad_flags    a good frame (CRC recomputed) with an incompatibility flag nobody knows
    unknown_id   a good frame (CRC recomputed) under a message id outside the dialect
    bad_content  a good frame of a message the stack handles with NaN, inf or huge values in the
                 fields that matter, out-of-range enums, ids or counts (:data:`CONTENT_MESSAGES`)

A ground station's traffic (:func:`requests`, kind ``request``) is well formed with valid contents:
what any client may send (disarm without the force code, arm, every mode, mission start, current
item, message requests and intervals, mission and parameter transfers, forged SYSTEM_TIME) from
random system ids and from 255. The vehicle must answer it by the protocol, and no such frame from a
stranger may end a flight.

Every frame claims a message name (the bus key's last chunk, so it reaches that message's
subscribers) and a source: a foreign system (ground stations, strangers) or the vehicle's own ids
(spoofed). On the bus a broken frame is published under the key of the ids it claims (the vehicle's
keys too: the hot receive path must count it); a well-formed one under a foreign key only (on an
unauthenticated bus a sample under the vehicle's own key *is* the vehicle). Over UDP, every frame is
one datagram.

100,000 frames take about a second (:class:`~helisitl.protocol.frames.FastPacker`: one struct call
and a C CRC per frame). Each broken frame is checked against the receive path's own decoder and
drawn again in the rare case it is still a good frame, so the labels are exact.
"""

from __future__ import annotations

import random

from helisitl.protocol import dialect
from helisitl.protocol.frames import CRC_LEN, HEADER_V2, MAGIC_V2, FrameDecoder, FrameEncoder, crc16

from .hostile_contents import (  # noqa: F401 - the frames' vocabulary, used through this module
    BAD_DOUBLES,
    BAD_FLOATS,
    BROKEN_KINDS,
    CONTENT_MESSAGES,
    FOREIGN_IDS,
    FOREIGN_KEYS,
    KINDS,
    LAYOUTS,
    VEHICLE_IDS,
    VEHICLE_SYSID,
    HostileFrame,
    packed_values,
)
from .hostile_requests import REQUEST_SOURCES, requests  # noqa: F401

DEFAULT_MIX = {"random": 0.12, "bitflip": 0.16, "truncated": 0.14, "oversized": 0.10, "bad_flags": 0.06,
               "unknown_id": 0.12, "bad_content": 0.30}  # fmt: skip
BROKEN_MIX = {k: v for k, v in DEFAULT_MIX.items() if k != "bad_content"}

_mod = dialect.load()


class Generator:
    """Makes hostile frames from one seed (``random.Random``): the same seed, the same frames."""

    def __init__(self, seed: int = 0, mix: dict[str, float] | None = None, names=None):
        self.rng = random.Random(seed)
        self.mix = dict(DEFAULT_MIX if mix is None else mix)
        unknown = set(self.mix) - set(KINDS)
        if unknown:
            raise ValueError(f"unknown kinds {sorted(unknown)} (known: {', '.join(KINDS)})")
        self._packers: dict[tuple, object] = {}
        self._encoders: dict[tuple, FrameEncoder] = {}
        self._check = FrameDecoder()
        self._unknown_ids = [i for i in range(1, 1 << 16) if i not in _mod.mavlink_map][:4000] + [(1 << 24) - 1]
        self._names = list(CONTENT_MESSAGES if names is None else names)
        if set(self._names) - set(CONTENT_MESSAGES):
            raise ValueError(f"no hostile contents for {sorted(set(self._names) - set(CONTENT_MESSAGES))}")
        self._pool: list | None = None

    def _pack(self, src, name: str, fields: dict) -> bytes:
        packer = self._packers.get((src, name))
        if packer is None:
            enc = self._encoders.get(src)
            if enc is None:
                enc = self._encoders[src] = FrameEncoder(*src)
            packer = self._packers[(src, name)] = enc.packer(name)
        return packer.pack(packed_values(LAYOUTS[name], fields))

    def _src(self) -> tuple[int, int]:
        return self.rng.choice(VEHICLE_IDS) if self.rng.random() < 0.5 else self.rng.choice(FOREIGN_IDS)

    def bad_content(self) -> HostileFrame:
        name = self.rng.choice(self._names)
        fields, what = CONTENT_MESSAGES[name](self.rng)
        src = self._src()
        key = src if src in FOREIGN_IDS else self.rng.choice(FOREIGN_KEYS)  # never under the vehicle's key
        return HostileFrame("bad_content", name, self._pack(src, name, fields), src, key, f"{name} {what}")

    def _good(self) -> tuple[str, tuple[int, int], bytes]:
        """A well-formed frame (zero contents) to break, from a pool made once."""
        if self._pool is None:
            self._pool = [(name, src, self._pack(src, name, {})) for name in self._names
                          for src in (*VEHICLE_IDS, *FOREIGN_IDS)]  # fmt: skip
        return self.rng.choice(self._pool)

    def broken(self, kind: str) -> HostileFrame:
        name, src, good = self._good()
        make = getattr(self, f"_{kind}")
        for _ in range(100):
            frame, what = make(good)
            # random bytes and flipped bits may (very rarely) make a good frame: draw again, so the
            # labels are exact; the other kinds are broken by construction
            if kind not in ("random", "bitflip") or self._check.validate(frame) is None:
                return HostileFrame(kind, name, frame, src, src, what)
        raise RuntimeError(f"could not break a {name} frame as {kind}")  # pragma: no cover

    def _random(self, good: bytes):
        rng = self.rng
        n = rng.randrange(1, 268)
        junk = rng.randbytes(n)
        if rng.random() < 0.5 and n > HEADER_V2 + CRC_LEN:
            junk = bytes((MAGIC_V2, n - HEADER_V2 - CRC_LEN, 0)) + junk[3:]  # a plausible header
            return junk, "random bytes behind a plausible header"
        return junk, "random bytes"

    def _bitflip(self, good: bytes):
        frame = bytearray(good)
        flips = self.rng.randrange(1, 4)
        for _ in range(flips):
            bit = self.rng.randrange(len(frame) * 8)
            frame[bit // 8] ^= 1 << (bit % 8)
        return bytes(frame), f"{flips} bits flipped"

    def _truncated(self, good: bytes):
        cut = self.rng.randrange(1, len(good))
        return good[:cut], f"cut to {cut} of {len(good)} bytes"

    def _oversized(self, good: bytes):
        if self.rng.random() < 0.03:
            n = self.rng.randrange(2_000, 60_000)
            return good[:HEADER_V2] + self.rng.randbytes(n), f"{n} bytes of junk behind a header"
        extra = self.rng.randrange(1, 64)
        return good + self.rng.randbytes(extra), f"{extra} bytes after the frame"

    def _recrc(self, frame: bytearray, crc_extra: int) -> bytes:
        crc = crc16(frame[1:-CRC_LEN], crc_extra)
        frame[-2], frame[-1] = crc & 0xFF, crc >> 8
        return bytes(frame)

    def _bad_flags(self, good: bytes):
        frame = bytearray(good)
        frame[2] = self.rng.randrange(1, 128) << 1  # never the signed bit alone: an unknown flag
        extra = _mod.mavlink_map[_msgid(frame)].crc_extra
        return self._recrc(frame, extra), f"incompat_flags={frame[2]:#x}"

    def _unknown_id(self, good: bytes):
        frame = bytearray(good)
        msgid = self.rng.choice(self._unknown_ids)
        frame[7:10] = bytes((msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16))
        return self._recrc(frame, self.rng.randrange(256)), f"message id {msgid}"

    def frame(self, kind: str | None = None) -> HostileFrame:
        if kind is None:
            kind = self.rng.choices(list(self.mix), weights=list(self.mix.values()))[0]
        return self.bad_content() if kind == "bad_content" else self.broken(kind)

    def frames(self, n: int) -> list[HostileFrame]:
        kinds = self.rng.choices(list(self.mix), weights=list(self.mix.values()), k=n)
        return [self.frame(kind) for kind in kinds]


def _msgid(frame) -> int:
    return frame[7] | (frame[8] << 8) | (frame[9] << 16)


def generate(n: int = 100_000, seed: int = 0, mix: dict[str, float] | None = None, names=None) -> list[HostileFrame]:
    """``n`` hostile frames from ``seed`` (the kinds in proportion ``mix``, default :data:`DEFAULT_MIX`),
    claiming to be any of ``names`` (default: every message of :data:`CONTENT_MESSAGES`)."""
    return Generator(seed, mix, names).frames(n)


def lockstep_frames(n: int, seed: int, name: str = "ODOMETRY") -> list[HostileFrame]:
    """``n`` broken frames of message ``name`` for a private lockstep line (``heli-lockstep/<run>/<s>/<c>/<name>``):
    only broken ones, since a well-formed sample on a sender's own line *is* that sender (its reader
    names the sender by the key, as on the run's keys)."""
    return generate(n, seed, BROKEN_MIX, names=(name,))


def tally(frames) -> dict[str, dict[str, int]]:
    """Per kind: frames, and how many of them claim the vehicle's ids (spoofed)."""
    out = {k: {"frames": 0, "spoofed": 0} for k in KINDS}
    for f in frames:
        out[f.kind]["frames"] += 1
        out[f.kind]["spoofed"] += f.spoofed
    return out


def expected_drops(frames, *, datagrams: bool = False):
    """The :class:`LinkCounters` the receive path must end with after ``frames``: each as one bus sample
    (``decode``; the recorder files a sample of whole frames frame by frame and any other sample as one
    bad frame, :func:`helisitl.logs.recorder.sample_frames`, which counts these frames alike) or one UDP
    datagram (``decode_datagram``: a datagram may hold back-to-back frames, so a good frame with junk
    after it passes and the junk is counted)."""
    check = FrameDecoder()
    for f in frames:
        if datagrams:
            check.decode_datagram(f.frame)
        else:
            check.validate(f.frame)
    return check.counters
