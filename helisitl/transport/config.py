"""How a process joins the bus: :class:`BusConfig`, endpoint parsing, and the command-line options every
heli-sitl process takes (:func:`add_bus_arguments`, :func:`config_from_args`).

Topology. zenoh peers do not forward for other peers, so every pair of processes must be linked
directly. The default is one machine, loopback only, no multicast, no router: every process listens on
an OS-chosen loopback port (``tcp/127.0.0.1:0``); the launcher picks one free port for a *hub* process to
listen on (:func:`free_tcp_port`) and passes ``--connect tcp/127.0.0.1:PORT`` to the others. Each process
then learns the others' listening ports from the hub by gossip and connects to them directly. Parallel
runs use different ports and run ids and so never meet. Across machines that cannot all reach each other, run
every process as a ``client`` of one zenoh router (``heli-sitl router``, :mod:`helisitl.run.router`, a session in
mode ``router``): a router forwards everything between its clients, but it does not broker between *peers* that
cannot link directly (measured: ARCHITECTURE.md, Across hosts).

Flow control (no silent loss, no stalled publisher): zenoh's DROP congestion control with a deeper link
queue than zenoh's default and a longer wait for room (:data:`QUEUE_BATCHES`, :data:`DROP_WAIT_US`; see
:mod:`helisitl.transport.bus`).

Exposure. Listening beyond loopback without zenoh authentication (user/password or mutual TLS) is
refused unless explicitly asked for (``BusConfig.insecure``, ``--bus-insecure``); a router is held to the
same rule, a client listens nowhere.
"""

import argparse
import dataclasses
import json
import socket
from pathlib import Path

import zenoh

from helisitl.transport.signing import signing_key_from_env

QUEUE_BATCHES = 16  # zenoh's per-link queue of the data priority, in batches (its default 2, its maximum 16)
DROP_WAIT_US = 50_000  # how long a DROP publisher waits for room before it drops (zenoh's default 1 ms)


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A port that was free a moment ago, for the hub of a run to listen on."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def loopback(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


LINE_CHOICES = ("auto", "local", "zenoh")
BUS_MODES = ("peer", "client", "router")  # a process of the run is a peer or a client; heli-sitl router a router


@dataclasses.dataclass(frozen=True)
class BusConfig:
    """How a process joins the bus. The default suits any process of a one-machine run."""

    mode: str = "peer"  # "peer", "client" of a zenoh router given in ``connect``, or "router" (heli-sitl router)
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    connect: tuple[str, ...] = ()
    multicast: bool = False
    lease_ms: int | None = None  # liveliness of a hung (not dead) peer expires after this
    # express: send each frame at once rather than batching; the lockstep loop waits on
    # every frame, so latency wins over throughput by default
    express: bool = True
    # authentication (zenoh usrpwd): our user and password, and the "user:password" lines we accept
    user: str | None = None
    password: str | None = None
    auth_dictionary: str | None = None
    # zenoh transport/link/tls settings, e.g. (("root_ca_certificate", "ca.pem"), ("enable_mtls", "true"))
    tls: tuple[tuple[str, str], ...] = ()
    insecure: bool = False  # listen beyond loopback without authentication, explicitly
    # the lockstep line on a second, low-latency zenoh session (helisitl.transport.lockstep)
    lockstep_lowlatency: bool = True
    # the lockstep frames: "auto" (over a local socket when the peer is on this host, else zenoh), "local"
    # (the local socket or an error), "zenoh" (helisitl.transport.local_line)
    line: str = "auto"
    # MAVLink 2 signing of every frame on the bus (helisitl.transport.signing); from SIGNING_KEY_ENV, never in to_args
    signing_key: bytes | None = dataclasses.field(default=None, repr=False)

    @classmethod
    def hub(cls, port: int) -> "BusConfig":
        return cls(listen=(loopback(port),))

    @classmethod
    def member(cls, hub_port: int) -> "BusConfig":
        return cls(connect=(loopback(hub_port),))

    def to_args(self) -> list[str]:
        """Command-line arguments reproducing this config (see :func:`add_bus_arguments`)."""
        args = ["--bus-mode", self.mode]
        for e in self.listen:
            args += ["--listen", e]
        if not self.listen:
            args += ["--no-listen"]
        for e in self.connect:
            args += ["--connect", e]
        if self.multicast:
            args.append("--multicast")
        if self.user is not None:
            args += ["--bus-user", self.user]
        if self.password is not None:
            args += ["--bus-password", self.password]
        if self.auth_dictionary is not None:
            args += ["--bus-auth-dictionary", self.auth_dictionary]
        for k, v in self.tls:
            args += ["--bus-tls", f"{k}={v}"]
        if self.insecure:
            args.append("--bus-insecure")
        if not self.lockstep_lowlatency:
            args.append("--no-lockstep-lowlatency")
        if self.line != "auto":
            args += ["--line", self.line]
        return args

    @property
    def authenticated(self) -> bool:
        """Every peer that links to us must prove who it is: user/password, or TLS with client certificates."""
        # a router only checks the others (its dictionary); it never links out as a user of its own
        own = self.mode == "router" or (self.user is not None and self.password is not None)
        usrpwd = own and self.auth_dictionary is not None
        tls = dict(self.tls)
        mtls = str(tls.get("enable_mtls", "false")).lower() == "true" and "root_ca_certificate" in tls
        return usrpwd or (
            mtls and all(endpoint_protocol(e) in ("tls", "quic") for e in self.listen if not is_loopback(e))
        )

    def check_exposure(self) -> None:
        """Refuse to listen beyond loopback without authentication unless ``insecure`` (ValueError)."""
        if self.mode == "client" or self.insecure or self.authenticated:
            return
        exposed = [e for e in self.listen if not is_loopback(e)]
        if exposed:
            raise ValueError(
                f"listening on {', '.join(exposed)} beyond loopback without authentication: anyone who reaches "
                "the port joins the run and can command the vehicle. Give --bus-user/--bus-password/"
                "--bus-auth-dictionary or TLS with client certificates (--bus-tls enable_mtls=true ...), or "
                "--bus-insecure to accept that"
            )

    def zenoh_config(self, *, lowlatency: bool = False, line_listen=None, line_peers=()) -> zenoh.Config:
        """The session's config; ``lowlatency``: that of the lockstep line's session
        (:mod:`helisitl.transport.lockstep`), which listens on ``line_listen`` (default: the main one's hosts,
        ports the OS picks) and connects to the lines of ``line_peers`` too."""
        if self.mode not in BUS_MODES:
            raise ValueError(f"bus mode must be one of {', '.join(BUS_MODES)}, not {self.mode!r}")
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        connect = list(self.connect)
        listen = list(self.listen) if self.mode != "client" else []
        if lowlatency:
            # linked to the process's own main session too when that listens on a known port (a hub): the
            # others learn of this session through it, by gossip; and to the lines already announced,
            # explicitly, which zenoh retries until they link (a gossiped link that fails once is not retried)
            connect += [e for e in listen if any_port(e) != e and e not in connect]
            connect += [e for e in line_peers if e not in connect]
            listen = [any_port(e) for e in listen] if line_listen is None else list(line_listen)
            conf.insert_json5("transport/unicast/lowlatency", "true")
            conf.insert_json5("transport/unicast/qos/enabled", "false")  # zenoh: required by lowlatency
        conf.insert_json5("connect/endpoints", json.dumps(connect))
        conf.insert_json5("listen/endpoints", json.dumps(listen))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast))
        if self.lease_ms is not None:
            conf.insert_json5("transport/link/tx/lease", json.dumps(self.lease_ms))
        # DROP (helisitl.transport.bus): room for 16 batches rather than 2, and up to DROP_WAIT_US for room before a
        # frame is dropped: a healthy reader whose link thread is descheduled on a loaded machine loses
        # nothing (2 batches and zenoh's 1 ms lost ~0.1 % of a 5 s run's frames); once a frame has been
        # dropped for a stalled reader, zenoh drops the next ones at once until its queue moves again
        conf.insert_json5("transport/link/tx/queue/size/data", json.dumps(QUEUE_BATCHES))
        conf.insert_json5("transport/link/tx/queue/congestion_control/drop/wait_before_drop", json.dumps(DROP_WAIT_US))
        self.check_exposure()
        if self.user is not None and self.password is not None:
            conf.insert_json5("transport/auth/usrpwd/user", json.dumps(self.user))
            conf.insert_json5("transport/auth/usrpwd/password", json.dumps(self.password))
        if self.auth_dictionary is not None:
            conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(self.auth_dictionary))
        for k, v in self.tls:
            value = v.lower() == "true" if v.lower() in ("true", "false") else v
            conf.insert_json5(f"transport/link/tls/{k}", json.dumps(value))
        return conf


_LOOPBACK_HOSTS = ("localhost", "::1", "[::1]")


def any_port(endpoint: str) -> str:
    """``tcp/127.0.0.1:7447`` -> ``tcp/127.0.0.1:0`` (a listen endpoint on the same host); others as they are."""
    head, sep, port = endpoint.rpartition(":")
    return f"{head}:0" if sep and port.isdigit() and "/" in head and port != "0" else endpoint


def endpoint_protocol(endpoint: str) -> str:
    return endpoint.partition("/")[0]


def endpoint_parses(endpoint: str) -> bool:
    """Whether zenoh takes ``endpoint`` as a connect endpoint: an announced one is anyone's text, and one
    zenoh refuses (``tcp/``) would make opening the line's session fail."""
    try:
        zenoh.Config().insert_json5("connect/endpoints", json.dumps([endpoint]))
    except (zenoh.ZError, ValueError):
        return False
    return True


def is_loopback(endpoint: str) -> bool:
    """Whether a zenoh endpoint (``tcp/127.0.0.1:7447``, ``tcp/[::1]:0``) is on loopback only."""
    address = endpoint.partition("/")[2].split("#", 1)[0].split("?", 1)[0]
    host = address.rpartition(":")[0] if address.count(":") == 1 or address.startswith("[") else address
    host = host.strip()
    return host in _LOOPBACK_HOSTS or host.startswith("127.")


def add_bus_arguments(parser: argparse.ArgumentParser, *, run_id_required: bool = False) -> None:
    """The bus options every heli-sitl process takes (``--run-id``, ``--connect``, ...)."""
    g = parser.add_argument_group("bus")
    g.add_argument(
        "--run-id",
        required=run_id_required,
        default=None if run_id_required else "default",
        help="run id; runs with different ids never meet",
    )
    g.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    g.add_argument(
        "--listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="zenoh endpoint to listen on (default tcp/127.0.0.1:0, an ephemeral loopback port)",
    )
    g.add_argument("--no-listen", action="store_true", help="do not listen at all")
    g.add_argument("--bus-mode", choices=("peer", "client"), default="peer")
    g.add_argument("--multicast", action="store_true", help="enable zenoh multicast scouting (off by default)")
    add_auth_arguments(g)
    g.add_argument("--no-lockstep-lowlatency", dest="lockstep_lowlatency", action="store_false",
                   help="the lockstep line on the main zenoh session, not on a low-latency one of its own")  # fmt: skip
    g.add_argument("--line", choices=LINE_CHOICES, default="auto",
                   help="the lockstep line: a local socket when the peer is on this host (the same machine, boot, "
                        "mount and network namespace), else zenoh (auto); the local socket or an error (local); "
                        "zenoh always (zenoh)")  # fmt: skip


def add_auth_arguments(g) -> None:
    """The authentication options (a process of the run and ``heli-sitl router`` take the same)."""
    g.add_argument("--bus-user", help="zenoh user/password authentication: our user name")
    g.add_argument("--bus-password", help="... and password (or --bus-password-file)")
    g.add_argument("--bus-password-file", metavar="PATH", help="read the password from this file")
    g.add_argument("--bus-auth-dictionary", metavar="PATH", help="the user:password lines of peers we accept")
    g.add_argument("--bus-tls", action="append", default=[], metavar="KEY=VALUE",
                   help="a zenoh transport/link/tls setting (repeatable), e.g. enable_mtls=true")  # fmt: skip
    g.add_argument("--bus-insecure", action="store_true",
                   help="listen beyond loopback without authentication (anyone reaching it joins the run)")  # fmt: skip


def auth_from_args(ns: argparse.Namespace) -> dict:
    """The :class:`BusConfig` fields of :func:`add_auth_arguments`'s options."""
    password = getattr(ns, "bus_password", None)
    if getattr(ns, "bus_password_file", None):
        password = Path(ns.bus_password_file).read_text().strip()
    tls = tuple(tuple(item.split("=", 1)) for item in getattr(ns, "bus_tls", ()) if "=" in item)
    return dict(user=getattr(ns, "bus_user", None), password=password, tls=tls,
                auth_dictionary=getattr(ns, "bus_auth_dictionary", None),
                insecure=getattr(ns, "bus_insecure", False))  # fmt: skip


def config_from_args(ns: argparse.Namespace) -> BusConfig:
    listen = () if ns.no_listen else tuple(ns.listen or ("tcp/127.0.0.1:0",))
    config = BusConfig(mode=ns.bus_mode, listen=listen, connect=tuple(ns.connect), multicast=ns.multicast,
                       **auth_from_args(ns),
                       lockstep_lowlatency=getattr(ns, "lockstep_lowlatency", True),
                       line=getattr(ns, "line", "auto"),
                       signing_key=signing_key_from_env())  # fmt: skip
    config.check_exposure()
    return config
