"""What MAVLink 2 signing on the bus costs per frame (``heli-sitl run --bus-signing``).

    .venv/bin/python bench/bus_signing.py [--frames 20000]

Prints, for the two lockstep messages (ODOMETRY from the simulator, HIL_ACTUATOR_CONTROLS from the
autopilot), the CPU per frame of packing (FastPacker) and of reading (FastReader) unsigned, and of the
same with signing (helisitl.transport.bus.FrameSigner) and checking (signature and replay, the bus's
signed reader); then the median round trip of one frame between two buses of this process over
loopback zenoh, unsigned and signed. A lockstep control frame carries one of each message plus a few
others, so the added cost per frame is about twice the sign + check figure.
"""

import argparse
import dataclasses
import statistics
import time
import uuid

from helisitl.protocol import dialect
from helisitl.protocol.frames import FastReader, FrameEncoder, LinkCounters
from helisitl.transport import bus as busmod
from helisitl.transport.subscriptions import SignedReader

KEY = bytes(range(32))


def per_frame_us(fn, n: int) -> float:
    t0 = time.process_time()
    for _ in range(n):
        fn()
    return (time.process_time() - t0) / n * 1e6


def wire_values(name: str) -> list:
    mod = dialect.load()
    msg = {
        "ODOMETRY": lambda: mod.MAVLink_odometry_message(
            1, 1, 2, 1.0, 2.0, -10.0, [1, 0, 0, 0], 0.1, 0.2, 0.3, 0.01, 0.02, 0.03, [0] * 21, [0] * 21
        ),  # fmt: skip
        "HIL_ACTUATOR_CONTROLS": lambda: mod.MAVLink_hil_actuator_controls_message(1, [0.5] * 16, 1, 0),
    }[name]()
    return list(FastReader(name, LinkCounters()).read(FrameEncoder(1, 1).pack(msg)))


def codec_row(name: str, n: int) -> tuple[float, ...]:
    """(pack, pack + sign, read, check + read) us per frame of message ``name``."""
    values = wire_values(name)
    pack = FrameEncoder(1, 1).packer(name).pack
    signer = busmod.FrameSigner(KEY)
    plain = pack(values)
    reader = FastReader(name, LinkCounters())
    t_pack = per_frame_us(lambda: pack(values), n)
    t_sign = per_frame_us(lambda: signer.sign(pack(values)), n)
    t_read = per_frame_us(lambda: reader.read(plain), n)
    frames = iter([signer.sign(pack(values)) for _ in range(n)])  # fresh stamps: a replay would be refused
    checker = SignedReader(name, LinkCounters(), KEY)
    t_check = per_frame_us(lambda: checker.read(next(frames)), n)
    assert checker.counters.frames_ok == n, checker.counters
    return t_pack, t_sign, t_read, t_check


def codec(n: int) -> None:
    print(f"CPU per frame, {n} frames each (us)")
    print(f"{'message':<24}{'pack':>8}{'+ sign':>8}{'read':>8}{'check+read':>12}{'added':>8}")
    for name in ("ODOMETRY", "HIL_ACTUATOR_CONTROLS"):
        t_pack, t_sign, t_read, t_check = codec_row(name, n)
        added = (t_sign - t_pack) + (t_check - t_read)
        print(f"{name:<24}{t_pack:8.2f}{t_sign:8.2f}{t_read:8.2f}{t_check:12.2f}{added:8.2f}")


def round_trip(n: int, key: bytes | None) -> float:
    rid, port = f"sgb-{uuid.uuid4().hex[:8]}", busmod.free_tcp_port()
    hub = dataclasses.replace(busmod.BusConfig.hub(port), signing_key=key)
    member = dataclasses.replace(busmod.BusConfig.member(port), signing_key=key)
    with busmod.Bus(rid, 1, 220, "sim", hub) as a, busmod.Bus(rid, 1, 1, "autopilot", member) as b:
        a.wait_for_peer("autopilot", timeout=10)
        to_b, to_a = b.subscribe_values("ODOMETRY"), a.subscribe_values("HIL_ACTUATOR_CONTROLS")
        a.wait_for_subscriber("ODOMETRY")
        b.wait_for_subscriber("HIL_ACTUATOR_CONTROLS")
        put_a, pack_a = a.frame_publisher("ODOMETRY"), a.packer("ODOMETRY")
        put_b, pack_b = b.frame_publisher("HIL_ACTUATOR_CONTROLS"), b.packer("HIL_ACTUATOR_CONTROLS")
        odo, cmd = wire_values("ODOMETRY"), wire_values("HIL_ACTUATOR_CONTROLS")
        times = []
        for k in range(n):
            odo[0] = cmd[0] = k + 1
            t0 = time.perf_counter()
            put_a(pack_a(odo))
            if to_b.wait(2.0) is None:  # b answers in this same thread: one process, two sessions
                continue
            put_b(pack_b(cmd))
            if to_a.wait(2.0) is not None:
                times.append(time.perf_counter() - t0)
        refused = to_b.counters.bad_signature + to_a.counters.bad_signature
    assert refused == 0 and len(times) > 0.9 * n, (refused, len(times))
    return statistics.median(times) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20000)
    ap.add_argument("--round-trips", type=int, default=2000)
    a = ap.parse_args()
    codec(a.frames)
    plain, signed = round_trip(a.round_trips, None), round_trip(a.round_trips, KEY)
    print(f"round trip ODOMETRY -> HIL_ACTUATOR_CONTROLS over loopback zenoh, median of {a.round_trips}: "
          f"unsigned {plain:.0f} us, signed {signed:.0f} us")  # fmt: skip


if __name__ == "__main__":
    main()
