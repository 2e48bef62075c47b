"""What a third receiving process costs a zenoh ping-pong on this machine: why the lockstep line is private.

    .venv/bin/python bench/bench_third_receiver.py [--n 5000] [--batch 20]

Four runs of a raw 100-byte ping-pong between two processes (blocking FIFO receives, express puts):
alone; with a third process connected that subscribes to nothing they send; with the third process
receiving every sample (as the recorder did); with the pair sending it their frames in batches of
``--batch`` on other keys (as the recorder gets them now). Prints the round trip p50/mean of each.
Child processes are this file run with a role argument.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

import zenoh

from helisitl.transport.bus import free_tcp_port


def session(port: int, listen: bool):
    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    else:
        conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
        conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    return zenoh.open(conf)


def ping(port: int, n: int, batch: int) -> None:
    with session(port, True) as s:
        sub = s.declare_subscriber("exp/pong", zenoh.handlers.FifoChannel(1024))
        pub = s.declare_publisher("exp/ping", express=True)
        log = s.declare_publisher("rec/ping", express=False)
        time.sleep(1.5)  # the others connect
        payload, parts, times = bytes(100), [], []
        for _ in range(n):
            t0 = time.perf_counter()
            pub.put(payload)
            sub.recv()
            times.append(time.perf_counter() - t0)
            if batch:
                parts.append(payload)
                if len(parts) >= batch:
                    log.put(b"".join(parts))
                    parts.clear()
        pub.put(b"stop")
        times.sort()
        print(json.dumps({"p50_us": round(1e6 * times[n // 2], 1), "mean_us": round(1e6 * statistics.mean(times), 1)}))


def pong(port: int, batch: int) -> None:
    with session(port, False) as s:
        sub = s.declare_subscriber("exp/ping", zenoh.handlers.FifoChannel(1024))
        pub = s.declare_publisher("exp/pong", express=True)
        log = s.declare_publisher("rec/pong", express=False)
        parts = []
        while (data := sub.recv().payload.to_bytes()) != b"stop":
            pub.put(data)
            if batch:
                parts.append(data)
                if len(parts) >= batch:
                    log.put(b"".join(parts))
                    parts.clear()


def third(port: int, key: str, seconds: float) -> None:
    with session(port, False) as s:
        sub = s.declare_subscriber(key, zenoh.handlers.FifoChannel(1 << 16))
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            while sub.try_recv() is not None:
                pass
            time.sleep(0.005)  # drains like the recorder


def child(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, __file__, *args], stdout=subprocess.PIPE, text=True,
                            env=dict(os.environ))  # fmt: skip


def measure(n: int, batch: int, third_key: str | None) -> dict:
    port = free_tcp_port()
    pinger = child("ping", str(port), str(n), str(batch))
    time.sleep(0.3)
    others = [child("pong", str(port), str(batch))]
    if third_key is not None:
        others.append(child("third", str(port), third_key, str(3.0 + n * 0.001)))
    out, _ = pinger.communicate(timeout=120)
    for proc in others:
        proc.wait(timeout=60)
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] in ("ping", "pong", "third"):
        role, port = sys.argv[1], int(sys.argv[2])
        if role == "ping":
            ping(port, int(sys.argv[3]), int(sys.argv[4]))
        elif role == "pong":
            pong(port, int(sys.argv[3]))
        else:
            third(port, sys.argv[3], float(sys.argv[4]))
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5000, help="round trips per case")
    ap.add_argument("--batch", type=int, default=20, help="frames per sample sent to the third process")
    a = ap.parse_args()
    cases = (
        ("pair alone", 0, None),
        ("third connected, receives nothing", 0, "other/**"),
        ("third receives every sample", 0, "exp/**"),
        (f"third gets batches of {a.batch}", a.batch, "rec/**"),
    )
    for name, batch, key in cases:
        r = measure(a.n, batch, key)
        load = os.getloadavg()[0]
        print(f"{name:36s} round trip p50 {r['p50_us']:6.1f} us, mean {r['mean_us']:6.1f} us  (load {load:.2f})")


if __name__ == "__main__":
    main()
