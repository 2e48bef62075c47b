"""``heli-log``: record, inspect and repair run logs (command names are a contract, ARCHITECTURE.md).

    heli-log record --run-id ID [--out PATH]        record a run from the bus
    heli-log info LOG [--sysid N]                    duration, metadata, counters, channels
    heli-log metrics LOG [--json] [--settle S] [--tol M[/DEG]] [--sysid N]
    heli-log plot LOG --out DIR [--signals A,B] [--sysid N]   the paper's Figures 3-16 (and a controller's signals)
    heli-log report LOG... --out DIR                 runs side by side: Table 3, Figure 17
    heli-log export LOG --csv DIR [--topic PATTERN] [--sysid N]   one CSV per message type and source
    heli-log recover LOG [--out PATH]                rewrite a truncated log with an index
    heli-log json LOG --out PATH [--json-rate HZ]    a copy with the JSON twins at another rate

``--sysid N``: the vehicle whose channels are read in a fleet's log (``/raw/<N>/<compid>/<NAME>``; default 1, the
one vehicle of a solo run); ``export`` and ``info`` without it take every system's.

A LOG is one file or a split log (``--split``, :mod:`helisitl.logs.parts`), given as its folder or first part: the
set reads as one log; ``recover`` and ``json`` rewrite every part into a new set (``json --out x/run.mcap``:
the folder ``x/run``). ``metrics`` and ``export`` stream the log chunk by chunk (memory bounded by a chunk, not
the log's length: :mod:`helisitl.logs.logsteps`); ``info`` decodes only the log lines and link statistics.

Each subcommand is a thin function ``cmd_<name>(args) -> int`` registered in :func:`build_parser`;
the work is done in loginfo, logseries/metrics, logplot, logreport, logexport. A bad input (missing
file, not MCAP, a log without the needed channels) is one line on stderr and exit status 2; a
truncated log is read up to its last complete chunk, and every command says so.
"""

import argparse
import json
import sys
from pathlib import Path

from helisitl.logs import channels, logcopy, parts, recorder
from helisitl.logs.logread import MAGIC, LogError
from helisitl.logs.loss import VEHICLE_SYSID
from helisitl.protocol.constants import EXIT_LOG_WRITE, EXIT_USAGE
from helisitl.transport import bus as bus_mod


def _warn_truncated(path, truncated: bool) -> None:
    if truncated:
        print(f"heli-log: {path} is truncated (no footer: was the recorder killed?); read up to its last "
              f"complete chunk. `heli-log recover` writes a repaired copy.", file=sys.stderr)  # fmt: skip


def _parse_meta(items: list[str], meta_json: str | None) -> dict[str, str]:
    meta: dict[str, str] = {}
    if meta_json:
        text = Path(meta_json[1:]).read_text() if meta_json.startswith("@") else meta_json
        loaded = json.loads(text)
        if not isinstance(loaded, dict):
            raise SystemExit("--meta-json must be a JSON object")
        meta.update({str(k): v if isinstance(v, str) else json.dumps(v) for k, v in loaded.items()})
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"--meta expects KEY=VALUE, got {item!r}")
        meta[key] = value
    return meta


def cmd_record(args) -> int:
    meta = _parse_meta(args.meta, args.meta_json)
    meta.setdefault("run_id", args.run_id)
    path = Path(args.out) if args.out else recorder.default_log_path(args.run_id)
    rate, rates = args.json_rate
    split = parse_split_arg(args.split)
    stats = recorder.record(
        args.run_id,
        path,
        config=bus_mod.config_from_args(args),
        metadata=meta,
        stop_when_gone=args.stop_when_gone,
        json_rate_hz=rate,
        json_rates=rates,
        split=split,
    )
    if stats.write_failed:
        print(f"heli-log record: {stats.write_failed}", file=sys.stderr)
        return EXIT_LOG_WRITE
    c = stats.counters
    cpu = f", CPU {stats.process_cpu_s / stats.wall_s:.0%} of a core" if stats.wall_s > 0 else ""
    lost = (
        f", LOST at least {stats.lost} frames and {stats.lost_steps} control steps"
        if stats.lost or stats.lost_steps
        else ""
    )
    shown = f"{parts.set_folder(path)}/ ({stats.parts} parts)" if split is not None else path
    print(
        f"{shown}: {stats.frames} frames, {stats.logs} log lines, {stats.json} JSON twins, "
        f"dropped {c.dropped} (crc {c.bad_crc}, length {c.bad_length}, unknown id {c.unknown_id}){lost}{cpu}",
        file=sys.stderr,
    )
    return 3 if lost else 0  # a recorder that lost frames says so in its exit status too


def parse_split_arg(text: str | None):
    """--split SIZE_MB|DURATION_S as a :class:`~helisitl.logs.parts.Split` (None: one file); LogError if bad."""
    if text is None:
        return None
    try:
        return parts.parse_split(text)
    except ValueError as exc:
        raise LogError(f"--split: {exc}") from None


class JsonRates(argparse.Action):
    """--json-rate HZ | NAME=HZ (repeatable): (default Hz, {name: Hz}); 'all' = every message."""

    def __call__(self, parser, namespace, text, option_string=None):
        rate, rates = getattr(namespace, self.dest)
        name, sep, value = text.rpartition("=")
        try:
            hz = None if value == "all" else float(value)
            if hz is not None and not hz >= 0:
                raise ValueError
        except ValueError:
            parser.error(f"{option_string} expects HZ, NAME=HZ or 'all' (HZ >= 0), got {text!r}")
        if sep:
            rates = {**rates, name: hz}
        else:
            rate = hz
        setattr(namespace, self.dest, (rate, rates))


def cmd_info(args) -> int:
    from helisitl.logs import loginfo

    print(loginfo.describe(args.log, args.sysid))
    return 0


def parse_tolerance(text: str) -> tuple[float | None, float | None]:
    """'0.05' -> (0.05 m, default deg); '0.05/0.5' or '0.05,0.5' -> (0.05 m, 0.5 deg)."""
    parts = text.replace(",", "/").split("/")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--tol expects M or M/DEG, e.g. 0.1/1, got {text!r}") from None
    if len(values) > 2 or any(not v > 0 for v in values):
        raise argparse.ArgumentTypeError(f"--tol expects one or two positive numbers, got {text!r}")
    return values[0], values[1] if len(values) == 2 else None


def load_metrics(path, settle: float = 10.0, tol: tuple | None = None, sysid: int | None = None) -> tuple[dict, bool]:
    """(metrics of ARCHITECTURE.md, truncated) of a log, streamed (memory bounded by a chunk, not the log's length:
    :mod:`.logsteps`); tolerances default to 0.1 m / 1 deg; ``sysid``: of that vehicle (None: the log's only one)."""
    from helisitl.logs import logsteps

    tol_pos, tol_deg = tol or (None, None)
    done = logsteps.metrics(path, settle, 0.1 if tol_pos is None else tol_pos, 1.0 if tol_deg is None else tol_deg,
                            sysid=sysid)  # fmt: skip
    return done.metrics, done.truncated


def cmd_metrics(args) -> int:
    m, truncated = load_metrics(args.log, args.settle, args.tol, args.sysid)
    _warn_truncated(args.log, truncated)
    if args.json:
        print(json.dumps(m, indent=2))  # exactly what metrics.compute returned, as heli-sitl --metrics-json
    else:
        from helisitl.analysis.metrics import summary

        print(f"{args.log}: metrics after {args.settle:g} s" + (" (TRUNCATED log)" if truncated else "")
              + (f", vehicle {args.sysid}" if args.sysid != VEHICLE_SYSID else ""))  # fmt: skip
        print(summary(m))
    return 0


def cmd_plot(args) -> int:
    from helisitl.logs import logplot

    paths, truncated = logplot.plot_all(args.log, args.out, args.signals, args.sysid)
    _warn_truncated(args.log, truncated)
    for path in paths:
        print(path)
    return 0


def cmd_export(args) -> int:
    from helisitl.logs import logexport

    written, truncated = logexport.export_csv(args.log, args.csv, args.topic, args.sysid)
    _warn_truncated(args.log, truncated)
    for path, rows in written:
        print(f"{path}  {rows} rows")
    return 0


def cmd_report(args) -> int:
    from helisitl.logs import logreport

    tol_pos, tol_deg = args.tol or (None, None)
    report, runs = logreport.write_report(args.logs, args.out, settle=args.settle,
                                          tol_pos=0.1 if tol_pos is None else tol_pos,
                                          tol_deg=1.0 if tol_deg is None else tol_deg)  # fmt: skip
    for run in runs:
        _warn_truncated(run.path, run.truncated)
    print(report)
    return 0


def cmd_recover(args) -> int:
    src = Path(args.log)
    if len(files := parts.parts_of(src)) > 1:
        return _recover_set(src, files, args.out)
    if not src.is_file():
        raise LogError(f"{src}: no such file")
    with open(src, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise LogError(f"{src}: not an MCAP file (no MCAP magic at the start)")
    dst = Path(args.out) if args.out else src.with_name(src.stem + ".recovered.mcap")
    result = logcopy.recover(src, dst)
    state = "truncated input, recovered" if result.truncated else "input was complete, rewritten"
    print(f"{dst}: {result.messages} messages on {result.channels} channels ({state})")
    return 0


def _recover_set(src: Path, files: list[Path], out: str | None) -> int:
    """Every part of a split log rewritten with a valid index (a killed recorder leaves its last part cut), into
    the folder ``out`` (default: the set's folder + ``.recovered``) as a set of its own."""
    folder = Path(out) if out else files[0].parent.with_name(files[0].parent.name + ".recovered")
    folder.mkdir(parents=True, exist_ok=True)
    for index, part in enumerate(files):
        result = logcopy.recover(part, folder / f"{folder.name}.{index:0{parts.PART_DIGITS}d}.mcap")
        state = "truncated input, recovered" if result.truncated else "complete, rewritten"
        print(f"{part.name}: {result.messages} messages on {result.channels} channels ({state})")
    print(f"{folder}: {len(files)} parts")
    return 0


def cmd_json(args) -> int:
    src = Path(args.log)
    rate, rates = args.json_rate
    if len(files := parts.parts_of(src)) > 1:
        return _json_set(files, Path(args.out), rate, rates)
    if not src.is_file():
        raise LogError(f"{src}: no such file")
    with open(src, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise LogError(f"{src}: not an MCAP file (no MCAP magic at the start)")
    result = logcopy.rewrite_json(src, args.out, json_rate_hz=rate, json_rates=rates)
    _warn_truncated(src, result.truncated)
    print(f"{args.out}: {result.messages} messages on {result.channels} channels")
    return 0


def _json_set(files: list[Path], out: Path, rate, rates) -> int:
    """Every part of a split log rewritten, into the set ``out`` names (``x/run.mcap``: the folder ``x/run`` of
    ``run.000.mcap``, ...; the parts' own metadata kept, so the copy reads as one log as the original does)."""
    for index, part in enumerate(files):
        dst = parts.part_path(out, index)
        dst.parent.mkdir(parents=True, exist_ok=True)
        result = logcopy.rewrite_json(part, dst, json_rate_hz=rate, json_rates=rates)
        _warn_truncated(part, result.truncated)
        print(f"{dst}: {result.messages} messages on {result.channels} channels")
    print(f"{parts.set_folder(out)}: {len(files)} parts")
    return 0


def sysid_arg(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not 1 <= value <= 255:
        raise argparse.ArgumentTypeError(f"a system id is 1..255, got {text!r}")
    return value


def add_sysid_argument(parser) -> None:
    parser.add_argument("--sysid", type=sysid_arg, default=VEHICLE_SYSID, metavar="N",
                        help=f"the vehicle's channels in a fleet's log (default {VEHICLE_SYSID})")  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="heli-log", description="Record and inspect heli-sitl run logs (MCAP).")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    rec = sub.add_parser("record", help="record every frame and log line of a run into an MCAP file")
    bus_mod.add_bus_arguments(rec, run_id_required=True)
    rec.add_argument("--out", metavar="PATH", help="output file (default logs/<run_id>.mcap)")
    rec.add_argument(
        "--meta",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="run metadata to store (repeatable): scenario, seed, ...",
    )
    rec.add_argument("--meta-json", metavar="JSON|@FILE", help="run metadata as a JSON object")
    rec.add_argument("--json-rate", action=JsonRates, default=(None, {}), metavar="[NAME=]HZ",
                     help=f"JSON twins (/mav/...) per channel and simulated second: NAME=HZ for one message "
                          f"(repeatable; default {channels.JSON_RATE_HZ:g} Hz for "
                          f"{', '.join(channels.PER_STEP_MESSAGES)}), "
                          "HZ for all others (default: one per frame); 0 none, 'all' every frame. Raw frames "
                          "are always all kept")  # fmt: skip
    rec.add_argument("--split", metavar="SIZE_MB|DURATION_S",
                     help="write the log as a folder of numbered parts (PATH without .mcap), each a valid MCAP, "
                          "a new one after SIZE megabytes (200MB) or DURATION simulated seconds (600s); every "
                          "heli-log command takes the folder or its first part as the log")  # fmt: skip
    rec.add_argument(
        "--stop-when-gone",
        metavar="NAME",
        help="finish the file when the process NAME (e.g. the launcher) leaves the bus",
    )
    rec.set_defaults(func=cmd_record)

    info = sub.add_parser("info", help="duration, run metadata, frame counters, channels with counts and rates")
    info.add_argument("log", metavar="LOG")
    info.add_argument("--sysid", type=sysid_arg, metavar="N", help="system N's channels only (default: every one)")
    info.set_defaults(func=cmd_info)

    met = sub.add_parser("metrics", help="the metrics of ARCHITECTURE.md (errors, convergence, violations, ...)")
    met.add_argument("log", metavar="LOG")
    met.add_argument("--json", action="store_true", help="print the metrics JSON (as heli-sitl run --metrics-json)")
    met.add_argument(
        "--settle",
        type=float,
        default=10.0,
        metavar="S",
        help="errors and HODO error count after S simulated seconds (default 10)",
    )
    met.add_argument(
        "--tol",
        type=parse_tolerance,
        metavar="M[/DEG]",
        help="convergence tolerance, metres and optionally degrees (default 0.1/1)",
    )
    add_sysid_argument(met)
    met.set_defaults(func=cmd_metrics)

    plot = sub.add_parser("plot", help="PNG figures like the paper's Figures 3-16")
    plot.add_argument("log", metavar="LOG")
    plot.add_argument("--out", required=True, metavar="DIR", help="directory for the PNG files (made if needed)")
    plot.add_argument("--signals", metavar="A,B", help="a user's controller's signals (HELI_CTRL_USER) to draw in "
                      "fig_signals.png, by name (default: all it published)")  # fmt: skip
    add_sysid_argument(plot)
    plot.set_defaults(func=cmd_plot)

    rep = sub.add_parser("report", help="runs side by side: Markdown with a Table 3 style table and Figure 17")
    rep.add_argument("logs", nargs="+", metavar="LOG")
    rep.add_argument("--out", required=True, metavar="DIR", help="directory for report.md and its figure")
    rep.add_argument("--settle", type=float, default=10.0, metavar="S", help="as for metrics (default 10)")
    rep.add_argument("--tol", type=parse_tolerance, metavar="M[/DEG]", help="as for metrics (default 0.1/1)")
    rep.set_defaults(func=cmd_report)

    exp = sub.add_parser("export", help="one CSV file per message type and source (time in seconds)")
    exp.add_argument("log", metavar="LOG")
    exp.add_argument("--csv", required=True, metavar="DIR", help="directory for the CSV files (made if needed)")
    exp.add_argument("--topic", action="append", metavar="PATTERN",
                     help="only channels whose topic or message name matches (shell pattern, repeatable): "
                          "ODOMETRY, 'HELI_CTRL_*', '/raw/1/220/*'")  # fmt: skip
    exp.add_argument("--sysid", type=sysid_arg, metavar="N", help="only system N's frames (default: every system's)")
    exp.set_defaults(func=cmd_export)

    fix = sub.add_parser("recover", help="rewrite a truncated log (recorder killed) with a valid index")
    fix.add_argument("log", metavar="IN")
    fix.add_argument(
        "--out",
        metavar="OUT",
        help="output file (default IN's name + .recovered.mcap; a split log: a folder, default the set's + .recovered)",
    )
    fix.set_defaults(func=cmd_recover)

    js = sub.add_parser("json", help="a copy of a log with the JSON twins made anew from the raw frames")
    js.add_argument("log", metavar="IN")
    js.add_argument("--out", required=True, metavar="OUT",
                    help="output file; for a split log the set it names (x/run.mcap: the folder x/run)")  # fmt: skip
    js.add_argument(
        "--json-rate",
        action=JsonRates,
        default=(None, {}),
        metavar="[NAME=]HZ",
        help="as for record; 'all' (or NAME=all) for a twin of every frame",
    )
    js.set_defaults(func=cmd_json)

    rp = sub.add_parser("replay", help="serve a log to the Foxglove app with playback control (--live)")
    rp.add_argument("log", metavar="LOG")
    rp.add_argument("--live", metavar="[HOST:]PORT", help="where the Foxglove WebSocket server listens, e.g. 8765")
    rp.add_argument("--live-insecure", action="store_true", help="allow a host beyond loopback (no authentication)")
    rp.set_defaults(func=cmd_replay)
    return ap


def cmd_replay(args) -> int:
    from .logreplay import replay_main

    return replay_main(args)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except LogError as exc:
        print(f"heli-log: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:  # heli-log info LOG | head
        return 0


if __name__ == "__main__":
    sys.exit(main())
