"""Hostile frames at a flying vehicle, per kind and per message: fired, refused, crashes, detection times.

    .venv/bin/python bench/hostile.py [--frames 100000] [--seed 12] [--target bus|udp|both] [--rate 4000]

A hover on real processes (helisitl.run.testing.HeliRun: recorder, autopilot, simulator) gets the
frames of helisitl/run/hostile.py in groups: each broken kind, then the bad contents message by
message, so a crash is pinned on what caused it. After each group the processes are looked at; a
dead one is reported (its last output line), and after a crash or an effect the flight is started
again for the next group.

Figures per group:
    fired       frames sent (bus samples or UDP datagrams)
    dropped     drops counted by the receive path (on UDP a datagram can hold more than one frame, so a
                random or bit-flipped one may count twice) (bridge counters for UDP; the recorder's rx.* counts of the
                log for the bus, read at the end; one bus run's total)
    answers     replies to the group's frames seen from the vehicle: refused (a result other than
                accepted: COMMAND_ACK, MISSION_ACK, HELI_*_ACK) / accepted
    effect      what changed: disarmed, mode, simulated clock moved, bounds broken, or '-'
    crash       the process that died and why, with the wall time from the group's first frame to
                the death being seen (the supervision's detection time)
    detect ms   UDP: median wall ms from a broken datagram's send to the bridge counting it (sampled)
"""

from __future__ import annotations

import argparse
import socket
import statistics
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

from helisitl.logs.recorder import RECORDER_METADATA, read_log
from helisitl.protocol.constants import (
    HELI_RESULT_ACCEPTED,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_RESULT_ACCEPTED,
    MISSION_ACCEPTED,
)
from helisitl.run import hostile
from helisitl.run.testing import HeliRun, Options
from helisitl.testing.faults import _udp_socket
from helisitl.transport.bridge import start_bridge
from helisitl.transport.bus import Bus, BusConfig

ACKS = ("COMMAND_ACK", "MISSION_ACK", "HELI_BOUNDARY_ACK", "HELI_TRAJECTORY_ACK")
ACCEPTED = {"HELI_BOUNDARY_ACK": HELI_RESULT_ACCEPTED, "HELI_TRAJECTORY_ACK": HELI_RESULT_ACCEPTED}
HOVER_BOX = ((-1.0, 1.0), (-1.0, 1.0), (-11.0, -9.0))  # x, y, z (m, NED) the hover stays in


def groups(frames):
    """(label, frames): each broken kind, then bad contents per message name."""
    by = defaultdict(list)
    for f in frames:
        by[f.kind if f.broken else f"bad_content {f.name}"].append(f)
    order = [k for k in hostile.BROKEN_KINDS if k in by] + sorted(k for k in by if k.startswith("bad_content"))
    return [(k, by[k]) for k in order]


class Flight:
    """A hover with a hostile sender on the bus (and a bridge for UDP); restarted after a crash."""

    def __init__(self, directory: Path, target: str, n: int):
        self.run = HeliRun(f"hostile-{target}-{n}", directory, Options(scenario="hover", duration=3000)).open()
        self.run.fly_until(1.0)
        self.bus = Bus(self.run.run_id, *hostile.FOREIGN_KEYS[0], "hostile", BusConfig.member(self.run.port))
        self.bus.__enter__()
        self.answers = [self.bus.subscribe(f"1/*/mav/{name}", capacity=1 << 16) for name in ACKS]
        self.bridge = self.sock = None
        if target == "udp":
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.bind(("127.0.0.1", 0))
                port = s.getsockname()[1]
            self.bridge = start_bridge(self.bus, f"udpin:127.0.0.1:{port}")
            self.bridge.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
            self.sock = _udp_socket()
            self.sock.setblocking(False)
            self.address = ("127.0.0.1", port)
        time.sleep(1.0)  # the sender's direct links to every process (zenoh gossip) before the first frame

    def dead(self):
        for name, proc in self.run.children.items():
            code = proc.poll()
            if code is not None and not (name == "simulator" and code == 0):
                tail = self.run.output_tail(name, 3)
                return f"{name} exit {code}: {tail[-1].strip() if tail else ''}"[:110]
        return None

    def state(self):
        v = self.run.vehicle
        v.pump()
        beat = v.last.get("HEARTBEAT")
        pos = v.last.get("LOCAL_POSITION_NED")
        return (None if beat is None else bool(beat.base_mode & MAV_MODE_FLAG_SAFETY_ARMED),
                v.telemetry.mode(), v.time(), None if pos is None else (pos.x, pos.y, pos.z))  # fmt: skip

    def close(self):
        if self.bridge is not None:
            self.bridge.close()
            self.sock.close()
        self.bus.__exit__(None, None, None)
        self.run.close()


def fire(flight: Flight, frames, rate: float) -> dict:
    out = {"fired": 0, "crash": None, "detect_ms": []}
    c = flight.bridge.udp_counters if flight.bridge else None
    start = time.monotonic()
    for i, f in enumerate(frames):
        if i % 100 == 0:
            ahead = start + i / rate - time.monotonic()
            if ahead > 0:
                time.sleep(ahead)
            if i % 1000 == 0:
                flight.run.vehicle.pump()
                out["crash"] = flight.dead()
                if out["crash"]:
                    break
        if c is None:
            flight.bus.publish_frame(f.name, f.frame, sysid=f.key[0], compid=f.key[1])
        else:
            sample = i % 500 == 0 and f.broken
            if sample:  # time one datagram alone: wait until the bridge has nothing queued
                quiet, last = time.monotonic(), c.frames_ok + c.dropped
                while time.monotonic() - quiet < 0.005:
                    time.sleep(0.0005)
                    if c.frames_ok + c.dropped != last:
                        quiet, last = time.monotonic(), c.frames_ok + c.dropped
            before = c.frames_ok + c.dropped
            sent = time.monotonic()
            flight.sock.sendto(f.frame, flight.address)
            if sample:
                while c.frames_ok + c.dropped == before and time.monotonic() - sent < 1.0:
                    time.sleep(0.0001)
                out["detect_ms"].append((time.monotonic() - sent) * 1e3)
            while c is not None and i - (c.frames_ok + c.dropped - flight.base) > 100:
                time.sleep(0.0002)
        out["fired"] += 1
    deadline = time.monotonic() + 3.0
    while out["crash"] is None and time.monotonic() < deadline:
        flight.run.vehicle.pump()
        out["crash"] = flight.dead()
        time.sleep(0.05)
    out["wall_s"] = time.monotonic() - start
    return out


def answers(flight: Flight) -> Counter:
    seen = Counter()
    for sub in flight.answers:
        for msg in sub.drain():
            if msg.get_srcSystem() == 1:
                ok = msg.type == MISSION_ACCEPTED if msg.get_type() == "MISSION_ACK" else msg.result == ACCEPTED.get(
                    msg.get_type(), MAV_RESULT_ACCEPTED)  # fmt: skip
                seen["accepted" if ok else "refused"] += 1
    return seen


def bench(target: str, frames, rate: float, directory: Path) -> list[dict]:
    rows = []
    flight = None
    logs = []
    for label, group in groups(frames):
        if flight is None:
            flight = Flight(directory / f"{target}-{len(rows)}", target, len(rows))
            logs.append(flight.run.log_path)
        flight.base = 0
        if flight.bridge:
            c = flight.bridge.udp_counters
            flight.base = c.frames_ok + c.dropped
            drops0 = c.dropped
        before = flight.state()
        t0 = time.monotonic()
        result = fire(flight, group, rate)
        after = flight.state() if result["crash"] is None else before
        seen = answers(flight)
        effect = []
        if before[0] and after[0] is False:
            effect.append("disarmed")
        if after[1] != before[1]:
            effect.append(f"mode {after[1]}")
        if after[3] is not None and not all(lo <= v <= hi for v, (lo, hi) in zip(after[3], HOVER_BOX, strict=True)):
            effect.append("left the hover box")
        row = {"group": label, "fired": result["fired"], "answers": seen, "effect": ", ".join(effect) or "-",
               "crash": result["crash"], "crash_s": time.monotonic() - t0 if result["crash"] else None,
               "detect_ms": result["detect_ms"]}  # fmt: skip
        if flight.bridge:
            row["dropped"] = flight.bridge.udp_counters.dropped - drops0
        rows.append(row)
        print(_line(row), flush=True)
        if result["crash"] or effect:  # the next group starts from a clean hover: effects are its own
            flight.close()
            flight = None
    if flight is not None:
        flight.close()
    if target == "bus":
        totals = Counter()
        for path in logs:
            meta = read_log(path).metadata.get(RECORDER_METADATA, {})
            totals.update({k[3:]: int(v) for k, v in meta.items() if k.startswith("rx.") and v.isdigit()})
        print(f"bus: the recorder counted {totals['bad_crc'] + totals['bad_length'] + totals['unknown_id']} "
              f"broken frames of {sum(r['fired'] for r in rows if not r['group'].startswith('bad_content'))} "
              f"fired ({dict(totals)})")  # fmt: skip
    return rows


def _line(row) -> str:
    a = row["answers"]
    crash = f"{row['crash']} (seen after {row['crash_s']:.1f} s)" if row["crash"] else "-"
    dropped = row.get("dropped", "")
    det = f"{statistics.median(row['detect_ms']):.2f}" if row["detect_ms"] else ""
    return (f"{row['group']:<42} {row['fired']:>7} {dropped!s:>7} {a['refused']:>7}/{a['accepted']:<5} "
            f"{det:>6}  {row['effect']:<22} {crash}")  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=12)
    ap.add_argument("--target", choices=("bus", "udp", "both"), default="both")
    ap.add_argument("--rate", type=float, default=4000.0, help="frames per wall second at most")
    ap.add_argument("--dir", default="logs/bench-hostile")
    a = ap.parse_args(argv)
    t = time.perf_counter()
    frames = hostile.generate(a.frames, a.seed)
    print(f"generated {len(frames)} frames (seed {a.seed}) in {time.perf_counter() - t:.2f} s: "
          + ", ".join(f"{k} {v['frames']}" for k, v in hostile.tally(frames).items()))  # fmt: skip
    for target in ("bus", "udp") if a.target == "both" else (a.target,):
        print(f"\n== {target} ==\n{'group':<42} {'fired':>7} {'dropped':>7} {'refused/accepted':>13} "
              f"{'det ms':>6}  {'effect':<22} crash")  # fmt: skip
        rows = bench(target, frames, a.rate, Path(a.dir))
        crashes = [r for r in rows if r["crash"]]
        print(f"{target}: {sum(r['fired'] for r in rows)} frames fired, {len(crashes)} crashes"
              + (": " + "; ".join(f"{r['group']}: {r['crash']}" for r in crashes) if crashes else ""))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
