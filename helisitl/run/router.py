"""``heli-sitl router``: a zenoh router for a run whose processes are on several hosts.

    heli-sitl router [--listen tcp/HOST:PORT ...] [--connect tcp/OTHER:PORT ...] [authentication]

A zenoh session in mode ``router`` (nothing to install beyond this package: ``zenohd`` is not on PyPI), in the
foreground until SIGINT or SIGTERM. Every process of the run is then a *client* of it (``--bus-mode client
--connect tcp/ROUTER:PORT``): a router forwards everything between its clients, but does not broker between
peers that cannot link to each other directly (measured: ARCHITECTURE.md, Across hosts).

It listens on loopback (``tcp/127.0.0.1:7447``) unless told otherwise, and beyond loopback only with
authentication (``--bus-auth-dictionary`` of the clients' user:password lines, or TLS with client certificates)
or an explicit ``--bus-insecure``: the rule of every process of the bus (:meth:`BusConfig.check_exposure`).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

import zenoh

from helisitl.protocol.constants import EXIT_OK, EXIT_USAGE
from helisitl.transport.config import BusConfig, add_auth_arguments, auth_from_args, endpoint_parses

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


class RouterUsage(ValueError):
    """A router command line that cannot be served: the message says why."""


def add_parser(sub) -> None:
    r = sub.add_parser("router", help="a zenoh router for a run across hosts (every process a client of it)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    r.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help=f"endpoint to listen on (repeatable; default {DEFAULT_LISTEN})")  # fmt: skip
    r.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="another router to link to (repeatable)")  # fmt: skip
    add_auth_arguments(r.add_argument_group("authentication"))
    r.set_defaults(func=cmd_router)


def router_config(a: argparse.Namespace) -> BusConfig:
    """The router's :class:`BusConfig`; :class:`RouterUsage` for an endpoint zenoh would not take, or one
    beyond loopback without authentication."""
    listen = tuple(a.listen or (DEFAULT_LISTEN,))
    for e in (*listen, *a.connect):
        if not endpoint_parses(e) or ":" not in e.partition("/")[2]:
            raise RouterUsage(f"{e!r} is not a zenoh endpoint (e.g. tcp/127.0.0.1:7447, tls/HOST:PORT)")
    try:
        config = BusConfig(mode="router", listen=listen, connect=tuple(a.connect), **auth_from_args(a))
        config.check_exposure()
    except (OSError, ValueError) as exc:
        raise RouterUsage(str(exc)) from None
    return config


def serve(config: BusConfig, stop: threading.Event, out=sys.stdout) -> None:
    """Open the router, say where it listens, and keep it open until ``stop`` is set."""
    with zenoh.open(config.zenoh_config()) as session:
        linked = f", linked to {', '.join(config.connect)}" if config.connect else ""
        listening = ", ".join(config.listen)
        print(f"heli-sitl router {session.zid()}: listening on {listening}{linked}", file=out, flush=True)
        while not stop.wait(0.5):
            pass


def cmd_router(a: argparse.Namespace) -> int:
    try:
        config = router_config(a)
    except RouterUsage as exc:
        print(f"heli-sitl router: {exc}", file=sys.stderr)
        return EXIT_USAGE
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        serve(config, stop)
    except zenoh.ZError as exc:  # e.g. the port is taken, or the address is not this host's
        print(f"heli-sitl router: cannot listen on {', '.join(config.listen)}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print("heli-sitl router: stopped", flush=True)
    return EXIT_OK
