"""Fault injection for tests: lose, delay, reorder, duplicate and corrupt samples on the bus or
datagrams on a UDP link, and kill or pause the processes of a run. Seeded: the same spec gives the
same decisions for the same sequence of samples on each key.

A spec is a small text, ``"drop=0.05,delay_ms=5,seed=3"``:

    drop=P      a sample is not sent, with probability P
    dup=P       a sample is sent twice
    reorder=P   a sample is held back until the next sample of its key has gone (or ``hold_ms``)
    corrupt=P   one random bit of a sample is flipped (header, payload or CRC)
    delay_ms=D  every sample goes out after a uniform 0..D wall ms (order kept on each key)
    hold_ms=H   the longest a reordered sample waits for a successor (default 20)
    seed=N      the seed of every decision (default 0)
    names=A+B   only messages with these names (the last chunk of the bus key); default every one
    lines=L     only on the lockstep line (``lockstep``) or the run's ``mav/`` keys (``mav``); default both
    procs=A+B   only the buses of these processes (``Bus.name``: sim, autopilot, ...); default all

On the bus the processes take the spec from the environment (:data:`ENV`, read when a publisher is
declared): the transport, seeing it, installs this module's publisher hook (:func:`install`, named in
:mod:`helisitl.transport.hooks`, never imported by the transport), which wraps each publisher with
:func:`wrap_publisher`; so a test sets ``HELI_BUS_FAULTS`` for the processes it starts. Each process
prints what it did to stderr at exit (``heli faults [sim]: 1250 samples, 61 dropped, ...``). On UDP,
:class:`UdpFaultProxy` sits between a client and the bridge. :func:`kill`, :func:`pause` and :func:`resume`
act on a process of a run.
"""

from __future__ import annotations

import atexit
import dataclasses
import heapq
import itertools
import os
import random
import select
import signal
import socket
import sys
import threading
import time
from contextlib import contextmanager

ENV = "HELI_BUS_FAULTS"
DEFAULT_HOLD_MS = 20.0


class FaultSpecError(ValueError):
    pass


@dataclasses.dataclass(frozen=True)
class FaultSpec:
    drop: float = 0.0
    dup: float = 0.0
    reorder: float = 0.0
    corrupt: float = 0.0
    delay_ms: float = 0.0
    hold_ms: float = DEFAULT_HOLD_MS
    seed: int = 0
    names: frozenset[str] = frozenset()
    procs: frozenset[str] = frozenset()
    lines: frozenset[str] = frozenset()  # "lockstep" (the private lockstep line), "mav" (the run's keys); default both

    _PROBABILITIES = ("drop", "dup", "reorder", "corrupt")

    @classmethod
    def parse(cls, text: str) -> FaultSpec:
        """``"drop=0.05,delay_ms=5,seed=3"`` -> FaultSpec; FaultSpecError names a bad part."""
        kw: dict = {}
        for part in (text or "").replace(";", ",").split(","):
            part = part.strip()
            if not part:
                continue
            name, sep, value = (s.strip() for s in part.partition("="))
            if not sep:
                raise FaultSpecError(f"fault {part!r}: expected NAME=VALUE, e.g. drop=0.05")
            try:
                if name in ("names", "procs", "lines"):
                    kw[name] = frozenset(v for v in value.split("+") if v)
                elif name == "seed":
                    kw[name] = int(value)
                elif name in cls._PROBABILITIES or name in ("delay_ms", "hold_ms"):
                    kw[name] = float(value)
                else:
                    known = ", ".join((*cls._PROBABILITIES, "delay_ms", "hold_ms", "seed", "names", "procs", "lines"))
                    raise FaultSpecError(f"unknown fault {name!r} (known: {known})")
            except ValueError as exc:
                if isinstance(exc, FaultSpecError):
                    raise
                raise FaultSpecError(f"fault {name}={value!r}: not a number") from None
        spec = cls(**kw)
        if not spec.lines <= {"lockstep", "mav"}:
            raise FaultSpecError(f"fault lines={'+'.join(sorted(spec.lines))}: the lines are lockstep and mav")
        for name in cls._PROBABILITIES:
            if not 0.0 <= getattr(spec, name) <= 1.0:
                raise FaultSpecError(f"fault {name}={getattr(spec, name)}: a probability is between 0 and 1")
        if not (0.0 <= spec.delay_ms <= 60_000 and 0.0 <= spec.hold_ms <= 60_000):
            raise FaultSpecError("delay_ms and hold_ms are between 0 and 60000")
        return spec

    def text(self) -> str:
        """The spec back as text (what :meth:`parse` reads), for an environment variable or a report."""
        out = [f"{n}={getattr(self, n):g}" for n in (*self._PROBABILITIES, "delay_ms") if getattr(self, n)]
        if self.hold_ms != DEFAULT_HOLD_MS:
            out.append(f"hold_ms={self.hold_ms:g}")
        out.append(f"seed={self.seed}")
        out += [f"{n}={'+'.join(sorted(getattr(self, n)))}" for n in ("names", "procs", "lines") if getattr(self, n)]
        return ",".join(out)

    def applies(self, name: str, proc: str | None = None, line: str = "mav") -> bool:
        return ((not self.names or name in self.names) and (proc is None or not self.procs or proc in self.procs)
                and (not self.lines or line in self.lines))  # fmt: skip

    @property
    def active(self) -> bool:
        return any(getattr(self, n) for n in (*self._PROBABILITIES, "delay_ms"))


@dataclasses.dataclass
class FaultStats:
    samples: int = 0
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    corrupted: int = 0
    delayed: int = 0
    send_errors: int = 0  # deliveries that failed (a session or socket closed with samples pending)

    def text(self) -> str:
        return ", ".join(f"{v} {k}" for k, v in dataclasses.asdict(self).items())


class _Scheduler:
    """One thread that performs deliveries at their wall-clock due time (delays, held samples)."""

    def __init__(self):
        self._heap: list = []
        self._order = itertools.count()
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self.errors = 0

    def at(self, due: float, action) -> None:
        with self._cond:
            heapq.heappush(self._heap, (due, next(self._order), action))
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="fault-scheduler", daemon=True)
                self._thread.start()
            self._cond.notify()

    def pending(self) -> int:
        with self._cond:
            return len(self._heap)

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._heap or self._heap[0][0] > time.monotonic():
                    self._cond.wait(None if not self._heap else max(0.0, self._heap[0][0] - time.monotonic()))
                _, _, action = heapq.heappop(self._heap)
            try:
                action()
            except Exception:  # noqa: BLE001 - a closed session or socket: the sample is lost, counted
                self.errors += 1

    def flush(self, timeout: float = 1.0) -> None:
        """Wait (a little) until every scheduled delivery is done."""
        end = time.monotonic() + timeout
        while self.pending() and time.monotonic() < end:
            time.sleep(0.001)


class FaultLine:
    """The decisions for one stream of samples (one bus key, one UDP direction): seeded by the spec's
    seed and the stream's name, so each stream is reproducible whatever the others do."""

    def __init__(self, spec: FaultSpec, stream: str, stats: FaultStats, scheduler: _Scheduler):
        self.spec = spec
        self.rng = random.Random(f"{spec.seed}:{stream}")
        self.stats = stats
        self._scheduler = scheduler
        self._lock = threading.Lock()
        self._last_due = 0.0  # the latest due time given on this stream: delays keep the order
        self._held = None  # (send, payload) of a sample held back for reordering, and its token

    def send(self, deliver, payload: bytes) -> None:
        """Pass ``payload`` to ``deliver(payload)`` with the spec's faults (maybe never, twice, later)."""
        s, rng, st = self.spec, self.rng, self.stats
        with self._lock:
            st.samples += 1
            drop, dup, reorder, corrupt = rng.random(), rng.random(), rng.random(), rng.random()
            delay = rng.uniform(0.0, s.delay_ms) * 1e-3 if s.delay_ms else 0.0
            bit = rng.randrange(max(len(payload), 1) * 8)
            if drop < s.drop:
                st.dropped += 1
                return
            if corrupt < s.corrupt and payload:
                payload = bytearray(payload)
                payload[bit // 8] ^= 1 << (bit % 8)
                payload = bytes(payload)
                st.corrupted += 1
            copies = 2 if dup < s.dup else 1
            st.duplicated += copies - 1
            previous, self._held = self._held, None
            if reorder < s.reorder:
                st.reordered += 1
                token = object()
                self._held = (deliver, payload, copies, token)
                self._scheduler.at(time.monotonic() + s.hold_ms * 1e-3, lambda: self._release(token))
            else:
                self._emit(deliver, payload, copies, delay)
            if previous is not None:  # the held sample goes after this one
                self._emit(*previous[:3], delay)

    def _release(self, token) -> None:
        with self._lock:
            if self._held is not None and self._held[3] is token:
                held, self._held = self._held, None
                self._emit(*held[:3], 0.0)

    def _emit(self, deliver, payload, copies, delay) -> None:
        now = time.monotonic()
        if delay <= 0.0 and self._last_due <= now:
            for _ in range(copies):
                self._deliver(deliver, payload)
            return
        due = max(now + delay, self._last_due)
        self._last_due = due
        self.stats.delayed += 1
        for _ in range(copies):
            self._scheduler.at(due, lambda: self._deliver(deliver, payload))

    def _deliver(self, deliver, payload) -> None:
        try:
            deliver(payload)
        except Exception:  # noqa: BLE001 - the sample is lost (closed link), counted
            self.stats.send_errors += 1


class FaultyPublisher:
    """A zenoh publisher whose ``put`` goes through a :class:`FaultLine`; everything else is the
    publisher's own."""

    def __init__(self, publisher, line: FaultLine):
        self._pub = publisher
        self._line = line

    def put(self, payload, **kw) -> None:
        data = payload if isinstance(payload, bytes) else bytes(payload)
        self._line.send(lambda p: self._pub.put(p, **kw), data)

    def __getattr__(self, name):
        return getattr(self._pub, name)


class BusFaults:
    """The faults of one process's bus: one :class:`FaultLine` per key, shared stats."""

    def __init__(self, spec: FaultSpec):
        self.spec = spec
        self.stats = FaultStats()
        self.scheduler = _Scheduler()

    def wrap(self, publisher, key: str, proc: str | None = None):
        name = key.rsplit("/", 1)[-1]
        if "/log/" in key or not self.spec.applies(name, proc, _line(key)):
            return publisher
        return FaultyPublisher(publisher, FaultLine(self.spec, key.split("/", 2)[-1], self.stats, self.scheduler))


_from_env: tuple[str, BusFaults | None] | None = None
_env_lock = threading.Lock()


def bus_faults_from_env() -> BusFaults | None:
    """The process's :class:`BusFaults` from :data:`ENV` (None when unset or empty); one per process."""
    global _from_env
    text = os.environ.get(ENV, "")
    with _env_lock:
        if _from_env is None or _from_env[0] != text:
            faults = BusFaults(FaultSpec.parse(text)) if text.strip() else None
            _from_env = (text, faults)
            if faults is not None:
                atexit.register(_report_at_exit, faults)
        return _from_env[1]


_reported: list[str] = []


def _report_at_exit(faults: BusFaults) -> None:
    faults.scheduler.flush(0.5)
    if faults.stats.samples:
        proc = "+".join(_reported) or "?"
        print(f"heli faults [{proc}] ({faults.spec.text()}): {faults.stats.text()}", file=sys.stderr)


def _line(key: str) -> str:
    """``lockstep`` for the private lockstep line (``heli-lockstep/...``, keys.lockstep_key), else ``mav``."""
    return "lockstep" if key.split("/", 1)[0].endswith("-lockstep") else "mav"


def wrap_publisher(publisher, key: str, proc: str):
    """``publisher`` itself, or a :class:`FaultyPublisher` when :data:`ENV` names faults for ``proc``'s
    samples on ``key`` (the publisher hook :func:`install` gives the transport)."""
    faults = bus_faults_from_env()
    if faults is None or not faults.spec.applies(key.rsplit("/", 1)[-1], proc, _line(key)):
        return publisher
    if proc not in _reported:
        _reported.append(proc)
    return faults.wrap(publisher, key, proc)


def install():
    """The publisher hook of the fault injector (:mod:`helisitl.transport.hooks` calls this once per
    process when :data:`ENV` is set)."""
    return wrap_publisher


# -- UDP ------------------------------------------------------------------------------------------
def _udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)  # bursts of hostile traffic: room, not loss
    return s


class UdpFaultProxy:
    """A UDP relay between clients and a UDP endpoint (the bridge), with faults on the way.

    Clients send to :attr:`address`; each client gets its own socket towards ``target`` (so the bridge
    sees one address per client, as without the proxy) and the answers come back to it. ``up`` faults
    apply to client -> target datagrams, ``down`` to target -> client (None: none that way)."""

    def __init__(self, target: tuple[str, int], up: FaultSpec | None = None, down: FaultSpec | None = None,
                 listen: tuple[str, int] = ("127.0.0.1", 0)):  # fmt: skip
        self.target = target
        self.stats = {"up": FaultStats(), "down": FaultStats()}
        self._specs = {"up": up, "down": down}
        self._scheduler = _Scheduler()
        self.sock = _udp_socket()
        self.sock.bind(listen)
        self._peers: dict[tuple, socket.socket] = {}  # client address -> its socket towards the target
        self._lines: dict[tuple, FaultLine] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="udp-fault-proxy", daemon=True)
        self._thread.start()

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    @property
    def port(self) -> int:
        return self.address[1]

    def _line(self, direction: str, client: tuple):
        spec = self._specs[direction]
        if spec is None or not spec.active:
            return None
        key = (direction, client)
        line = self._lines.get(key)
        if line is None:
            stream = f"udp:{direction}:{client[0]}:{client[1]}"
            line = self._lines[key] = FaultLine(spec, stream, self.stats[direction], self._scheduler)
        return line

    def _pass(self, direction: str, client: tuple, deliver, datagram: bytes) -> None:
        line = self._line(direction, client)
        if line is None:
            self.stats[direction].samples += 1
            deliver(datagram)
        else:
            line.send(deliver, datagram)

    def _run(self) -> None:
        while not self._stop.is_set():
            socks = [self.sock, *self._peers.values()]
            try:
                ready, _, _ = select.select(socks, [], [], 0.1)
            except (OSError, ValueError):
                return
            for s in ready:
                try:
                    datagram, source = s.recvfrom(65535)
                except OSError:
                    continue
                if s is self.sock:
                    peer = self._peers.get(source)
                    if peer is None:
                        peer = self._peers[source] = _udp_socket()
                        peer.bind((self.address[0], 0))
                    self._pass("up", source, lambda d, p=peer: p.sendto(d, self.target), datagram)
                else:
                    client = next((c for c, p in self._peers.items() if p is s), None)
                    if client is not None:
                        self._pass("down", client, lambda d, c=client: self.sock.sendto(d, c), datagram)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._scheduler.flush(0.2)
        for s in (self.sock, *self._peers.values()):
            s.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# -- processes ------------------------------------------------------------------------------------
def _pid(proc) -> int:
    return proc if isinstance(proc, int) else proc.pid


def kill(proc, sig: int = signal.SIGKILL) -> None:
    """Send ``sig`` (default SIGKILL) to a process of a run (a Popen or a pid); gone already is fine."""
    try:
        os.kill(_pid(proc), sig)
    except ProcessLookupError:
        pass


def pause(proc) -> None:
    """SIGSTOP: the process stops where it is (its sockets stay open, it reads nothing)."""
    kill(proc, signal.SIGSTOP)


def resume(proc) -> None:
    kill(proc, signal.SIGCONT)


@contextmanager
def paused(proc, seconds: float | None = None):
    """Pause ``proc`` for the ``with`` block (and at least ``seconds`` wall seconds), then resume it,
    also when the block raises."""
    pause(proc)
    start = time.monotonic()
    try:
        yield
        if seconds is not None:
            time.sleep(max(0.0, seconds - (time.monotonic() - start)))
    finally:
        resume(proc)
