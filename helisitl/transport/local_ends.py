"""The local lockstep line as one :class:`~helisitl.transport.bus.Bus` holds it: the answering end's server
(listening beside zenoh, announced on zenoh with this host's identity) or the requesting end's connection.

The socket itself, its authority checks and the frames' checks are :mod:`helisitl.transport.local_line`'s;
this module is the choice between the lines and the plumbing a bus needs for it: serving, finding the peer's
announcement, connecting, and the ``put``/values pair that take the local line when it is up and zenoh's
otherwise. The bus passes in what it owns (its session, config and ids, the zenoh publisher's ``put``).
"""

from __future__ import annotations

import logging
import time

import zenoh

from helisitl.protocol.frames import FastReader, LinkCounters
from helisitl.transport import hooks
from helisitl.transport.keys import local_line_from_key, local_line_key
from helisitl.transport.local_line import (
    EitherValues,
    LocalListener,
    LocalServer,
    LocalValues,
    SocketPublisher,
    host_identity,
)
from helisitl.transport.local_line import connect as connect_local
from helisitl.transport.lockstep import LINE_PEERS_MAX, LINE_QUERY_S
from helisitl.transport.subscriptions import SignedReader

log = logging.getLogger(__name__)
LOCAL_LINE_LOOK_S = 1.5  # how long a requester looks for the peer's local line announcement before zenoh


class LocalLineUnavailable(RuntimeError):
    """``--line local`` asked for, and the peer's local line is not there (another host, or it does not serve one)."""


class LocalEnds:
    """This bus's end of the local line: ``server`` when it answers, ``conn`` when it requests (or neither:
    the zenoh line only). ``line`` is the config's ``auto``, ``local`` or ``zenoh``."""

    def __init__(self, session, run_id: str, sysid: int, compid: int, line: str, signing_key: bytes | None):
        self._session, self._run_id, self._ids = session, run_id, (sysid, compid)
        self._line, self._signing_key = line, signing_key
        self.server: LocalServer | None = None
        self.conn = None
        self._token = None  # the served line's announcement

    @property
    def used(self) -> str:
        """The lockstep line's kind at the requesting end: ``"local"`` once connected, else ``"zenoh"``."""
        return "zenoh" if self.conn is None else "local"

    def serve(self) -> bool:
        """Listen for the requester on a local socket, announced with this host's identity. False with
        ``--line zenoh``, or when no socket could be made here (reported; the zenoh line remains)."""
        if self._line == "zenoh" or self.server is not None:
            return self.server is not None
        try:
            listener = LocalListener(self._run_id)
        except OSError as exc:
            if self._line == "local":
                raise LocalLineUnavailable(f"no local lockstep line could be made: {exc}") from None
            log.warning("no local lockstep line (%s): the zenoh line only", exc)
            return False
        self.server = LocalServer(listener)
        key = local_line_key(self._run_id, *self._ids, host_identity(), listener.path)
        self._token = self._session.liveliness().declare_token(key)
        return True

    def connect(self, source: str, timeout: float = LOCAL_LINE_LOOK_S) -> bool:
        """Connect to the local line that ``source`` ("<sysid>/<compid>") announced for this host; True when
        the lockstep frames now go over it. With ``--line auto`` False (the zenoh line) when none is announced
        for this host within ``timeout`` or it does not connect; with ``--line local`` that raises
        :class:`LocalLineUnavailable`; with ``--line zenoh`` False at once."""
        if self._line == "zenoh":
            return False
        if self.conn is not None:
            return True
        sysid, compid = source.split("/", 1)
        here, problems = host_identity(), []
        deadline = time.monotonic() + timeout
        while True:
            for host, path in self.announced(sysid, compid):
                if host != here:
                    problems.append(f"its line is on another host ({host}, this is {here})")
                    continue
                try:
                    self.conn = connect_local(path)
                except OSError as exc:
                    problems.append(f"{path}: {exc}")
                    continue
                return True
            if problems or time.monotonic() >= deadline:
                break
            time.sleep(0.05)
        if self._line == "local":
            why = "; ".join(problems) or f"none announced within {timeout} s"
            raise LocalLineUnavailable(f"--line local: no local lockstep line of {source} to use ({why})")
        return False

    def announced(self, sysid, compid) -> list[tuple[str, str]]:
        """(host identity, socket path) of each local line announced for ``sysid``/``compid`` in this run."""
        found = []
        try:
            key = local_line_key(self._run_id, sysid, compid, "*", "*")
            for reply in self._session.liveliness().get(key, timeout=LINE_QUERY_S):
                if reply.ok is not None and (line := local_line_from_key(str(reply.ok.key_expr))) is not None:
                    found.append(line)
        except zenoh.ZError:
            pass
        return found[:LINE_PEERS_MAX]

    def values(self, name: str, source: str, counters: LinkCounters, conn):
        """Values of ``name`` read from the local connection ``conn()`` returns, checked for ``source``."""
        key = self._signing_key
        reader = FastReader(name, counters) if key is None else SignedReader(name, counters, key)
        sysid, compid = source.split("/", 1)
        expected = (int(sysid), int(compid)) if sysid.isdigit() and compid.isdigit() else None
        return LocalValues(conn, reader, counters, expected)

    def requester_values(self, name: str, source: str):
        """The requesting end's values of ``name``, once connected (else None: zenoh's subscription)."""
        conn = self.conn
        return None if conn is None else self.values(name, source, LinkCounters(), lambda: conn)

    def either_values(self, name: str, source: str, zenoh_values):
        """The answering end's values: from the local line once a requester is on it, else ``zenoh_values``."""
        server = self.server
        if server is None:
            return zenoh_values
        local = self.values(name, source, zenoh_values.counters, lambda: server.conn)
        return EitherValues(zenoh_values, server, local)

    def put(self, key: str, process: str, zenoh_put):
        """``put(frame)`` on the line: the socket's when connected (the publisher hooks around it, i.e. the
        fault injector, as around zenoh's), the served socket's while a requester is on it, else ``zenoh_put()``'s."""
        if self.conn is not None:
            conn = self.conn
            pub = SocketPublisher(lambda: conn)
            wrapped = hooks.wrap(pub, key, process)
            return conn.send if wrapped is pub else wrapped.put  # unhooked: the socket's send, no layer between
        put = zenoh_put()
        server = self.server
        if server is None:
            return put
        local_put = hooks.wrap(SocketPublisher(lambda: server.conn), key, process).put

        def either(frame) -> None:
            (put if server.conn is None else local_put)(frame)

        return either

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
        if self.server is not None:
            self.server.close()
