"""The local lockstep line: the lockstep frames over a Unix ``SOCK_SEQPACKET`` connection when the simulator
and the autopilot share a host, instead of zenoh (whose floor is its runtime's thread hand-offs, ~120 us a
round trip, against ~15 us for the socket: bench/lockstep_line.py).

Why this channel: a ``SOCK_SEQPACKET`` socket keeps message boundaries like a datagram socket and costs the
same round trip, but it is connected: the listener learns who connected (``SO_PEERCRED``), refuses the others,
and a peer's death reads as end-of-file at once (a datagram peer that dies is only silent). A pipe is a few
microseconds faster but has no boundaries, no peer identity and no listener to find.

Authority: the socket lies in a directory only this user can enter (mode 0700, made by ``mkdtemp`` under
``$XDG_RUNTIME_DIR`` or the temporary directory), the listener admits only a process of its own user id and
only one at a time (:func:`admission`); a refused connection is closed and counted (``refused``). The frames'
MAVLink source is checked as the zenoh line's key is (:class:`LocalValues`), and their signatures when
signing is on. Whoever else has this user id can reach the socket, as they could reach the process itself.

No blocking: sends never wait (a full socket buffer drops the frame, counted in ``send_dropped``; the lockstep
re-sends), receives wait at most their timeout, so a stopped peer (SIGSTOP) is only silent, as on zenoh, and
the requester's re-sends and ``max_silent`` bound it. A peer that dies closes the connection: the requester
gets :class:`LineClosed` at once, the answerer goes back to accepting.

Discovery stays on zenoh: the listener's path is announced in a liveliness token
(:func:`~helisitl.transport.keys.local_line_key`) with the host's identity (:func:`host_identity`); a
requester on another host (or another container, network or mount namespace) does not match it and takes the
zenoh line. Everything here is the I/O; the decisions of the lockstep stay in
:mod:`helisitl.transport.lockstep`.

Where the line's two processes run: :func:`pin_main_thread` moves a lockstep process's main thread to the
pair's CPU once its sessions are open, when the launcher put its other threads apart
(:mod:`helisitl.run.placement`; here, without zenoh, so that the guard can apply the placement before any
thread starts).
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
import select
import socket
import struct
import tempfile
from pathlib import Path

log = logging.getLogger(__name__)
FRAME_MAX = 512  # a MAVLink 2 frame is at most 280 bytes
LISTEN_BACKLOG = 8
_CRED = struct.Struct("3i")  # struct ucred: pid, uid, gid
_SEND_FLAGS = socket.MSG_DONTWAIT | getattr(socket, "MSG_NOSIGNAL", 0)


def _timeval(seconds: float) -> bytes:
    """A struct timeval of at least 1 us (0 would mean: wait for ever)."""
    us = max(1, int(seconds * 1e6))
    return struct.pack("ll", us // 1_000_000, us % 1_000_000)


class LineClosed(ConnectionError):
    """The peer closed the local line (it exited or died)."""


def host_identity() -> str:
    """What two processes that can share a Unix socket have in common: the machine, its boot, and the
    mount and network namespaces (a container or ``ip netns exec`` is another host for the line)."""
    parts = []
    for path in ("/etc/machine-id", "/proc/sys/kernel/random/boot_id"):
        try:
            parts.append(Path(path).read_text().strip())
        except OSError:
            parts.append("")
    for ns in ("mnt", "net"):
        try:
            parts.append(os.readlink(f"/proc/self/ns/{ns}"))
        except OSError:
            parts.append("")
    parts.append(socket.gethostname())
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


STALE_LINE = re.compile(r"heli-line-[A-Za-z0-9]*-p(\d+)-")  # a line directory's name: its owner's pid


def line_directory(tag: str) -> str:
    """A new directory only this user can enter, for one line's socket (short: a socket path is <= 107 bytes),
    named with this process's pid; the directories of this user's processes that are gone (a killed autopilot
    leaves its own behind) are removed first (:func:`sweep_stale_lines`)."""
    base = os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    if not os.path.isdir(base) or len(base) > 60:
        base = tempfile.gettempdir()
    sweep_stale_lines(base)
    safe = "".join(c for c in tag if c.isalnum())[:16]
    path = tempfile.mkdtemp(prefix=f"heli-line-{safe}-p{os.getpid()}-", dir=base)  # mkdtemp: 0700, owned by us
    os.chmod(path, 0o700)
    return path


def sweep_stale_lines(base: str) -> int:
    """Remove the line directories under ``base`` that this user's processes left when they died: their pid no
    longer runs and no socket in them is bound (``/proc/net/unix``: a process of another pid namespace sharing
    this directory still holds its line). Another user's, a live one and an older name without a pid are left;
    without ``/proc/net/unix`` nothing is removed. How many went."""
    removed, uid = 0, os.getuid()
    try:
        entries = list(os.scandir(base))
        with open("/proc/net/unix") as table:
            bound = {cols[-1] for cols in map(str.split, table) if len(cols) >= 8}
    except OSError:
        return 0
    for entry in entries:
        owner = STALE_LINE.match(entry.name)
        try:
            if owner is None or not entry.is_dir(follow_symlinks=False) or entry.stat().st_uid != uid:
                continue
            os.kill(int(owner.group(1)), 0)
            continue  # its process runs (or one of that pid does): not ours to judge
        except ProcessLookupError:
            pass  # gone: the directory is stale
        except OSError:  # PermissionError: a pid of another user's process, so it runs
            continue
        try:
            names = os.listdir(entry.path)
            if any(os.path.join(entry.path, name) in bound for name in names):
                continue  # bound by a process this pid namespace does not see
            for name in names:
                os.unlink(os.path.join(entry.path, name))
            os.rmdir(entry.path)
            removed += 1
        except OSError:
            pass  # another process's sweep took it first, or it is not empty of ours
    return removed


def admission(peer_uid: int, own_uid: int, busy: bool) -> str | None:
    """Why a connecting process is refused, or None to admit it: another user's, or a second one while the
    line already has its peer."""
    if peer_uid != own_uid:
        return f"a process of user {peer_uid}, not {own_uid}"
    if busy:
        return "the line already has its peer"
    return None


def peer_credentials(sock: socket.socket) -> tuple[int, int, int]:
    """(pid, uid, gid) of the process at the other end of a connected Unix socket."""
    return _CRED.unpack(sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _CRED.size))


class LocalConnection:
    """One end of a connected line: :meth:`send` never blocks, :meth:`recv` waits at most its timeout."""

    def __init__(self, sock: socket.socket, peer_pid: int = 0):
        self.sock, self.peer_pid = sock, peer_pid
        self.closed = False
        self.send_dropped = 0  # frames the socket's buffer had no room for (a stopped peer): the lockstep re-sends
        self._send, self._recv, self._setsockopt = sock.send, sock.recv, sock.setsockopt
        self._timeout = None
        poller = select.poll()
        poller.register(sock, select.POLLIN | select.POLLERR | select.POLLHUP)
        self._ready = poller.poll

    def send(self, frame) -> bool:
        """Send one frame now; False if it could not go (buffer full: counted; peer gone: closed)."""
        try:
            self._send(frame, _SEND_FLAGS)
            return True
        except BlockingIOError:
            self.send_dropped += 1
        except OSError:
            self.closed = True  # EPIPE / ECONNRESET: the peer is gone; the next recv says so
        return False

    def recv(self, timeout: float) -> bytes | None:
        """The next frame, waiting up to ``timeout`` s (0: only one already there); None on timeout.
        Raises :class:`LineClosed` once the peer has closed its end."""
        if self.closed:
            raise LineClosed("the local lockstep line is closed")
        try:
            if timeout > 0:
                # the socket stays blocking with a receive timeout (one system call a frame, set only when the
                # timeout changes); Python's own socket timeout would poll first, a second call a frame
                if timeout != self._timeout:
                    self._setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, _timeval(timeout))
                    self._timeout = timeout
                data = self._recv(FRAME_MAX)
            elif self._ready(0):  # a look without the exception an empty non-blocking receive raises
                data = self._recv(FRAME_MAX, socket.MSG_DONTWAIT)
            else:
                return None
        except (BlockingIOError, TimeoutError):
            return None
        except OSError as exc:
            self.closed = True
            raise LineClosed(f"the local lockstep line failed: {exc}") from None
        if not data:
            self.closed = True
            raise LineClosed("the peer closed the local lockstep line")
        return data

    def close(self) -> None:
        self.closed = True
        self.sock.close()


def connect(path: str, timeout: float = 2.0) -> LocalConnection:
    """Connect to the line listening at ``path`` (OSError if it is not there or refuses)."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    try:
        sock.settimeout(timeout)
        sock.connect(path)
        sock.settimeout(None)  # blocking: LocalConnection's receive timeout is the socket's own
    except OSError:
        sock.close()
        raise
    return LocalConnection(sock)


class LocalListener:
    """The listening end (the autopilot): a socket in a directory of its own, :meth:`accept` without waiting."""

    def __init__(self, tag: str):
        self.directory = line_directory(tag)
        self.path = os.path.join(self.directory, "line")
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            self.sock.bind(self.path)
            os.chmod(self.path, 0o600)
            self.sock.listen(LISTEN_BACKLOG)
            self.sock.setblocking(False)
        except OSError:
            self.close()
            raise
        self.own_uid = os.geteuid()
        self.refused = 0  # connections refused (another user's process, or one beyond the peer)
        self.last_refusal = ""

    def accept(self, busy: bool = False) -> LocalConnection | None:
        """A connection admitted now, or None (none waiting, or every one waiting refused and counted)."""
        while True:
            try:
                sock, _ = self.sock.accept()
            except (BlockingIOError, InterruptedError):
                return None
            except OSError:
                return None  # closed under us
            try:
                pid, uid, _gid = peer_credentials(sock)
            except OSError:
                pid, uid = 0, -1
            reason = admission(uid, self.own_uid, busy)
            if reason is None:
                sock.setblocking(True)
                return LocalConnection(sock, pid)
            self.refused += 1
            self.last_refusal = f"refused pid {pid}: {reason}"
            log.warning("local lockstep line %s: %s", self.path, self.last_refusal)
            sock.close()

    def close(self) -> None:
        self.sock.close()
        for remove in (lambda: os.unlink(self.path), lambda: os.rmdir(self.directory)):
            try:
                remove()
            except OSError:
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def source_of(frame) -> tuple[int, int] | None:
    """(sysid, compid) of a MAVLink 2 frame's header, None for anything shorter or another magic."""
    if len(frame) < 10 or frame[0] != 0xFD:
        return None
    return frame[5], frame[6]


class LocalValues:
    """Frames from a connection as payload values (``wait``/``try_recv`` of a
    :class:`~helisitl.transport.subscriptions.ValueSubscription`), only those from ``source`` (the peer's
    (sysid, compid), as the zenoh line's key names it); others are counted in ``foreign``. ``conn()`` is the
    current connection (None: none yet, nothing to read)."""

    def __init__(self, conn, reader, counters, source: tuple[int, int] | None):
        self._conn, self._read, self.counters, self._source = conn, reader.read, counters, source
        self.foreign = 0

    def _take(self, frame):
        if self._source is not None and source_of(frame) != self._source:
            self.foreign += 1
            return None
        return self._read(frame)

    def wait(self, timeout: float):
        conn = self._conn()
        if conn is None:
            return None
        values = None
        frame = conn.recv(timeout)
        while frame is not None and (values := self._take(frame)) is None:
            frame = conn.recv(0.0)  # a frame refused: whatever else is there (the waiting time is spent)
        return values

    def try_recv(self):
        conn = self._conn()
        if conn is None:
            return None
        while (frame := conn.recv(0.0)) is not None:
            if (values := self._take(frame)) is not None:
                return values
        return None


class SocketPublisher:
    """A publisher-shaped end (``put(frame)``) over the current connection, so that the publisher hooks (the
    fault injector) stand in front of the local line as they do of the zenoh one."""

    def __init__(self, conn):
        self._conn = conn

    def put(self, payload, **_kw) -> None:
        conn = self._conn()
        if conn is not None:
            conn.send(payload)


REFUSE_EVERY = 256  # frames between two looks for connections waiting beyond the peer (to refuse and count)
ZENOH_DRAIN_MAX = 4096  # samples of the zenoh line read at most per look while the local line is in use


class LocalServer:
    """The answering end's line (the autopilot): its listener and the requester connected to it, if any."""

    def __init__(self, listener: LocalListener):
        self.listener = listener
        self.conn: LocalConnection | None = None
        self.peers = 0  # requesters admitted over the line's life (one at a time)

    @property
    def refused(self) -> int:
        return self.listener.refused

    def current(self) -> LocalConnection | None:
        """The connected requester, a new one admitted now if there is none (never waits)."""
        conn = self.conn
        if conn is not None and conn.closed:
            conn.close()
            self.conn = conn = None
        if conn is None:
            conn = self.conn = self.listener.accept(busy=False)
            if conn is not None:
                self.peers += 1
        return conn

    def refuse_waiting(self) -> None:
        """Refuse (and count) whoever is waiting to connect beyond the requester already there."""
        if self.conn is not None:
            self.listener.accept(busy=True)

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
        self.listener.close()


class EitherValues:
    """The answering end's receive: from the local line once a requester is connected to it, else from the
    zenoh line (``zenoh_values``, a ValueSubscription); its ``counters`` are the zenoh line's (``local`` reads
    into the same). While the local line is in use the zenoh one is still read now and then, so that what
    arrives there is counted (broken frames by reason, states in ``ignored``), never stepped. A requester
    that closes the local line puts it back to waiting for the next one."""

    def __init__(self, zenoh_values, server: LocalServer, local: LocalValues):
        self._zenoh, self._server, self._local = zenoh_values, server, local
        self.counters = zenoh_values.counters
        self._frames = 0
        self.ignored = 0  # states that came on the zenoh line while the local one was in use

    def _closed(self) -> None:
        self._server.current()  # forget the closed connection; accept the next

    def _looked(self, values):
        """After a wait: a frame, or None when it timed out (the line idle: a look at the others now)."""
        self._frames += 1
        if values is None or self._frames % REFUSE_EVERY == 0:
            self._server.refuse_waiting()
            self._drain_zenoh()
        return values

    def _drain_zenoh(self) -> None:
        """What came on the zenoh line meanwhile: read (a broken frame is counted in ``counters`` as anywhere)
        and not stepped (the line is the local one now; a state there is counted in ``ignored``)."""
        for _ in range(ZENOH_DRAIN_MAX):
            if self._zenoh.try_recv() is None:
                return
            self.ignored += 1

    def wait(self, timeout: float):
        if self._server.current() is None:
            return self._zenoh.wait(timeout)
        try:
            return self._looked(self._local.wait(timeout))
        except LineClosed:
            self._closed()
            return None

    def try_recv(self):
        if self._server.conn is None:
            return self._zenoh.try_recv()
        try:
            values = self._local.try_recv()
        except LineClosed:
            self._closed()
            return None
        # nothing there is the answering loop's every look after its state (the lockstep's next one cannot be
        # there yet): no look at the others for that, only every REFUSE_EVERY frames and when a wait times out
        return None if values is None else self._looked(values)

    def try_recv_more(self):
        """:meth:`try_recv` just after a state was taken: on the local line no look (no system call): its next
        state comes only once this one is answered, and a duplicate waits in the socket for the next wait."""
        return self._zenoh.try_recv() if self._server.conn is None else None

    def close(self) -> None:
        self._zenoh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# -- where the line's two processes run (the launcher's CPU placement, helisitl.run.placement) ----------------
CPUS_ENV = "HELI_CPUS"  # comma-separated CPU numbers a child of the launcher confines itself to
THREADS_ENV = "HELI_THREADS_CPUS"  # a lockstep process's: where its other threads go (its main one: CPUS_ENV)


def parse_cpus(text: str) -> set[int]:
    """``"1"`` or ``"0,2,3"`` -> a set of CPU numbers (ValueError when malformed)."""
    cpus = {int(part) for part in text.split(",") if part.strip()}
    if not cpus or min(cpus) < 0:
        raise ValueError(f"{CPUS_ENV} must list CPU numbers, e.g. 1 or 0,2, not {text!r}")
    return cpus


def confine(text: str | None) -> None:
    """The calling thread (and the threads it starts from now on) to the CPUs of ``text``, if any."""
    if not text or not hasattr(os, "sched_setaffinity"):
        return
    try:
        os.sched_setaffinity(0, parse_cpus(text))
    except (ValueError, OSError):
        pass  # a CPU that is not ours (or gone): run anywhere, as without a placement


def pin_main_thread() -> None:
    """In a lockstep process (the simulator, the autopilot) whose threads the launcher put apart
    (:data:`THREADS_ENV`, :mod:`helisitl.run.placement`): the calling (main) thread to the pair's CPU, where the
    peer's main thread is: each hand-off of the line is a switch on that CPU. Call it once the process's zenoh
    sessions are open: the threads they started stay on the others' CPUs."""
    if os.environ.get(THREADS_ENV):
        confine(os.environ.get(CPUS_ENV))
