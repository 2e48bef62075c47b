"""Where one lockstep step's time goes, per process (simulator, autopilot, recorder).

    .venv/bin/python bench/profile_step.py [--duration 10] [--no-profile]

Runs the paper scenario as separate processes (recorder on) with each child under cProfile,
then sorts each process's own time (``tottime``) into categories: zenoh hand-offs (put,
blocking and polling receives, the inbox thread), MAVLink encode, decode, the compiled step
(numba dispatchers), telemetry, the rest. Per control frame, in microseconds of CPU, beside
the wall time per frame. cProfile inflates Python-level costs (roughly 1.3-2x) but not the
native ones, so read the split, not the absolute numbers; ``--no-profile`` gives the wall
time per frame without the profiler.
"""

import argparse
import json
import os
import pstats
import re
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from helisitl.protocol.constants import GCS_COMPID, GCS_SYSID  # noqa: E402
from helisitl.run import scenario  # noqa: E402
from helisitl.transport import bus as busmod  # noqa: E402

CATEGORIES = (  # first match wins: (category, predicate over (file, function name))
    ("blocked in receive (waiting for the peer)", lambda f, n: n in ("recv", "get") and "~" in f),
    (
        "zenoh hand-off",
        lambda f, n: (
            ("zenoh" in f)
            or n in ("put", "recv", "try_recv", "get", "get_nowait", "_pump", "put_nowait", "acquire", "wait")
            or "queue" in f
            or "threading.py" in f
        ),
    ),
    (
        "encode",
        lambda f, n: (
            n
            in (
                "pack",
                "_encode",
                "encode",
                "_advance_signing_clock",
                "repack_as_source",
                "accumulate",
                "x25crc",
                "pack_into",
            )
            or n.endswith("_encode")
            or "codec" in f
            or ("mavcrc" in f)
        ),
    ),
    (
        "decode",
        lambda f, n: (
            n
            in (
                "decode",
                "_decode_checked",
                "_flags_ok",
                "frame_length",
                "message_id",
                "unpack",
                "unpack_from",
                "validate",
                "decode_datagram",
                "_crc16",
            )
            or "frames.py" in f
        ),
    ),
    (
        "compiled step",
        lambda f, n: (
            "dispatcher" in f
            or "numba" in f
            or n
            in (
                "step_into",
                "truth_into",
                "run_step",
                "state_to_odometry",
                "round_float32",
                "odometry_to_state",
                "normalise_command",
                "denormalise_command",
                "evaluate_references",
                "lost",
                "measure",
            )
        ),
    ),
    (
        "telemetry",
        lambda f, n: n in ("_telemetry", "_heartbeat", "_global", "_int16", "_housekeeping", "_mission_current"),
    ),
    (
        "recorder (mcap/json)",
        lambda f, n: "mcap" in f or "json" in f or "recorder" in f or "jsonform" in f or "zstd" in f or "lz4" in f,
    ),
)


TARGETS = {
    "simulator.process": "Simulator.run",
    "autopilot.process": "Autopilot.run",
    "helisitl.logs.logcli": "recorder.record",
}
PROFILED = """
import cProfile, functools, sys, importlib
mod = importlib.import_module("{module}")
owner_name, attr = "{target}".split(".")
owner = getattr(mod, owner_name)
inner = getattr(owner, attr)
@functools.wraps(inner)
def profiled(*args, **kw):
    prof = cProfile.Profile()
    prof.enable()
    try:
        return inner(*args, **kw)
    finally:
        prof.disable()
        prof.dump_stats("{out}")
setattr(owner, attr, profiled)
sys.exit(mod.main(sys.argv[1:]))
"""


def _method(name: str) -> str:
    quoted = re.search(r"'([^']+)'", name)
    return quoted.group(1) if quoted else name


def categorise(path: str) -> dict:
    stats = pstats.Stats(path)
    out = dict.fromkeys([c for c, _ in CATEGORIES] + ["other Python"], 0.0)
    for (file, _line, name), (_cc, _nc, tottime, _ct, _callers) in stats.stats.items():
        if "poll" in name or "sleep" in name or "select" in name:
            continue  # idle waiting, not work
        method = _method(name)
        for cat, pred in CATEGORIES:
            if pred(file, method):
                out[cat] += tottime
                break
        else:
            out["other Python"] += tottime
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--no-profile", action="store_true")
    ap.add_argument("--json", metavar="PATH")
    a = ap.parse_args()
    sc = scenario.load(a.scenario)
    every = getattr(sc, "control_every", 1)
    frames = int(round(a.duration / sc.dt)) // every
    tmp = Path(tempfile.mkdtemp(prefix="heli-prof-"))
    run_id, port = f"prof-{uuid.uuid4().hex[:6]}", busmod.free_tcp_port()
    member = ["--run-id", run_id, *busmod.BusConfig.member(port).to_args()]
    env = dict(os.environ, PYTHONPATH=str(REPO))

    def child(name, module, *args):
        if a.no_profile:
            cmd = ["-m", module]
        else:  # profile the loop only (start-up, imports and numba's cache loading are not per frame)
            cmd = ["-c", PROFILED.format(module=module, target=TARGETS[module], out=str(tmp / f"{name}.prof"))]
        return subprocess.Popen(
            [sys.executable, *cmd, *args, *member],
            cwd=REPO,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )

    from gcs import Vehicle
    from gcs.transport import BusTransport

    with busmod.Bus(run_id, GCS_SYSID, GCS_COMPID, "bench", busmod.BusConfig.hub(port)) as bus:
        rec = child("recorder", "helisitl.logs.logcli", "record", "--out", str(tmp / "run.mcap"))
        busmod_wait = bus.wait_for_peer("recorder", timeout=60)
        assert busmod_wait is not None
        ap_proc = child("autopilot", "autopilot.process", "--scenario", a.scenario, "--scenario-trajectory")
        with Vehicle(BusTransport(bus)) as vehicle:
            vehicle.wait_heartbeat(60)
            vehicle.action.arm()
            vehicle.action.set_mode("trajectory")
        t0 = time.monotonic()
        sim = child("simulator", "simulator.process", "--scenario", a.scenario, "--duration", str(a.duration))
        out, err = sim.communicate(timeout=600)
        wall = time.monotonic() - t0
        for p in (ap_proc, rec):
            p.send_signal(2)
            p.wait(60)
    if sim.returncode != 0:
        sys.exit(f"simulator failed: {err}")
    print(f"simulator: {out.strip()}")
    counters = {k: float(v) for v, k in (item.split() for item in out.split(":", 1)[1].split(","))}
    result = {
        "frames": frames,
        "plant_steps_per_frame": every,
        "sim_wall_s": counters["wall_s"],
        "wall_us_per_frame": 1e6 * counters["wall_s"] / frames,
        "launcher_wall_s": round(wall, 2),
        "profiled": not a.no_profile,
        "uptime": os.getloadavg(),
    }
    print(
        f"{frames} frames ({every} plant steps each), simulator loop {counters['wall_s']:.2f} s wall: "
        f"{result['wall_us_per_frame']:.0f} us per frame; load {os.getloadavg()}"
    )
    if not a.no_profile:
        print("(blocked in receive = waiting for the other process: the round trip; the rest is work)")
        for name in ("simulator", "autopilot", "recorder"):
            cats = categorise(str(tmp / f"{name}.prof"))
            result[name] = {k: round(1e6 * v / frames, 1) for k, v in cats.items()}
            total = sum(result[name].values())
            print(
                f"{name:10s} total {total:7.1f} us/frame: " + ", ".join(f"{k} {v:.1f}" for k, v in result[name].items())
            )
    if a.json:
        Path(a.json).write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
