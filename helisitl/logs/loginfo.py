"""``heli-log info``: what a log holds, in a few lines of text.

Duration in simulated time, the run metadata (scenario, seed, mode, versions), the frame
counters (the recorder's final counts, frames kept on ``/bad/`` channels, the processes' own
HELI_LINK_STATS) and every channel with its message count and rate in simulated time; with a ``sysid``, of that
system's channels only (one vehicle of a fleet's log; the log lines and bad frames of all).
"""

from __future__ import annotations

from . import logread
from .parts import parts_of

LINK_FIELDS = ("frames_ok", "bad_crc", "bad_length", "bad_signature", "unknown_id", "resends", "late")
TRUNCATED_NOTE = ("TRUNCATED: the file has no footer (was the recorder killed?); everything up to its last "
                  "complete chunk is read. `heli-log recover LOG` writes a repaired copy.")  # fmt: skip


def _wanted(topic: str) -> bool:
    return topic.startswith("/log/") or (topic.startswith("/raw/") and topic.endswith("/HELI_LINK_STATS"))


def of_system(topic: str, sysid: int | None) -> bool:
    """A channel shown for ``sysid`` (None: every one): its raw and JSON channels, every log and bad channel."""
    kind, _, rest = topic[1:].partition("/")
    return sysid is None or kind not in ("raw", "mav") or rest.split("/", 1)[0] == str(sysid)


def _versions(run: dict[str, str]) -> str:
    parts = [f"{k.removeprefix('version.')} {v}" for k, v in sorted(run.items()) if k.startswith("version.")]
    if "python" in run:
        parts.append(f"python {run['python']}")
    if "git_revision" in run:
        parts.append(f"git {run['git_revision']}")
    return ", ".join(parts) or "not recorded"


def _run_line(run: dict[str, str]) -> str:
    if not run:
        return "no run metadata (heli-sitl.run) in this log"
    known = ("scenario", "seed", "duration", "mode", "dt", "run", "run_id")
    parts = [f"scenario {run.get('scenario', '?')}", f"seed {run.get('seed', '?')}"]
    if "duration" in run:
        parts.append(f"{float(run['duration']):g} s requested")
    if "mode" in run:
        parts.append(run["mode"])
    if "dt" in run:
        parts.append(f"dt {float(run['dt']):g} s")
    for key in ("run", "run_id"):
        if key in run:
            parts.append(f"{key.replace('_', ' ')} {run[key]}")
    others = {k: v for k, v in run.items() if k not in known and not k.startswith("version.")
              and k not in ("python", "git_revision")}  # fmt: skip
    parts += [f"{k} {v}" for k, v in sorted(others.items())]
    return ", ".join(parts)


def _counters(log: logread.Log) -> list[str]:
    lines = []
    rec = log.metadata.get("heli-sitl.recorder")
    if rec is None:
        lines.append("recorder   no final counters (the log was not finished)")
    elif "rx.bad_crc" in rec:
        dropped = sum(int(rec.get(f"rx.{k}", 0)) for k in ("bad_crc", "bad_length", "bad_signature", "unknown_id"))
        lines.append(f"recorder   {rec.get('frames', '?')} frames, {rec.get('logs', '?')} log lines; dropped "
                     f"{dropped} (crc {rec['rx.bad_crc']}, length {rec.get('rx.bad_length', '?')}, signature "
                     f"{rec.get('rx.bad_signature', '?')}, unknown id {rec.get('rx.unknown_id', '?')})")  # fmt: skip
    else:
        lines.append(f"recorder   {rec.get('frames', '?')} frames, {rec.get('logs', '?')} log lines "
                     f"({rec.get('writer', 'no receive counters')})")  # fmt: skip
    bad = {t: c.count for t, c in log.channels.items() if t.startswith("/bad/")}
    lines.append(f"bad frames {sum(bad.values())} kept on /bad/ channels"
                 + (" (" + ", ".join(f"{t} {n}" for t, n in sorted(bad.items())) + ")" if bad else ""))  # fmt: skip
    for topic, table in sorted(log.tables.items()):
        if table.name != "HELI_LINK_STATS" or not len(table):
            continue
        last = {f: int(table.column(f)[-1]) for f in ("time_usec", *LINK_FIELDS)}
        dropped = sum(last[f] for f in ("bad_crc", "bad_length", "bad_signature", "unknown_id"))
        source = "/".join(topic.split("/")[2:4])
        lines.append(f"link stats {source} at {last['time_usec'] * 1e-6:.3f} s: {last['frames_ok']} frames ok, "
                     f"dropped {dropped} (crc {last['bad_crc']}, length {last['bad_length']}, signature "
                     f"{last['bad_signature']}, unknown id {last['unknown_id']}), {last['resends']} resends, "
                     f"{last['late']} late")  # fmt: skip
    return lines


def describe(path, sysid: int | None = None) -> str:
    log = logread.read(path, lambda topic: _wanted(topic) and of_system(topic, sysid))
    if sysid is not None:
        log.channels = {t: c for t, c in log.channels.items() if of_system(t, sysid)}
    files = parts_of(path)  # a split log: its parts
    size = sum(f.stat().st_size for f in files)
    split = f" in {len(files)} parts" if len(files) > 1 else ""
    lines = [f"{log.path}  ({size / 1e6:.1f} MB{split}, {'TRUNCATED' if log.truncated else 'complete'})"]
    if log.truncated:
        lines.append(TRUNCATED_NOTE)
    span = log.time_range_ns()
    dt = float(log.run.get("dt", 0) or 0)
    if span is None:
        lines.append("simulated  no messages")
        duration = 0.0
    else:
        first, last = span[0] * 1e-9, span[1] * 1e-9
        duration = last - first  # the simulator stamps its last clock at the end time: the span is the run
        lines.append(f"simulated  {first:.3f} .. {last:.3f} s ({duration:.3f} s of simulated time"
                     + (f" at dt {dt:g} s)" if dt else ")"))  # fmt: skip
    lines.append(f"run        {_run_line(log.run)}")
    lines.append(f"versions   {_versions(log.run)}")
    lines += _counters(log)
    for topic, entries in sorted(log.json.items()):
        if entries:
            lines.append(f"last line  {topic}: {entries[-1][1].get('message', '')}")
    lines.append("")
    lines.append(_channel_table(log, duration))
    return "\n".join(lines)


def _channel_table(log: logread.Log, duration: float) -> str:
    """Raw channels (each with a JSON twin on /mav/, decimated by the recorder), logs and bad frames."""
    shown = [c for c in log.channels.values() if not c.topic.startswith("/mav/")]
    shown.sort(key=lambda c: (c.topic.split("/")[1], -c.count, c.topic))
    width = max([len(c.topic) for c in shown] + [5])
    rows = [f"{'channel':<{width}}  {'messages':>9}  {'rate (Hz, sim time)':>19}"]
    for c in shown:
        rate = f"{c.count / duration:.1f}" if duration > 0 else "-"
        rows.append(f"{c.topic:<{width}}  {c.count:>9}  {rate:>19}")
    twins = [c for c in log.channels.values() if c.topic.startswith("/mav/")]
    meta = log.metadata.get("heli-sitl.recorder", {})
    by_name = {k[len("json_rate_hz.") :]: v for k, v in meta.items() if k.startswith("json_rate_hz.")}
    limited = sorted({v for v in by_name.values() if v != "all"})
    parts = [f"{', '.join(sorted(n for n, v in by_name.items() if v == r))} at {r} Hz" for r in limited]
    other = meta.get("json_rate_hz", "all")
    parts.append("the others one per frame" if other == "all" else f"the others at {other} Hz")
    limit = "; ".join(parts)
    rows.append(f"(+ {len(twins)} JSON channels /mav/<s>/<c>/<NAME> for Foxglove and Lichtblick, {limit}: "
                f"{sum(c.count for c in twins)} messages)")  # fmt: skip
    return "\n".join(rows)
    return "\n".join(rows)
