"""Bus layer figures: throughput, round-trip latency, recorder cost.

    .venv/bin/python bench/bench_bus.py            # everything (~1 minute)
    .venv/bin/python bench/bench_bus.py --quick    # shorter runs

Prints:
1. frames/s sustained from one process to another with no loss (every sequence checked),
   with zenoh batching (express off) and without (express on, the bus default);
2. round-trip latency p50/p99 of a 93-byte MAVLink frame (HIL_ACTUATOR_CONTROLS) over the
   Bus (decode + re-encode on the echo side), beside raw zenoh ping-pong of the same
   payload with blocking FIFO receives (the floor);
3. the recorder process's CPU share and bytes per simulated second when fed the lockstep
   mix (ODOMETRY, HIL_ACTUATOR_CONTROLS, HELI_CTRL_POS, HELI_CTRL_ATT) every 1 ms step
   at 1 kHz, and whether it keeps up with 5 frames per step at 3000 steps/s;
4. the MCAP writer alone, mcap vs foxglove-sdk (if installed), the recorder's choice.

Child processes are this file run with a role argument.
"""

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import zenoh  # noqa: E402

from helisitl.logs.recorder import read_log  # noqa: E402
from helisitl.protocol import dialect  # noqa: E402
from helisitl.transport.bus import Bus, BusConfig, free_tcp_port, loopback  # noqa: E402

mod = dialect.load()
TICK = os.sysconf("SC_CLK_TCK")


def spawn(*args: str, **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen([sys.executable, __file__, *args], cwd=REPO, env=env, **kw)


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK  # utime + stime


def percentile(values, q):
    values = sorted(values)
    return values[min(len(values) - 1, int(q * len(values)))]


def actuators(k: int):
    return mod.MAVLink_hil_actuator_controls_message(k, [0.1 + 1e-3 * i for i in range(16)], 1, 1)


def step_mix(k: int, extra: bool = False) -> list:
    t = k * 1000
    nan = float("nan")
    v = [0.001 * k + 0.1 * i for i in range(45)]
    mix = [
        mod.MAVLink_odometry_message(
            t,
            1,
            8,
            v[0],
            v[1],
            v[2],
            [1.0, 0.0, 0.0, 0.0],
            v[3],
            v[4],
            v[5],
            v[6],
            v[7],
            v[8],
            [nan] + [0.0] * 20,
            [nan] + [0.0] * 20,
            0,
            0,
            0,
        ),
        actuators(t),
        mod.MAVLink_heli_ctrl_pos_message(t, *[v[i : i + 3] for i in range(0, 42, 3)], v[42]),
        mod.MAVLink_heli_ctrl_att_message(t, *[v[i : i + 3] for i in range(0, 45, 3)]),
    ]
    if extra:
        mix.append(mod.MAVLink_heli_sim_truth_message(t, v[0:3], v[3:6], v[6:9], v[9:12]))
    return mix


# -- 1. throughput ----------------------------------------------------------------------


def bench_throughput(n: int, express: bool) -> str:
    rid, port = f"tp-{uuid.uuid4().hex[:6]}", free_tcp_port()
    with Bus(rid, 2, 1, "sink", BusConfig(listen=(loopback(port),), express=express), liveliness=False) as bus:
        sub = bus.subscribe("HIL_ACTUATOR_CONTROLS", capacity=1 << 16)
        bus.announce()
        child = spawn("flood", rid, str(port), str(n), "1" if express else "0")
        got, first, last, expected = 0, None, None, 0
        try:
            while got < n:
                batch = sub.drain(4096)
                if not batch:
                    msg = sub.recv(timeout=10)
                    if msg is None:
                        break
                    batch = [msg]
                now = time.perf_counter()
                first = first or now
                last = now
                for msg in batch:
                    if msg.time_usec != expected:
                        raise SystemExit(f"lost or reordered: expected {expected}, got {msg.time_usec}")
                    expected += 1
                got += len(batch)
        finally:
            child.wait(30)
    assert got == n, f"received {got} of {n}"
    return f"{n / (last - first):,.0f} frames/s ({n:,} frames, none lost, express={'on' if express else 'off'})"


def child_flood(rid, port, n, express):
    config = BusConfig(connect=(loopback(int(port)),), express=express == "1")
    with Bus(rid, 1, 1, "flood", config) as bus:
        bus.wait_for_peer("sink", timeout=30)
        bus.wait_for_subscriber("HIL_ACTUATOR_CONTROLS")
        msg = actuators(0)
        for k in range(int(n)):
            msg.time_usec = k
            bus.publish(msg)
    return 0


# -- 2. latency -------------------------------------------------------------------------


def bench_latency_bus(n: int, blocking: bool = False) -> tuple[float, float]:
    """``blocking``: both sides wait with ``Subscription.wait`` (blocking in zenoh, what the lockstep
    loop does) instead of ``recv`` with a timeout (a relay thread per subscription)."""
    rid, port = f"rtt-{uuid.uuid4().hex[:6]}", free_tcp_port()
    with Bus(rid, 1, 1, "ping", BusConfig.hub(port)) as bus:
        sub = bus.subscribe("2/1/mav/HIL_ACTUATOR_CONTROLS")
        receive = sub.wait if blocking else sub.recv
        child = spawn("echo", rid, str(port), str(int(blocking)))
        try:
            bus.wait_for_peer("echo", timeout=30)
            bus.wait_for_subscriber("HIL_ACTUATOR_CONTROLS")
            msg = actuators(0)
            samples = []
            for k in range(n + 200):
                msg.time_usec = k
                t0 = time.perf_counter()
                bus.publish(msg)
                reply = receive(timeout=5)
                samples.append(time.perf_counter() - t0)
                assert reply is not None and reply.time_usec == k
            msg.time_usec = -1 & 0xFFFFFFFFFFFFFFFF  # tells the echo to stop
            bus.publish(msg)
        finally:
            child.wait(30)
    samples = samples[200:]
    return percentile(samples, 0.5) * 1e6, percentile(samples, 0.99) * 1e6


def child_echo(rid, port, blocking="0"):
    with Bus(rid, 2, 1, "echo", BusConfig.member(int(port))) as bus:
        sub = bus.subscribe("1/1/mav/HIL_ACTUATOR_CONTROLS")
        receive = sub.wait if blocking == "1" else sub.recv
        while (msg := receive(timeout=30)) is not None:
            if msg.time_usec == 0xFFFFFFFFFFFFFFFF:
                break
            bus.publish(msg)  # decoded, then packed again as this process: what a shell does
    return 0


def raw_config(listen=(), connect=(), lowlatency=False) -> zenoh.Config:
    conf = zenoh.Config()
    if lowlatency:  # as the bus's lockstep line (helisitl.transport.bus module doc)
        conf.insert_json5("transport/unicast/lowlatency", "true")
        conf.insert_json5("transport/unicast/qos/enabled", "false")
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def bench_latency_raw(n: int, size: int, lowlatency: bool = False, cpu: str = "") -> tuple[float, float]:
    """p50 and p99 (us) of ``n`` raw ping-pongs of ``size`` bytes with a child process that echoes;
    ``lowlatency``: zenoh's low-latency transport at both ends; ``cpu``: both confined to that CPU (the
    caller's threads must start after, see :func:`bench_latency_line`)."""
    port = free_tcp_port()
    with zenoh.open(raw_config(listen=[loopback(port)], lowlatency=lowlatency)) as session:
        sub = session.declare_subscriber("rawpp/pong", zenoh.handlers.FifoChannel(256))
        pub = session.declare_publisher("rawpp/ping", express=True)
        child = spawn("raw_echo", str(port), "lowlatency" if lowlatency else "", cpu)
        try:
            while not pub.matching_status.matching:
                time.sleep(0.01)
            payload = bytes(size)
            samples = []
            for _ in range(n + 200):
                t0 = time.perf_counter()
                pub.put(payload)
                sub.recv()
                samples.append(time.perf_counter() - t0)
            pub.put(b"stop")
        finally:
            child.wait(30)
    samples = samples[200:]
    return percentile(samples, 0.5) * 1e6, percentile(samples, 0.99) * 1e6


def child_raw_echo(port, transport="", cpu=""):
    _pin(cpu)
    with zenoh.open(raw_config(connect=[loopback(int(port))], lowlatency=transport == "lowlatency")) as session:
        sub = session.declare_subscriber("rawpp/ping", zenoh.handlers.FifoChannel(256))
        pub = session.declare_publisher("rawpp/pong", express=True)
        while True:
            payload = sub.recv().payload.to_bytes()
            if payload == b"stop":
                break
            pub.put(payload)
    return 0


# -- 3. recorder ------------------------------------------------------------------------


def bench_recorder(steps: int, rate: float, extra: bool, tmp: Path) -> dict:
    rid, port = f"recb-{uuid.uuid4().hex[:6]}", free_tcp_port()
    out = tmp / f"{rid}.mcap"
    with Bus(rid, 1, 1, "feeder", BusConfig.hub(port)) as bus:
        rec = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "helisitl.logs.logcli",
                "record",
                "--run-id",
                rid,
                "--out",
                str(out),
                "--connect",
                loopback(port),
            ],
            cwd=REPO,
            env=dict(os.environ, PYTHONPATH=str(REPO)),
            stderr=subprocess.DEVNULL,
        )
        try:
            bus.wait_for_peer("recorder", timeout=30)
            mixes = [step_mix(k, extra) for k in range(min(steps, 1000))]
            cpu0, t0 = cpu_seconds(rec.pid), time.monotonic()
            published = 0
            for k in range(steps):
                delay = t0 + k / rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                for msg in mixes[k % len(mixes)]:
                    msg.time_usec = k * 1000
                    bus.publish(msg)
                    published += 1
            wall = time.monotonic() - t0
            # wait until the recorder has written everything (it flushes every second)
            deadline = time.monotonic() + 60
            while sum(1 for _ in read_log(out, topics=("/raw/",), order="file")) < published:
                if time.monotonic() > deadline:
                    break
                time.sleep(0.25)
            cpu1, t1 = cpu_seconds(rec.pid), time.monotonic()
            rec.send_signal(signal.SIGINT)
            rec.wait(30)
        finally:
            rec.kill()
    recorded = sum(1 for _ in read_log(out, topics=("/raw/",), order="file"))
    return {
        "published": published,
        "recorded": recorded,
        "feed_rate": published / wall,
        "cpu_share": (cpu1 - cpu0) / (t1 - t0),
        "cpu_per_msg_us": 1e6 * (cpu1 - cpu0) / published,
        "bytes_per_sim_s": out.stat().st_size / (steps / 1000.0),
        "sim_s": steps / 1000.0,
        "steps_per_s": steps / wall,
    }


# -- 4. MCAP writers alone ------------------------------------------------------------


def bench_writers(n_steps: int, tmp: Path) -> list[str]:
    """CPU per frame to write its raw and JSON records, mcap vs foxglove-sdk (if installed)."""
    from helisitl.logs.recorder import _new_writer
    from helisitl.protocol.frames import FrameEncoder
    from helisitl.protocol.jsonform import layouts

    enc, table = FrameEncoder(1, 1), layouts()
    frames = [(m.get_type(), enc.pack(m)) for k in range(n_steps) for m in step_mix(k)]
    by_name = {layout.name: layout for layout in table.values()}
    texts = [by_name[name].to_json(by_name[name].unpack(f[10 : 10 + f[1]])).encode() for name, f in frames]
    lines = []
    with open(tmp / "mcap.mcap", "wb") as out:
        writer = _new_writer(out)
        channels = {
            name: (
                writer.register_channel(f"/raw/{name}", "mavlink2", 0),
                writer.register_channel(f"/mav/{name}", "json", writer.register_schema(name, "jsonschema", b"{}")),
            )
            for name in {n for n, _ in frames}
        }
        t0 = time.process_time()
        for i, ((name, frame), text) in enumerate(zip(frames, texts, strict=True)):
            raw, js = channels[name]
            writer.add_message(raw, i * 250_000, frame, 0)
            writer.add_message(js, i * 250_000, text, 0)
            if i % 4000 == 3999:
                writer.flush()
        writer.finish()
        cost = (time.process_time() - t0) / len(frames) * 1e6
    size = (tmp / "mcap.mcap").stat().st_size / len(frames)
    lines.append(f"mcap (recorder's settings): {cost:.1f} us CPU per frame (raw + JSON), {size:.0f} bytes/frame")
    try:
        import foxglove
    except ImportError:
        return lines + ["foxglove-sdk: not installed"]
    ctx = foxglove.Context()
    writer = foxglove.open_mcap(str(tmp / "fox.mcap"), allow_overwrite=True, context=ctx)
    empty = foxglove.Schema(name="", encoding="", data=b"")
    channels = {
        name: (
            foxglove.Channel(f"/raw/{name}", message_encoding="mavlink2", schema=empty, context=ctx),
            foxglove.Channel(
                f"/mav/{name}",
                message_encoding="json",
                schema=foxglove.Schema(name=name, encoding="jsonschema", data=b"{}"),
                context=ctx,
            ),
        )
        for name in {n for n, _ in frames}
    }
    t0 = time.process_time()
    for i, ((name, frame), text) in enumerate(zip(frames, texts, strict=True)):
        raw, js = channels[name]
        raw.log(frame, log_time=i * 250_000)
        js.log(text, log_time=i * 250_000)
        if i % 4000 == 3999:
            writer.flush()
    writer.close()
    cost = (time.process_time() - t0) / len(frames) * 1e6
    size = (tmp / "fox.mcap").stat().st_size / len(frames)
    return lines + [f"foxglove-sdk: {cost:.1f} us CPU per frame (raw + JSON), {size:.0f} bytes/frame"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--latency", action="store_true", help="only the round trips (section 2)")
    args = ap.parse_args()
    q = args.quick
    from importlib.metadata import version

    print(
        f"heli-sitl bus bench ({os.cpu_count()} CPUs, Python {sys.version.split()[0]}, "
        f"eclipse-zenoh {version('eclipse-zenoh')}, mcap {version('mcap')})"
    )

    if not args.latency:
        print("\n1. throughput, one process to another, every frame checked in order")
        for express in (False, True):
            print("  ", bench_throughput(50_000 if q else 200_000, express))

    print("\n2. round trip of one 93-byte frame (HIL_ACTUATOR_CONTROLS), two processes")
    n = 2000 if q else 10_000
    p50, p99 = bench_latency_bus(n)
    print(f"   Bus (publish -> recv -> decode -> publish -> recv): p50 {p50:.0f} us, p99 {p99:.0f} us  (n={n})")
    p50, p99 = bench_latency_bus(n, blocking=True)
    print(f"   Bus, blocking wait in zenoh (Subscription.wait):    p50 {p50:.0f} us, p99 {p99:.0f} us  (n={n})")
    p50, p99 = bench_latency_raw(n, 93)
    print(f"   raw zenoh ping-pong, blocking FIFO recv (floor):    p50 {p50:.0f} us, p99 {p99:.0f} us  (n={n})")

    if args.latency:
        return
    print("\n3. recorder process (heli-log record)")
    with tempfile.TemporaryDirectory() as tmp:
        r = bench_recorder(5000 if q else 10_000, 1000.0, False, Path(tmp))
        print(
            f"   4 frames/step at 1 kHz ({r['sim_s']:.0f} s simulated, real time): "
            f"CPU {100 * r['cpu_share']:.1f}% of one core, {r['cpu_per_msg_us']:.0f} us CPU/frame, "
            f"{r['bytes_per_sim_s'] / 1024:.0f} KiB per simulated second, "
            f"{r['recorded']}/{r['published']} frames recorded"
        )
        r = bench_recorder(9000 if q else 15_000, 3000.0, True, Path(tmp))
        print(
            f"   5 frames/step at 3000 steps/s target: fed {r['steps_per_s']:.0f} steps/s "
            f"({r['feed_rate']:,.0f} frames/s), recorder CPU {100 * r['cpu_share']:.0f}% of one core "
            f"({r['cpu_per_msg_us']:.0f} us/frame), {r['recorded']}/{r['published']} frames recorded"
        )

        print("\n4. MCAP writing alone, the lockstep mix (what the choice of writer is worth)")
        for line in bench_writers(2500 if q else 10_000, Path(tmp)):
            print("  ", line)


def bench_latency_line(n: int, size: int, cpu: int | None) -> tuple[float, float]:
    """The raw ping-pong as the lockstep line runs it: zenoh's low-latency transport, and both ends on
    CPU ``cpu`` (None: anywhere), each a fresh process (a CPU set reaches only threads started after it)."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    cpu_arg = "" if cpu is None else str(cpu)
    ping = subprocess.Popen([sys.executable, __file__, "raw_ping", str(n), str(size), cpu_arg],
                            cwd=REPO, env=env, stdout=subprocess.PIPE, text=True)  # fmt: skip
    out, _ = ping.communicate(timeout=120)
    p50, p99 = (float(v) for v in out.split())
    return p50, p99


def _pin(cpu: str) -> None:
    if cpu:
        os.sched_setaffinity(0, {int(cpu)})


def child_raw_ping(n, size, cpu):
    _pin(cpu)  # before this process's first zenoh session: its threads inherit it
    print(*bench_latency_raw(int(n), int(size), lowlatency=True, cpu=cpu))
    return 0


def child_main(argv):
    roles = {"flood": child_flood, "echo": child_echo, "raw_echo": child_raw_echo, "raw_ping": child_raw_ping}
    return roles[argv[0]](*argv[1:])


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] in ("flood", "echo", "raw_echo", "raw_ping"):
        sys.exit(child_main(sys.argv[1:]))
    main()
