"""``heli-log``: record and repair run logs (more subcommands join here: info, metrics, ...).

Each subcommand is a function ``cmd_<name>(args) -> int`` registered in :func:`build_parser`.
"""

import argparse
import json
import sys
from pathlib import Path

from helisitl import bus as bus_mod
from helisitl import recorder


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
    stats = recorder.record(args.run_id, path, config=bus_mod.config_from_args(args), metadata=meta,
                            stop_when_gone=args.stop_when_gone)
    c = stats.counters
    print(f"{path}: {stats.frames} frames, {stats.logs} log lines, "
          f"dropped {c.dropped} (crc {c.bad_crc}, length {c.bad_length}, unknown id {c.unknown_id})",
          file=sys.stderr)
    return 0


def cmd_recover(args) -> int:
    src = Path(args.log)
    dst = Path(args.out) if args.out else src.with_name(src.stem + ".recovered.mcap")
    result = recorder.recover(src, dst)
    state = "truncated input, recovered" if result.truncated else "input was complete, rewritten"
    print(f"{dst}: {result.messages} messages on {result.channels} channels ({state})")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="heli-log", description="Record and inspect heli-sitl run logs (MCAP).")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    rec = sub.add_parser("record", help="record every frame and log line of a run into an MCAP file")
    bus_mod.add_bus_arguments(rec, run_id_required=True)
    rec.add_argument("--out", metavar="PATH", help="output file (default logs/<run_id>.mcap)")
    rec.add_argument("--meta", action="append", default=[], metavar="KEY=VALUE",
                     help="run metadata to store (repeatable): scenario, seed, ...")
    rec.add_argument("--meta-json", metavar="JSON|@FILE", help="run metadata as a JSON object")
    rec.add_argument("--stop-when-gone", metavar="NAME",
                     help="finish the file when the process NAME (e.g. the launcher) leaves the bus")
    rec.set_defaults(func=cmd_record)

    fix = sub.add_parser("recover", help="rewrite a truncated log (recorder killed) with a valid index")
    fix.add_argument("log", metavar="IN")
    fix.add_argument("--out", metavar="OUT", help="output file (default IN's name + .recovered.mcap)")
    fix.set_defaults(func=cmd_recover)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
