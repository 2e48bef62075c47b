"""``heli-sitl``: fly a scenario and print its metrics (command names are a contract).

heli-sitl run --scenario paper --in-process [--duration S] [--seed N] [--metrics-json PATH]
heli-sitl run --scenario paper --in-process --ablations      # Table 3: proposed, no FLS/HODO/SPA
heli-sitl run --scenario FILE.toml --set h12=3 --set use_fls=false ...
heli-sitl run --scenario paper --controller ndo                # any name of autopilot/registry.py,
heli-sitl run --scenario paper --controller heli_lqr:LQR       # an installed one, or package.module:attribute
heli-sitl controllers                                          # what can be flown, with its parameters
heli-sitl compare --scenario paper [--seeds N]                 # every controller: Table 3 / Figure 17
heli-sitl montecarlo --scenario paper --seeds 1000 [--vary mass_factor=0.9:1.1 ...]
heli-sitl router [--listen tcp/HOST:PORT] [--bus-auth-dictionary FILE]   # a run across hosts
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from autopilot import plugins
from autopilot.laws import registry
from helisitl.analysis import metrics
from helisitl.analysis.metrics import summary  # noqa: F401 - heli-sitl's table, also heli-log's
from helisitl.transport.live.feed import parse_rate

from .options import ABLATIONS, parse_overrides, parse_seeds, parse_value  # noqa: F401 - importable from here too
from .scenario import ScenarioError, check_duration


def _progress_bar(total: float, label: str):
    from tqdm import tqdm

    bar = tqdm(total=round(total, 3), unit="sim s", desc=label, leave=False, file=sys.stderr, disable=None,
               bar_format="{desc} {bar} {n:.0f}/{total:.0f} sim s [{elapsed}, x{rate_fmt}]")  # fmt: skip

    def update(t):
        bar.update(round(t - bar.n, 3))

    return bar, update


def _live_rate(text: str) -> str:
    """``--live-rate`` checked here (a clear error at once), handed to heli-gcs live as written."""
    try:
        parse_rate(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def live_args(a) -> list[str] | None:
    """The ``heli-gcs live`` arguments of ``--live`` (None without it)."""
    if getattr(a, "live", None) is None:
        return None
    return ["--live", a.live, *(["--live-control"] if a.live_control else []),
            *(["--live-insecure"] if a.live_insecure else []),
            *(["--live-rate", a.live_rate] if a.live_rate is not None else [])]  # fmt: skip


def udp_signing_key(a) -> bytes | None:
    """The UDP bridge's MAVLink 2 signing key from ``--udp-key-file`` (64 hex digits, 32 raw bytes or a
    passphrase) or ``--udp-passphrase`` (SHA-256 of it, as MAVProxy's ``signing setup``); None: unsigned."""
    from helisitl.transport.bridge import signing_key

    if a.udp_key_file and a.udp_passphrase:
        raise argparse.ArgumentTypeError("give --udp-key-file or --udp-passphrase, not both")
    if a.udp_passphrase:
        return signing_key(a.udp_passphrase)
    if not a.udp_key_file:
        return None
    try:
        data = Path(a.udp_key_file).read_bytes()
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"--udp-key-file: {exc}") from None
    if len(data) == 32:
        return data
    text = data.decode("utf-8", errors="strict").strip() if data.strip() else ""
    if not text:
        raise argparse.ArgumentTypeError(f"--udp-key-file {a.udp_key_file}: empty")
    return signing_key(text)


def run_in_process(sc, duration, seed, label, quiet=False, log_path=None) -> dict:
    """The metrics of one in-process run; with ``log_path`` its MCAP log too (the recorder's channels,
    a user's controller's signals among them)."""
    from . import inprocess

    bar, update = _progress_bar(duration, label) if not quiet else (None, None)
    try:
        log = inprocess.run(sc, duration=duration, seed=seed, progress=update)
    finally:
        if bar is not None:
            bar.close()
    if log.controller_faults:  # a user's controller's held frames (autopilot.plugins), not a metric
        print("controller faults: " + ", ".join(f"{n} {k}" for k, n in sorted(log.controller_faults.items())))
    if log_path is not None:
        from helisitl.logs import logwrite

        meta = logwrite.runlog_metadata(sc, seed=seed, duration=duration, controller=sc.controller_name)
        written = logwrite.write_runlog(log, log_path, meta, sc.gains.thrust_fullscale, sc.gains.torque_fullscale)
        print(f"log: {written}")
    return metrics.compute(inprocess.series_from_runlog(log))


def run_ablations(sc, duration: float, seed: int, a) -> int:
    """Table 3: fly the four variants in-process, write one MCAP log each (the recorder's channels,
    helisitl.logs.logwrite) into a directory (``--log DIR``, default logs/ablations-<scenario>-<id>/)
    and put ``heli-log report`` (report.md, Figure 17) there. The logs are written by worker
    processes while the next variant flies: pymavlink packing and JSON cost ~40 s per 180 s run."""
    import multiprocessing
    import os
    import uuid
    from concurrent.futures import ProcessPoolExecutor

    from helisitl.logs import logreport, logwrite

    from . import inprocess

    out_dir = Path(a.log) if a.log else Path("logs") / f"ablations-{sc.name}-{uuid.uuid4().hex[:8]}"
    results, paths, pending = {}, [], []
    workers = max(1, min(len(ABLATIONS), (os.cpu_count() or 1)))
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        for name, overrides in ABLATIONS.items():
            variant = sc.with_gains(**overrides) if overrides else sc
            bar, update = _progress_bar(duration, name)
            try:
                log = inprocess.run(variant, duration=duration, seed=seed, progress=update)
            finally:
                bar.close()
            results[name] = metrics.compute(inprocess.series_from_runlog(log))
            path = out_dir / f"{name.replace(' ', '-').lower()}.mcap"
            meta = logwrite.runlog_metadata(variant, seed=seed, duration=duration, label=name,
                                            overrides=json.dumps(overrides))  # fmt: skip
            pending.append(pool.submit(logwrite.write_runlog, log, path, meta, variant.gains.thrust_fullscale,
                                       variant.gains.torque_fullscale))  # fmt: skip
            paths.append(path)
        print(f"Ablations, scenario {sc.name}, {duration:g} s, seed {seed} (Table 3 of the paper):")
        print(metrics.table(results))
        print(f"writing the logs into {out_dir}/ ...", file=sys.stderr)
        for job in pending:
            job.result()
    report, _ = logreport.write_report(paths, out_dir)
    print(f"logs: {', '.join(str(p) for p in paths)}")
    print(f"report: {report}")
    if a.metrics_json:
        Path(a.metrics_json).write_text(json.dumps(results, indent=2))
    return 0


CONTROLLER_HELP = ("the controller to fly (default: the scenario's): " + ", ".join(registry.NAMES)
                   + ", an installed one (heli-sitl controllers) or package.module:attribute")  # fmt: skip


def cmd_controllers(a) -> int:
    """Every controller that can be named, with its form, source and parameters (default [low, high])."""
    for reg in plugins.installed():
        if isinstance(reg, tuple):
            print(f"{reg[0]}: cannot be loaded: {reg[1]}")
            continue
        print(f"{reg.name} ({reg.form}): {reg.label} [{reg.source}]")
        if reg.built_in:  # the gains PARAM_SET may change in flight (the same for every shipped controller)
            print("    gains: " + ", ".join(f"{n}={p.default:g}" for n, p in reg.parameters.items()))
            continue
        for pname, p in reg.parameters.items():
            doc = f"  {p.doc}" if p.doc else ""
            print(f"    {pname} = {p.default:g} [{p.low:g}, {p.high:g}]{doc}")
        if reg.signals:
            print(f"    signals: {', '.join(reg.signals)}")
    return 0


def split_overrides(sc, items: list[str]) -> tuple[dict, dict]:
    """``--set`` values: (the gains', the user's controller's parameters) for the controller ``sc`` flies."""
    overrides = parse_overrides(items)
    reg = plugins.resolve(sc.controller_name)
    user = {k: v for k, v in overrides.items() if not reg.built_in and k in reg.parameters}
    return {k: v for k, v in overrides.items() if k not in user}, user


def cmd_run(a) -> int:
    from autopilot import api

    from . import scenario

    sc = scenario.load(a.scenario)
    if a.controller:
        sc = sc.with_controller(a.controller)
    if a.set:
        gains_set, user_set = split_overrides(sc, a.set)
        sc = sc.with_gains(**gains_set) if gains_set else sc
        if user_set:
            try:
                plugins.parameters_of(plugins.resolve(sc.controller_name), sc.controller.get(sc.controller_name),
                                      user_set)  # fmt: skip
            except api.ControllerError as exc:
                raise ScenarioError(f"--set: {exc}") from None
            sc.controller_overrides = user_set
    if a.set and not a.in_process and not a.ablations and not a.vary:
        # the processes load the scenario file: an override here would fly the file's gains while the
        # summary claimed the overridden ones
        raise ScenarioError("--set: in-process only (--in-process); for the processes put the gains in the "
                            "scenario file's [controller] table, or set them over MAVLink (PARAM_SET)")  # fmt: skip
    if a.control_rate is not None:
        if not a.in_process and not a.ablations:  # the processes read the rate from the scenario file
            raise ScenarioError("--control-rate: in-process only; for the processes set [run] control_rate_hz "
                                "in the scenario file")  # fmt: skip
        sc = sc.with_control_rate(a.control_rate)
    duration = sc.duration if a.duration is None else a.duration
    seed = sc.seed if a.seed is None else a.seed
    if a.vary:  # the uncertain parameters heli-sitl montecarlo drew for this seed
        from . import montecarlo

        sc = montecarlo.perturbed(sc, montecarlo.draw(seed, montecarlo.parse_vary(a.vary)))
    check_duration(duration, "--duration")  # (0, one simulated day]: the in-process loop keeps every frame
    if a.speed is not None and not a.speed > 0:
        raise ScenarioError(f"--speed must be positive, got {a.speed}")
    if a.ablations and not a.in_process:
        print("heli-sitl: --ablations flies in-process", file=sys.stderr)
        a.in_process = True
    if a.vary and not a.in_process:  # the processes load the scenario file, not the drawn parameters
        print("heli-sitl: --vary flies in-process", file=sys.stderr)
        a.in_process = True
    if a.in_process and ((a.vehicles or 1) > 1 or sc.fleet):
        raise ScenarioError("a fleet (--vehicles, [[fleet.vehicle]]) flies as separate processes, in one world: "
                            "leave out --in-process, --ablations and --vary")  # fmt: skip
    if a.ablations:
        return run_ablations(sc, duration, seed, a)
    if a.in_process:
        m = run_in_process(sc, duration, seed, sc.name, log_path=a.log)
        print(f"scenario {sc.name}, {duration:g} s, seed {seed}, in-process, "
              f"controller {sc.controller_name} at {sc.control_rate_hz:g} Hz")  # fmt: skip
    else:
        from .launcher import ChildFailed, run

        law = plugins.new_law(sc.controller_name, sc.controller.get(sc.controller_name), None, sc.gains)
        if isinstance(law, plugins.PluginLaw):  # compiled here, not against heli-autopilot's start-up time
            law.warm_up(sc.gains, sc.control_dt_us * 1e-6)
        key = udp_signing_key(a)
        if key is not None and not (a.udp or a.udp_per_vehicle):
            raise argparse.ArgumentTypeError("--udp-key-file/--udp-passphrase sign the --udp bridge: give --udp")
        try:
            m, log, pace = run(sc, a.scenario, duration=duration, seed=seed, speed=a.speed, log_path=a.log,
                               udp=a.udp, deadline_ms=a.deadline, udp_all=a.udp_all,
                               controller=sc.controller_name, udp_key=key, bus_signing=a.bus_signing,
                               pin=a.pin, live=live_args(a), log_split=a.log_split,
                               on_log_error=a.on_log_error, line=a.line,
                               udp_per_vehicle=a.udp_per_vehicle, vehicles=a.vehicles)  # fmt: skip
        except ChildFailed as exc:
            print(f"heli-sitl: run failed: {exc}", file=sys.stderr)
            return 1
        mode = "lockstep" if a.speed is None else f"lockstep capped at x{a.speed:g} real time"
        print(
            f"scenario {sc.name}, {duration:g} s, seed {seed}, separate processes, {mode}, "
            f"controller {sc.controller_name} at {sc.control_rate_hz:g} Hz, plant {1 / sc.dt:g} Hz"
        )
        if pace["rtf"] is not None:
            held = f", {pace['held']:.0f} held commands" if a.deadline is not None else ""
            print(
                f"achieved x{pace['rtf']:.2f} real time{held}"
                + (f", {pace['line']} lockstep line" if pace.get("line") else "")
            )
        if pace["ignored_clock"]:
            print(f"ignored {pace['ignored_clock']} SYSTEM_TIME not from the simulator (they moved no clock)")
    if m is None:  # --on-log-error continue, and the log failed: flown, not scored
        print(f"log: {log}: {pace['log_error']}")
        return 0
    if not a.in_process and "fleet" in pace:
        return _fleet_summary(m, pace["fleet"], log, a.metrics_json)
    print(summary(m))
    if not a.in_process:
        print(f"log: {log}")
    if a.metrics_json:
        Path(a.metrics_json).write_text(json.dumps(m, indent=2))
        print(f"metrics: {a.metrics_json}")
    return 1 if m["lost"] else 0


def fleet_json(per_vehicle: dict, fleet: dict) -> dict:
    """``--metrics-json`` of a fleet: each vehicle's metrics under its system id, and the fleet's figures (one
    vehicle without a fleet keeps the single-vehicle form: the metrics alone)."""
    return {**{str(k): m for k, m in per_vehicle.items()}, "fleet": fleet}


def _fleet_summary(per_vehicle: dict, fleet: dict, log, metrics_json: str | None) -> int:
    """One summary per vehicle, then the fleet's; exit 1 when a vehicle was lost."""
    for sysid, m in per_vehicle.items():
        print(f"vehicle {sysid}:")
        print(summary(m))
    rtf = "?" if fleet["rtf"] is None else f"x{fleet['rtf']:.2f}"
    rate = "?" if fleet["vehicle_s_per_wall_s"] is None else f"{fleet['vehicle_s_per_wall_s']:.2f}"
    print(f"fleet: {fleet['vehicles']} vehicles in one world, {fleet['frames']} frames, world {rtf} real time, "
          f"{rate} vehicle-seconds per wall second")  # fmt: skip
    print(f"log: {log}")
    if metrics_json:
        Path(metrics_json).write_text(json.dumps(fleet_json(per_vehicle, fleet), indent=2))
        print(f"metrics: {metrics_json}")
    return 1 if any(m["lost"] for m in per_vehicle.values()) else 0


def cmd_compare(a) -> int:
    """Every registered controller (or --controllers) in process on seeds 1..N; report through heli-log report."""
    import uuid

    from . import compare, scenario

    sc = scenario.load(a.scenario)
    names = registry.NAMES if not a.controllers else tuple(a.controllers.split(","))
    for name in names:
        sc.with_controller(name)  # a name that does not load is refused before any worker starts
    overrides, params = compare.split_sets(sc, parse_overrides(a.set) if a.set else {}, names)
    if overrides:
        sc = sc.with_gains(**overrides)  # validates them before any worker starts
    duration = sc.duration if a.duration is None else a.duration
    if duration <= 0 or a.seeds < 1 or a.jobs < 1:
        raise ScenarioError("--duration, --seeds and --jobs must be positive")
    out_dir = Path(a.log) if a.log else Path("logs") / f"compare-{sc.name}-{uuid.uuid4().hex[:8]}"
    seeds = list(range(sc.seed, sc.seed + a.seeds))
    from tqdm import tqdm

    with tqdm(total=len(seeds) * len(names), unit="run", file=sys.stderr, disable=None, leave=False) as bar:
        report, results = compare.compare(a.scenario, overrides, duration, seeds, out_dir, names, a.jobs,
                                          progress=lambda: bar.update(1), params=params)  # fmt: skip
    print(f"Controllers on scenario {sc.name}, {duration:g} s, seed {seeds[0]} (Table 3 of the paper):")
    print(metrics.table({plugins.label_of(n): runs[0] for n, runs in results.items()}))
    print(f"report: {report}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="heli-sitl", description="MAVLink SITL for an unmanned helicopter")
    sub = ap.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="fly a scenario and print its metrics")
    run.add_argument("--scenario", default="paper", help="shipped name (paper, hover) or a TOML file")
    run.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    run.add_argument("--seed", type=int, help="noise seed (default: the scenario's)")
    run.add_argument("--in-process", action="store_true", help="plant and controller in this one process")
    run.add_argument("--vehicles", type=int, metavar="N", help="a fleet of N vehicles (system ids 1..N, 5 m apart "
                     "east) in one simulated world, one autopilot each (default: the scenario's [[fleet.vehicle]] "
                     "tables, else 1)")  # fmt: skip
    run.add_argument("--line", choices=("auto", "local", "zenoh"), default="auto",
                     help="the lockstep line between the simulator and the autopilot: a local socket (auto, local: "
                          "they share this host) or zenoh")  # fmt: skip
    run.add_argument(
        "--control-rate",
        type=float,
        metavar="HZ",
        help="controller rate (in-process; the plant sub-steps at dt between frames), default: the scenario's "
        "[run] control_rate_hz",
    )
    pace = run.add_mutually_exclusive_group()
    pace.add_argument("--lockstep", action="store_true", help="simulator waits for every command (default)")
    pace.add_argument(
        "--speed",
        type=float,
        help="lockstep paced by the wall clock: at most this many times "
        "real time (1: real time; slower when the stack cannot keep up)",
    )
    run.add_argument(
        "--deadline",
        type=float,
        metavar="MS",
        help="fault injection: the plant holds the last "
        "command for a frame not answered within MS wall milliseconds (counted)",
    )
    run.add_argument("--log", metavar="PATH", help="MCAP log file (default logs/<scenario>-<id>.mcap; --in-process: "
                     "written only when given)")  # fmt: skip
    run.add_argument(
        "--log-split",
        metavar="SIZE_MB|DURATION_S",
        help="the log as a folder of numbered parts (PATH "
        "without .mcap), a new one after 200MB or 600s of simulated time (helisitl/logs/parts.py); runs over an "
        "hour are split by 1800s unless 'none'",
    )
    run.add_argument("--on-log-error", choices=("stop", "continue"), default="stop",
                     help="when the log cannot be written (a full or failing disk): stop the run (default), or "
                     "fly on without a log and say where it stopped (no metrics then)")  # fmt: skip
    run.add_argument("--udp", metavar="URL", help="open a MAVLink UDP bridge, e.g. udpin:127.0.0.1:14550")
    run.add_argument("--udp-per-vehicle", metavar="URL", help="one UDP port per vehicle from this one up (PX4's "
                     "14540 + i), each serving its vehicle only, e.g. udpin:127.0.0.1:14540 (for MAVSDK)")  # fmt: skip
    run.add_argument(
        "--live",
        nargs="?",
        const="127.0.0.1:8765",
        metavar="[HOST:]PORT",
        help="serve the run to the Foxglove app (default 127.0.0.1:8765): heli-gcs live beside it",
    )
    run.add_argument("--live-control", action="store_true", help="with --live: let the viewer steer the vehicle")
    run.add_argument("--live-insecure", action="store_true", help="with --live: allow a host beyond loopback")
    run.add_argument("--live-rate", type=_live_rate, metavar="HZ",
                     help="with --live: messages per wall second of each periodic channel (default 60; 'all': "
                     "every one)")  # fmt: skip
    run.add_argument(
        "--udp-all",
        action="store_true",
        help="the bridge forwards every frame of the run, not only the ground-station telemetry",
    )
    run.add_argument(
        "--udp-key-file",
        metavar="PATH",
        help="MAVLink 2 signing on the --udp bridge: the key (64 hex digits, 32 raw bytes or a passphrase) "
        "from this file; unsigned and wrongly signed frames are refused and their senders get nothing",
    )
    run.add_argument("--udp-passphrase", metavar="TEXT", help="signing on the --udp bridge: key = SHA-256(TEXT)")
    run.add_argument(
        "--bus-signing",
        action="store_true",
        help="sign every frame on the bus with a key drawn for this run (off by default; cost: bench/bus_signing.py)",
    )
    run.add_argument(
        "--no-pin",
        dest="pin",
        action="store_false",
        help="do not put the simulator and the autopilot on one CPU and the recorder on the others "
        "(done by default with two or more CPUs: a faster lockstep; see helisitl/run/placement.py)",
    )
    run.add_argument("--metrics-json", metavar="PATH", help="write the metrics JSON here")
    run.add_argument("--ablations", action="store_true", help="also fly without FLS, HODO, SPA; print Table 3")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a controller gain")
    run.add_argument("--controller", help=CONTROLLER_HELP)
    run.add_argument(
        "--vary",
        action="append",
        default=[],
        metavar="KEY=LOW:HIGH",
        help="the parameters heli-sitl montecarlo draws for --seed (replays a batch's run)",
    )
    run.set_defaults(func=cmd_run)
    cmp = sub.add_parser("compare", help="every controller in process: Table 3 / Figure 17 report")
    cmp.add_argument("--scenario", default="paper", help="shipped name (paper, hover) or a TOML file")
    cmp.add_argument("--seeds", type=int, default=1, help="N: seeds s..s+N-1 from the scenario's seed (default 1)")
    cmp.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    cmp.add_argument(
        "--controllers",
        help=f"comma-separated: any of {','.join(registry.NAMES)} (default: all of "
        "them), installed ones (heli-sitl controllers) or package.module:attribute",
    )
    cmp.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    cmp.add_argument("--log", metavar="DIR", help="output directory (default logs/compare-<scenario>-<id>/)")
    cmp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="override a controller gain, or NAME.PARAM=V a parameter of the compared user's controller "
                     "NAME")  # fmt: skip
    cmp.set_defaults(func=cmd_compare)
    ctl = sub.add_parser(
        "controllers", help="the controllers one can fly, shipped and installed, with their parameters"
    )
    ctl.set_defaults(func=cmd_controllers)
    from . import montecarlo_cmd, router

    montecarlo_cmd.add_parser(sub)
    router.add_parser(sub)
    return ap


def main(argv=None) -> int:
    ap = build_parser()
    a = ap.parse_args(argv)
    try:
        return a.func(a)
    except (ScenarioError, argparse.ArgumentTypeError, ValueError) as exc:
        print(f"heli-sitl: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("heli-sitl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
