"""``heli-gcs``: the ground station on the command line (command names are a contract).

    heli-gcs [--connect URL] mission upload FILE | mission download [--out FILE] | mission clear
             mission start [--first N]
             boundary set AXIS --lower EXPR --upper EXPR [--at T] | boundary get [AXIS]
             trajectory set AXIS EXPR [--at T]
             arm | disarm | mode NAME | status | watch [--duration S] [--lines]
             vehicles [--listen S] [--json]     (every vehicle seen on the link, one line each)
             live --run-id ID [--live [HOST:]PORT] [--live-control]   (the Foxglove live view)

URL: ``zenoh[:RUN_ID[@ENDPOINT]]`` (the default: the bus of run ``default`` at
tcp/127.0.0.1:7447) or a mavutil string such as ``udpout:127.0.0.1:14550``. Angles are in degrees,
times in simulated seconds. ``--sysid N`` addresses system N only (its autopilot, its simulator's clock);
``vehicles`` lists every system whose autopilot beats on the link (a fleet: :mod:`gcs.fleet`).
Exit status: 0 only when the vehicle accepted; 1 refused; 2 bad usage or file; 3 no answer (timed out).
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from helisitl.protocol.constants import EXIT_OK, EXIT_REFUSED, EXIT_TIMEOUT, EXIT_USAGE


def _vehicle(a, extra=()):
    from .vehicle import Vehicle

    return Vehicle.connect(a.connect, target_system=a.sysid, extra=extra)


def _wait_link(v, a) -> None:
    v.wait_heartbeat(timeout_sim=a.timeout)


def cmd_mission(a, v) -> int:
    from . import missionfile

    if a.action == "upload":
        items = missionfile.load(a.file)
        v.mission.upload(items, timeout_sim=a.timeout)
        print(f"mission upload: {len(items)} items accepted")
    elif a.action == "download":
        items = v.mission.download(timeout_sim=a.timeout)
        for seq, it in enumerate(items):
            print(f"{seq:3d} {it.describe()}")
        if a.out:
            if a.out.endswith((".toml", ".yaml", ".yml")):
                text = missionfile.to_toml(items)
                with open(a.out, "w") as f:
                    f.write(text)
            else:
                missionfile.save_qgc(items, a.out)
            print(f"mission download: {len(items)} items written to {a.out}")
        else:
            print(f"mission download: {len(items)} items")
    elif a.action == "clear":
        v.mission.clear(timeout_sim=a.timeout)
        print("mission clear: accepted")
    elif a.action == "start":
        v.mission.start(a.first)
        print(f"mission start: accepted, from item {a.first}")
    return EXIT_OK


def cmd_boundary(a, v) -> int:
    from helisitl.protocol.constants import AXIS_NAMES

    from .commands import ANGLE_AXES, axis_index

    if a.action == "set":
        index = axis_index(a.axis)
        v.boundaries.set(index, a.lower, a.upper, at=a.at, timeout_sim=a.timeout)
        when = "now" if a.at is None else f"at t={a.at:g} s"
        print(f"boundary {AXIS_NAMES[index]}: accepted, in force {when}")
        return EXIT_OK
    bounds = v.boundaries.get(a.axis, timeout_sim=a.timeout)
    for name, (lower, upper) in bounds.items():
        scale = math.pi / 180 if AXIS_NAMES.index(name) in ANGLE_AXES else 1.0
        unit = "deg" if scale != 1.0 else "m"
        print(f"{name:<6} lower {lower.text(scale)}   upper {upper.text(scale)}   ({unit})")
    return EXIT_OK


def cmd_trajectory(a, v) -> int:
    from helisitl.protocol.constants import AXIS_NAMES

    from .commands import axis_index

    index = axis_index(a.axis)
    v.trajectory.set(index, a.expr, at=a.at, timeout_sim=a.timeout)
    print(f"trajectory {AXIS_NAMES[index]}: accepted")
    return EXIT_OK


def cmd_action(a, v) -> int:
    if a.command == "arm":
        v.action.arm()
    elif a.command == "disarm":
        v.action.disarm()
    else:
        v.action.set_mode(a.name)
    print(f"{a.command}{' ' + a.name if a.command == 'mode' else ''}: accepted")
    return EXIT_OK


def _status(v, a) -> str:
    v.wait_until(lambda x: "HEARTBEAT" in x.last and "LOCAL_POSITION_NED" in x.last, a.timeout, "telemetry")
    try:  # the simulator's clock (50 Hz): without it the line says t=?
        v.wait_until(lambda x: x.time() is not None, 1.0, "simulated clock")
    except Exception:  # noqa: BLE001 - TimedOut: no simulator
        pass
    if v.telemetry.armed() and v.telemetry.mode() != "standby":
        try:  # the controller's stream says the tracking errors and the margins; only while flying
            v.wait_until(lambda x: "HELI_CTRL_POS" in x.last, 1.0, "controller state")
        except Exception:  # noqa: BLE001 - TimedOut: print the line without them
            pass
    return v.telemetry.status_line()


def cmd_status(a, v) -> int:
    print(_status(v, a))
    return EXIT_OK


def cmd_watch(a, v) -> int:
    """On a terminal the dashboard (gcs.dashboard_view); otherwise, or with --lines, status lines once per
    simulated second with the vehicle's messages between them."""
    if sys.stdout.isatty() and not getattr(a, "lines", False):
        from .dashboard_view import run

        run(v, a.duration)
        return EXIT_OK
    print(_status(v, a), flush=True)
    start = v.time() or 0.0
    next_line = start + a.period
    # counted, not indexed: ``v.texts`` keeps the newest 500, so its length stops growing
    seen_texts, seen_reached = v.texts_received, len(v.reached)
    try:
        while a.duration is None or (v.time() or 0.0) - start < a.duration:
            v.pump()
            reached = v.reached
            for text in v.new_texts(seen_texts):
                print(f"  [{v.time() or 0:.2f}s] {text}", flush=True)
            for seq in reached[seen_reached:]:
                print(f"  [{v.time() or 0:.2f}s] MISSION_ITEM_REACHED {seq}", flush=True)
            seen_texts, seen_reached = v.texts_received, len(reached)
            if (v.time() or 0.0) >= next_line:
                print(v.telemetry.status_line(), flush=True)
                next_line += a.period
            time.sleep(0.01)
    except KeyboardInterrupt:
        pass
    return EXIT_OK


def _vehicle_line(row: dict) -> str:
    armed = {None: "?", True: "armed", False: "disarmed"}[row["armed"]]
    pos = "?" if row["position"] is None else "({:.2f}, {:.2f}, {:.2f}) m".format(*row["position"])
    t = "?" if row["time"] is None else f"{row['time']:.2f}s"
    return f"vehicle {row['sysid']:3d}  t={t:<9} mode {row['mode'] or '?':<10} {armed:<8} pos {pos}"


def cmd_vehicles(a) -> int:
    """The vehicles whose autopilot HEARTBEATs come within ``--listen`` wall seconds, each with its mode, armed
    state and position (waited for up to ``--timeout`` simulated s); exit 3 when none was heard."""
    import json

    from .fleet import Fleet

    with Fleet.connect(a.connect) as fleet:
        deadline = time.monotonic() + a.listen
        while time.monotonic() < deadline:
            fleet.poll()
            time.sleep(0.05)
        rows = []
        for sysid in fleet.sysids():
            v = fleet.vehicle(sysid)
            try:
                v.wait_until(lambda x: "LOCAL_POSITION_NED" in x.last and x.time() is not None, a.timeout,
                             "telemetry")  # fmt: skip
            except Exception:  # noqa: BLE001 - TimedOut: the line says what is not known
                pass
            fleet.poll()
            rows.append(fleet.summary(sysid))
    if a.json:
        print(json.dumps(rows))
    else:
        for row in rows:
            print(_vehicle_line(row))
        if not rows:
            print(f"heli-gcs vehicles: no autopilot HEARTBEAT within {a.listen:g} s", file=sys.stderr)
    return EXIT_OK if rows else EXIT_TIMEOUT


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="heli-gcs", description="ground station for heli-sitl (MAVLink)")
    ap.add_argument(
        "--connect",
        default="zenoh",
        metavar="URL",
        help="zenoh[:RUN_ID[@ENDPOINT]] (default) or a mavutil string, e.g. udpout:127.0.0.1:14550",
    )
    ap.add_argument("--sysid", type=int, default=1, help="the vehicle's system id")
    ap.add_argument("--timeout", type=float, default=10.0, help="simulated seconds to wait for each answer")
    sub = ap.add_subparsers(dest="command", required=True)

    mission = sub.add_parser("mission", help="upload, download, clear or start the mission")
    msub = mission.add_subparsers(dest="action", required=True)
    up = msub.add_parser("upload", help="upload a QGC WPL 110 or TOML mission file")
    up.add_argument("file")
    down = msub.add_parser("download", help="print the mission (and save it with --out)")
    down.add_argument("--out", help="write a QGC WPL 110 file (or .toml)")
    msub.add_parser("clear", help="clear the mission")
    start = msub.add_parser("start", help="MAV_CMD_MISSION_START: fly the mission (mode mission)")
    start.add_argument("--first", type=int, default=0)
    mission.set_defaults(func=cmd_mission)

    boundary = sub.add_parser("boundary", help="set or read the safety boundaries")
    bsub = boundary.add_subparsers(dest="action", required=True)
    bset = bsub.add_parser("set", help="new bounds of one axis (X, Y, Z in m; phi, theta, psi in deg)")
    bset.add_argument("axis")
    bset.add_argument("--lower", required=True, help="signal text, e.g. '3 + 0.6*cos(0.02*t)'")
    bset.add_argument("--upper", required=True)
    bset.add_argument("--at", type=float, help="activation time, simulated s (default: now)")
    bget = bsub.add_parser("get", help="the bounds in force")
    bget.add_argument("axis", nargs="?")
    boundary.set_defaults(func=cmd_boundary)

    traj = sub.add_parser("trajectory", help="set the desired trajectory of one axis")
    tsub = traj.add_subparsers(dest="action", required=True)
    tset = tsub.add_parser("set")
    tset.add_argument("axis", help="X, Y, Z (m) or psi (deg)")
    tset.add_argument("expr", help="signal text, e.g. '10 + 2*sin(0.2*t)'")
    tset.add_argument("--at", type=float, help="activation time, simulated s (default: now)")
    traj.set_defaults(func=cmd_trajectory)

    for name in ("arm", "disarm"):
        sub.add_parser(name, help=f"{name} the vehicle").set_defaults(func=cmd_action)
    mode = sub.add_parser("mode", help="standby, trajectory, hold or mission")
    mode.add_argument("name")
    mode.set_defaults(func=cmd_action)
    sub.add_parser("status", help="one line: time, mode, position, errors, margins").set_defaults(func=cmd_status)
    watch = sub.add_parser("watch", help="the dashboard on a terminal; else status lines and the vehicle's messages")
    watch.add_argument("--lines", action="store_true", help="status lines even on a terminal")
    watch.add_argument("--period", type=float, default=1.0, help="simulated seconds between status lines")
    watch.add_argument("--duration", type=float, help="stop after this many simulated seconds")
    watch.set_defaults(func=cmd_watch)
    vehicles = sub.add_parser("vehicles", help="every vehicle seen: mode, armed, position (one line each)")
    vehicles.add_argument("--listen", type=float, default=2.5, help="wall seconds to collect HEARTBEATs (1 Hz)")
    vehicles.add_argument("--json", action="store_true", help="one JSON list of {sysid, mode, armed, position, time}")
    vehicles.set_defaults(func=cmd_vehicles)
    live = sub.add_parser("live", add_help=False, help="serve the run to the Foxglove app (heli-gcs live --help)")
    live.add_argument("live_args", nargs=argparse.REMAINDER)
    return ap


def main(argv=None) -> int:
    known, rest = build_parser().parse_known_args(argv)
    if known.command == "live":  # a server of its own, with the bus's options (gcs.live.process)
        from .live.process import main as live_main

        return live_main(["--sysid", str(known.sysid), *known.live_args, *rest])
    a = build_parser().parse_args(argv)
    if a.command == "vehicles":  # a fleet's view, not one vehicle's
        try:
            return cmd_vehicles(a)
        except (ValueError, OSError) as exc:
            print(f"heli-gcs: {exc}", file=sys.stderr)
            return EXIT_USAGE
        except KeyboardInterrupt:
            return 130
    from helisitl.core.signals import SignalError

    from .errors import Refused, TimedOut
    from .missionfile import MissionFileError

    extra = ("HELI_CTRL_POS",) if a.command in ("status", "watch") else ()
    try:
        if a.command == "mission" and a.action == "upload":
            from . import missionfile

            missionfile.load(a.file)  # a bad file fails before anything is sent
        v = _vehicle(a, extra)
    except (MissionFileError, ValueError, OSError) as exc:
        print(f"heli-gcs: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        _wait_link(v, a)
        return a.func(a, v)
    except Refused as exc:
        print(f"heli-gcs: {exc}", file=sys.stderr)
        return EXIT_REFUSED
    except TimedOut as exc:
        print(f"heli-gcs: {exc}", file=sys.stderr)
        return EXIT_TIMEOUT
    except (MissionFileError, SignalError, ValueError) as exc:
        print(f"heli-gcs: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130
    finally:
        v.close()


if __name__ == "__main__":
    sys.exit(main())
