"""The lockstep protocol in one place: the private line it runs on (:class:`LockstepLine`) and its two
ends, the requester that sends a state and waits for the answer echoing its stamp (the simulator,
:class:`LockstepRequester`) and the answerer (the autopilot, :class:`LockstepAnswerer`).

The zenoh line (two processes on one host use a local socket instead, :mod:`helisitl.transport.local_line`,
unless ``--line zenoh``; the ends below run unchanged over either). Each of the two processes that use it
opens a zenoh session of its own for it, with zenoh's
low-latency transport: a put is written to the socket by the caller's thread, without the hand-off to
zenoh's transmit task of the normal transport (raw ping-pong on a 2-core machine: ~96 against ~141 us).
Between two such sessions a link is low-latency; with any other (the hub, the recorder, a ground station)
zenoh negotiates the normal one, so DROP and the rest of :mod:`helisitl.transport.bus` still hold there.
The low-latency transport has no congestion control: a peer with a low-latency session that stops
reading the line blocks its sender, which here is the lockstep peer waiting on that very reader. The two
line sessions link explicitly: each announces its listen endpoint in a liveliness token
(:func:`~helisitl.transport.keys.line_token_key`) and connects to those already announced, which zenoh
retries (a link found by gossip that fails once, as happens under load, is never retried).
``BusConfig(lockstep_lowlatency=False)`` (``--no-lockstep-lowlatency``) keeps the line on the main session.

The ends. Loss on the line is never silent and never fatal at once: the requester re-sends the same frame
(its sequence number too, so the log has each state once) first after :data:`RESEND_FIRST_S` (a lost
sample costs a few ms, not the whole re-send period), doubling up to the re-send period; an answer that
does not echo the stamp waited for is dropped as stale; ``max_silent`` re-send periods of silence end the
exchange (:class:`PeerSilent`); ``on_quiet`` hears of a silence once it lasts a re-send period and again when
the answer comes (a link down between two hosts: simulated time stands still meanwhile). With a deadline
(fault injection), a frame whose answer has not been seen in time is held instead (``held``), and its late
answer dropped as stale. The answerer answers each new
state once, a re-sent one with the same frame again (not logged twice), and counts older ones as stale:
time never steps back. The decisions are pure methods taking times and stamps; the line's I/O (the put,
the answer subscription) is injected, so they are tested without a bus (tests/test_lockstep_client.py).
Both ends sit on the per-frame path: they allocate nothing per frame.
"""

import threading
import time

import zenoh

from helisitl.transport.config import BusConfig, endpoint_parses, endpoint_protocol, free_tcp_port
from helisitl.transport.inbox import Waker
from helisitl.transport.keys import line_token_key

LINE_QUERY_S = 1.0  # how long a new lockstep line waits for the announcements of the others
LINE_ANNOUNCED_S = 10.0  # how long a line whose peer is known to be there waits for the peer's announcement
LINE_PEERS_MAX = 16  # announcements are anyone's: a bounded number of them is tried
RESEND_FIRST_S = 0.02  # first re-send of a state whose answer has not come (then doubling)
DEADLINE_SPIN_S = 0.002  # with a deadline: the last this many wall seconds before it are polled, not waited


def line_listen(endpoints, choose: bool = True) -> list[str]:
    """Listen endpoints of a lockstep line's session with their ports chosen now, so that they can be
    announced (:func:`line_token_key`): ``tcp/HOST:0`` and ``tcp/HOST:PORT`` -> ``tcp/HOST:<free port>``
    (``choose=False``: ``tcp/HOST:0``). Only TCP: another transport's address (a unix socket's path) is
    the main session's own; the line then links by connecting out."""
    out = []
    for e in endpoints:
        head, sep, port = e.rpartition(":")
        if endpoint_protocol(e) != "tcp" or not sep or not port.isdigit():
            continue
        host = head.partition("/")[2].strip("[]")
        try:
            out.append(f"{head}:{free_tcp_port(host)}" if choose else f"{head}:0")
        except OSError:
            out.append(f"{head}:0")
    return out


class LockstepLine:
    """One process's end of the lockstep line: its low-latency session, opened at first use (or once a
    peer's line is announced, :meth:`open_to_peer`), and its announcement on the main ``session``."""

    def __init__(self, session, config: BusConfig, run_id: str, sysid: int, compid: int):
        self._main, self._config = session, config
        self._run_id, self._sysid, self._compid = run_id, sysid, compid
        self._lock = threading.Lock()
        self.session = self.waker = None
        self._tokens: list = []

    def get(self):
        """(session, waker) of the line, opened now if it is not yet."""
        with self._lock:
            if self.session is None:
                self._open()
        return self.session, self.waker

    def peers(self) -> list[str]:
        """The listen endpoints other processes of this run announced for their lockstep lines."""
        found = []
        try:
            for reply in self._main.liveliness().get(line_token_key(self._run_id, "*", "*"), timeout=LINE_QUERY_S):
                if reply.ok is not None:
                    found.append(str(reply.ok.key_expr).rsplit("/", 1)[-1].replace("~", "/"))
        except zenoh.ZError:
            pass
        usable = [e for e in found if endpoint_protocol(e) in ("tcp", "tls", "quic", "unixsock-stream")]
        return [e for e in usable if endpoint_parses(e)][:LINE_PEERS_MAX]

    def open_to_peer(self, timeout: float = LINE_ANNOUNCED_S) -> bool:
        """Open the line once a peer's line is announced (a peer known to be there: heli-sim after the
        autopilot's HEARTBEAT), so that it connects explicitly: a line opened before the announcement has
        come finds none, and a link left to zenoh's gossip does not always form (it did not, 1 run in 6 of
        a test). False when none came within ``timeout`` (the line then opens on gossip alone)."""
        if self._config.mode != "peer":
            return True
        with self._lock:
            if self.session is not None:
                return True
        deadline = time.monotonic() + timeout
        while not (peers := self.peers()) and time.monotonic() < deadline:
            time.sleep(0.05)
        with self._lock:
            if self.session is None:
                self._open(peers)
        return bool(peers)

    def _open(self, peers: list[str] | None = None) -> None:
        """Open the line's session linked to the lines announced (``peers``, else those found now), then
        announce ours."""
        peer = self._config.mode == "peer"
        if peers is None:
            peers = self.peers() if peer else []
        chosen = line_listen(self._config.listen) if peer else []
        any_port = line_listen(self._config.listen, choose=False) if peer else []
        # then: a chosen port taken meanwhile (the OS chooses; gossip links it), and last an announced peer
        # that zenoh refuses after all (they are anyone's): gossip alone
        attempts = [(chosen, peers), (any_port, peers), (any_port, [])]
        for k, (listen, connect) in enumerate(attempts):
            try:
                conf = self._config.zenoh_config(lowlatency=True, line_listen=listen, line_peers=connect)
                session = zenoh.open(conf)
                break
            except zenoh.ZError:
                if k == len(attempts) - 1:
                    raise
        self.session, self.waker = session, Waker(session)
        for e in listen:
            if not e.endswith(":0"):
                key = line_token_key(self._run_id, self._sysid, self._compid, e)
                self._tokens.append(self._main.liveliness().declare_token(key))

    def close(self) -> None:
        """Close the line's session (before the main one, which holds the announcements)."""
        if self.session is not None:
            self.waker.close()
            try:
                self.session.close()
            except zenoh.ZError:  # it timed out: the link is down (another host), nothing more can go on it
                pass


class PeerSilent(RuntimeError):
    """The answering end stayed silent through every re-send."""


def _silent(stamp_us: int, silent_s: float) -> PeerSilent:
    return PeerSilent(f"no answer for t = {stamp_us / 1e6:.3f} s after {silent_s:.2f} s of re-sending")


class LockstepRequester:
    """The requesting end (the simulator): :meth:`send` a frame stamped ``stamp_us``, then
    :meth:`await_answer` the answer whose value ``stamp`` (an index into the answer's values) echoes it.

    ``put(frame)`` puts on the line; ``answers`` has ``wait(timeout) -> values | None`` and
    ``try_recv() -> values | None`` (a :class:`~helisitl.transport.subscriptions.ValueSubscription`);
    ``counters`` is a dict whose ``resends``, ``stale`` and ``held`` this end counts in;
    ``silent_error(stamp_us, silent_s)`` is the exception raised once the answerer is given up on;
    ``on_quiet(stamp_us, silent_s, back)``, if given, is told once a silence has lasted ``resend_s``
    (``back`` False) and once the answer came after it (``back`` True)."""

    def __init__(self, put, answers, counters: dict, *, stamp: int, resend_s: float = 0.5, max_silent: int = 10,
                 deadline_s: float | None = None, silent_error=_silent, on_quiet=None):  # fmt: skip
        self._put, self._wait, self._try_recv = put, answers.wait, answers.try_recv
        self.counters, self._stamp = counters, stamp
        self.resend_s, self.max_silent, self.deadline_s = resend_s, max_silent, deadline_s
        self._silent_error, self._on_quiet = silent_error, on_quiet
        self._frame = b""  # the last frame sent, for a re-send
        self._first_wait = self.first_wait()

    # -- decisions (pure) ---------------------------------------------------------------
    def first_wait(self) -> float:
        """How long the first wait for an answer lasts before the frame is re-sent."""
        return min(self.resend_s, RESEND_FIRST_S)

    def next_wait(self, wait: float) -> float:
        """The wait after a re-send that followed a wait of ``wait`` s: double, up to the re-send period."""
        return min(self.resend_s, 2 * wait)

    def gives_up(self, silent_s: float) -> bool:
        """Whether ``silent_s`` wall seconds without an answer end the exchange."""
        return silent_s >= self.max_silent * self.resend_s - 1e-9

    def says_quiet(self, silent_s: float, last_wait: float) -> bool:
        """Whether the silence, ``silent_s`` after a wait of ``last_wait``, has just reached the re-send period
        (said once per silence)."""
        period = self.resend_s - 1e-9
        return self._on_quiet is not None and silent_s >= period > silent_s - last_wait

    @staticmethod
    def blocking_wait(left_s: float) -> float:
        """Before a deadline ``left_s`` away: how long to block (a blocking wait ends only as precisely as a
        thread wakes, ~0.1 ms, about a round trip), 0.0 when the rest is to be polled."""
        return left_s - DEADLINE_SPIN_S if left_s > DEADLINE_SPIN_S else 0.0

    # -- the exchange -------------------------------------------------------------------
    def send(self, frame: bytes) -> None:
        self._frame = frame
        self._put(frame)

    def resend(self) -> None:
        """The last frame again (its sequence number too)."""
        self._put(self._frame)

    def await_answer(self, stamp_us: int, sent: float):
        """The values of the answer to the frame stamped ``stamp_us`` that went out at the wall-clock
        instant ``sent``; None when, with a deadline, the frame is held. Raises ``silent_error``."""
        if self.deadline_s is not None:
            return self._answer_by_deadline(stamp_us, sent + self.deadline_s)
        stamp, counters = self._stamp, self.counters
        silent = 0.0
        wait = self._first_wait
        while True:
            msg = self._wait(wait)
            if msg is None:
                # the silence as the wall clock measured it: a wait can end later than asked (a loaded
                # machine, a late wake-up), and the messages and the give-up go by the real silence
                before, silent = silent, time.monotonic() - sent
                if self.gives_up(silent):
                    raise self._silent_error(stamp_us, silent)
                if self.says_quiet(silent, silent - before):
                    self._on_quiet(stamp_us, silent, False)
                counters["resends"] += 1
                self._put(self._frame)
                wait = self.next_wait(wait)
                continue
            if msg[stamp] == stamp_us:
                if self._on_quiet is not None and silent >= self.resend_s - 1e-9:
                    self._on_quiet(stamp_us, time.monotonic() - sent, True)
                return msg
            counters["stale"] += 1  # an answer to an earlier, re-sent frame

    def _answer_by_deadline(self, stamp_us: int, until: float):
        stamp = self._stamp
        while (msg := self._next_before(until)) is not None:
            # seen in time, not merely there when we looked: a requester preempted by the answerer it woke
            # (one CPU, a loaded machine) finds the answer waiting, however late it was
            if msg[stamp] == stamp_us and time.monotonic() <= until:
                return msg
            self.counters["stale"] += 1  # the late answer to a frame that was held
        self.counters["held"] += 1
        return None

    def _next_before(self, until: float):
        """The next answer before the wall-clock instant ``until``, else None."""
        while True:
            left = until - time.monotonic()
            block = self.blocking_wait(left)
            msg = self._wait(block) if block > 0 else self._try_recv()
            if msg is not None or left <= 0:
                return msg


class LockstepAnswerer:
    """The answering end (the autopilot): :meth:`answer` each new frame once; a re-sent one gets the same
    frame again (:meth:`on_repeat`), an older one is counted in ``stale``.

    ``pack(values) -> frame`` packs an answer, ``put(frame)`` puts it on the line, ``log(frame, t_us)``
    hands it to whatever keeps a copy (a :class:`~helisitl.transport.batching.FrameBatcher`)."""

    def __init__(self, pack, put, log):
        self._pack, self._put, self._log = pack, put, log
        self.last_us = -1  # the stamp of the last answer sent
        self.stale = 0  # frames older than the newest one taken (reordered or duplicated samples)
        self._frame = b""  # the last answer sent, for a re-sent frame

    def answer(self, t_us: int, values) -> None:
        """Pack ``values`` (the answer to the frame stamped ``t_us``), put it on the line, log it."""
        self._frame = frame = self._pack(values)
        self._put(frame)
        self._log(frame, t_us)
        self.last_us = t_us

    def on_repeat(self, t_us: int, newest_us: int) -> bool:
        """A frame not newer than the newest one taken (``newest_us``; the caller steps only newer ones,
        checked inline on the per-frame path): a re-sent one (``t_us == newest_us``) gets the last
        answer again, unless that answered another stamp since (True: the caller answers it anew); an older
        one is counted as stale and not answered (time never steps back)."""
        if t_us != newest_us:
            self.stale += 1
            return False
        if self.last_us != t_us:
            return True
        self._put(self._frame)
        return False
