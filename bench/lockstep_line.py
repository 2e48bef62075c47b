"""The lockstep line's channels, raw: the round trip of one small frame between two Python processes.

    .venv/bin/python bench/lockstep_line.py [--n 5000] [--size 150] [--json PATH]

Each channel is measured as a ping-pong of ``--size`` bytes (a lockstep frame is 100-200 bytes) between
this process and a child that echoes, both blocking on their receive: a Unix ``SOCK_DGRAM`` and a
``SOCK_SEQPACKET`` socket pair, a pipe pair, the local line itself (:mod:`helisitl.transport.local_line`:
a ``SOCK_SEQPACKET`` connection with its timeouts and peer check, as the simulator and the autopilot use
it), and zenoh over loopback TCP and over its ``unixsock-stream`` link (low-latency transport, express,
FIFO receive, as the zenoh line). Median and p99 in microseconds, with the load average beside them.

zenoh's shared memory is not measured: it promotes only payloads of 3 KiB or more by default and still
sends a notification over the link for each (FACTS.md), so for a 150-byte frame it is the link's round
trip plus the shared-memory bookkeeping: it saves copies of big payloads, not the wake-ups of small ones.
"""

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

WARM = 200


def load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def percentile(values, q):
    values = sorted(values)
    return values[min(len(values) - 1, int(q * len(values)))]


def _child(*args: str, pass_fds=()) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen([sys.executable, __file__, "--child", *args], env=env, pass_fds=pass_fds)


def _pingpong(send, recv, n: int, size: int) -> dict:
    payload = bytes(size)
    samples = []
    for _ in range(n + WARM):
        t0 = time.perf_counter()
        send(payload)
        recv()
        samples.append(time.perf_counter() - t0)
    samples = samples[WARM:]
    return {"p50_us": round(percentile(samples, 0.5) * 1e6, 1), "p99_us": round(percentile(samples, 0.99) * 1e6, 1),
            "load": load()}  # fmt: skip


def bench_socketpair(kind: int, n: int, size: int) -> dict:
    mine, theirs = socket.socketpair(socket.AF_UNIX, kind)
    child = _child("echo-socket", str(theirs.fileno()), pass_fds=(theirs.fileno(),))
    theirs.close()
    try:
        return _pingpong(mine.send, lambda: mine.recv(4096), n, size)
    finally:
        mine.send(b"stop")
        child.wait(30)
        mine.close()


def bench_pipe(n: int, size: int) -> dict:
    to_r, to_w = os.pipe()
    from_r, from_w = os.pipe()
    child = _child("echo-pipe", str(to_r), str(from_w), pass_fds=(to_r, from_w))
    os.close(to_r)
    os.close(from_w)
    try:
        return _pingpong(lambda p: os.write(to_w, p), lambda: os.read(from_r, 4096), n, size)
    finally:
        os.write(to_w, b"stop")
        child.wait(30)
        os.close(to_w)
        os.close(from_r)


def bench_local_line(n: int, size: int) -> dict:
    """The local line as the simulator (here) and the autopilot (the child) use it."""
    from helisitl.transport.local_line import LocalListener

    with LocalListener("bench") as listener:
        child = _child("echo-line", listener.path)
        try:
            deadline = time.monotonic() + 30
            while (conn := listener.accept()) is None and time.monotonic() < deadline:
                time.sleep(0.001)
            if conn is None:
                raise SystemExit("the echo child did not connect")
            return _pingpong(conn.send, lambda: conn.recv(1.0), n, size)
        finally:
            if conn is not None:
                conn.send(b"stop")
            child.wait(30)


def _zenoh_config(listen=(), connect=()):
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("transport/unicast/lowlatency", "true")
    conf.insert_json5("transport/unicast/qos/enabled", "false")
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def bench_zenoh(endpoint: str, n: int, size: int) -> dict:
    import zenoh

    with zenoh.open(_zenoh_config(listen=[endpoint])) as session:
        sub = session.declare_subscriber("linepp/pong", zenoh.handlers.FifoChannel(256))
        pub = session.declare_publisher("linepp/ping", express=True)
        child = _child("echo-zenoh", endpoint)
        try:
            deadline = time.monotonic() + 30
            while not pub.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.01)
            return _pingpong(pub.put, sub.recv, n, size)
        finally:
            pub.put(b"stop")
            child.wait(30)


def child_main(kind: str, *args: str) -> int:
    if kind == "echo-socket":
        s = socket.socket(fileno=int(args[0]))
        while (p := s.recv(4096)) != b"stop":
            s.send(p)
    elif kind == "echo-pipe":
        r, w = int(args[0]), int(args[1])
        while (p := os.read(r, 4096)) != b"stop":
            os.write(w, p)
    elif kind == "echo-line":
        from helisitl.transport.local_line import connect

        conn = connect(args[0])
        while (p := conn.recv(10.0)) not in (b"stop", None):
            conn.send(p)
        conn.close()
    elif kind == "echo-zenoh":
        import zenoh

        with zenoh.open(_zenoh_config(connect=[args[0]])) as session:
            sub = session.declare_subscriber("linepp/ping", zenoh.handlers.FifoChannel(256))
            pub = session.declare_publisher("linepp/pong", express=True)
            while (p := sub.recv().payload.to_bytes()) != b"stop":
                pub.put(p)
    return 0


def measure(n: int, size: int, zenoh_links: bool = True) -> dict:
    """Every channel's round trip: {name: {p50_us, p99_us, load}}."""
    out = {
        "unix_dgram": bench_socketpair(socket.SOCK_DGRAM, n, size),
        "unix_seqpacket": bench_socketpair(socket.SOCK_SEQPACKET, n, size),
        "pipe": bench_pipe(n, size),
        "local_line": bench_local_line(n, size),
    }
    if zenoh_links:
        from helisitl.transport.config import free_tcp_port

        with tempfile.TemporaryDirectory(prefix="heli-zls-") as tmp:
            out["zenoh_unixsock_stream"] = bench_zenoh(f"unixsock-stream/{tmp}/z.sock", n, size)
        out["zenoh_tcp"] = bench_zenoh(f"tcp/127.0.0.1:{free_tcp_port()}", n, size)
    return out


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        return child_main(*sys.argv[2:])
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5000, help="round trips per channel")
    ap.add_argument("--size", type=int, default=150, help="bytes per frame")
    ap.add_argument("--no-zenoh", action="store_true", help="the OS channels only")
    ap.add_argument("--json", metavar="PATH")
    a = ap.parse_args()
    results = measure(a.n, a.size, zenoh_links=not a.no_zenoh)
    print(f"round trip of {a.size} bytes between two Python processes, {a.n} times (median, p99; load average)")
    for name, r in results.items():
        print(f"  {name:24s} {r['p50_us']:8.1f} us  p99 {r['p99_us']:8.1f} us   load {r['load']}")
    if a.json:
        Path(a.json).write_text(json.dumps({"n": a.n, "size": a.size, "channels": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
