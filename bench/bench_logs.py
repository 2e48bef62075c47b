"""How long heli-log takes on a 180 s run log (the aim: `heli-log metrics` in under 1 s warm).

    .venv/bin/python bench/bench_logs.py [--log PATH] [--repeat 3] [--mcap-reader] [--plot]

Without --log it takes the largest log under logs/ whose run lasted 180 s, or writes one from an
in-process paper run (helisitl.logs.logwrite, ~40 s). Prints: the file (size, messages); the wall time
of the command `heli-log metrics --json LOG` as a fresh process (the first run may include reading
the file from disk; then the median of the repeats, file in the page cache); where the time goes in
one process (reading the channels, building the series, computing); with --mcap-reader the same
series built with the mcap package's own reader (the first version of logseries, for comparison);
with --plot the time of `heli-log plot`.
"""

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from helisitl.analysis import metrics  # noqa: E402
from helisitl.logs import logread, logseries  # noqa: E402

HELI_LOG = [sys.executable, "-m", "helisitl.logs.logcli"]


def find_log() -> Path | None:
    candidates = []
    for path in (REPO / "logs").glob("*.mcap"):
        try:
            log = logread.read(path, lambda _t: False)
        except logread.LogError:
            continue
        if not log.truncated and float(log.run.get("duration", 0)) == 180.0:
            candidates.append((path.stat().st_size, path))
    return max(candidates)[1] if candidates else None


def make_log(directory: Path) -> Path:
    from helisitl.logs import logwrite
    from helisitl.run import inprocess, scenario

    sc = scenario.load("paper")
    print("no 180 s log under logs/: flying the paper scenario in-process and writing it (~40 s)")
    run = inprocess.run(sc, duration=180.0, seed=1)
    meta = logwrite.runlog_metadata(sc, seed=1, duration=180.0, label="bench")
    return logwrite.write_runlog(run, directory / "paper180.mcap", meta, sc.gains.thrust_fullscale,
                                 sc.gains.torque_fullscale)  # fmt: skip


def wall(argv) -> float:
    t0 = time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, cwd=REPO)
    return time.perf_counter() - t0


def mcap_reader_series(path: Path, thrust: float, torque: float, dt: float) -> dict:
    """The series as the first logseries built them: mcap's reader, one struct unpack per frame."""
    import numpy as np
    from mcap.reader import make_reader

    from helisitl.protocol.frames import HEADER_V1, HEADER_V2, MAGIC_V2
    from helisitl.protocol.jsonform import layout_by_name

    layouts = {n: layout_by_name(n) for n in logseries.NAMES}
    frames = {n: {} for n in logseries.NAMES}
    wanted = logread.raw_topics(*logseries.NAMES)
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if not wanted(channel.topic):
                continue
            name, frame = channel.topic.rsplit("/", 1)[-1], message.data
            header = HEADER_V2 if frame[0] == MAGIC_V2 else HEADER_V1
            items = layouts[name].unpack(frame[header : header + frame[1]])
            frames[name].setdefault(items[layouts[name].time_index], items)
    stamps = sorted(set.intersection(*(set(f) for f in frames.values())))
    return {"t": np.array(stamps) * 1e-6, "n": len(stamps)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", type=Path, help="a 180 s run log (default: found under logs/ or made)")
    ap.add_argument("--repeat", type=int, default=3, help="warm repeats of the command (default 3)")
    ap.add_argument("--mcap-reader", action="store_true", help="also time mcap's own reader (~25 s)")
    ap.add_argument("--plot", action="store_true", help="also time heli-log plot")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = a.log or find_log() or make_log(Path(tmp))
        info = logread.read(path, lambda _t: False)
        count = sum(c.count for c in info.channels.values())
        span = info.time_range_ns()
        print(f"log: {path} ({path.stat().st_size / 1e6:.0f} MB, {count} messages, "
              f"{(span[1] - span[0]) * 1e-9:.3f} s of simulated time)")  # fmt: skip
        command = [*HELI_LOG, "metrics", "--json", str(path)]
        first = wall(command)
        warm = [wall(command) for _ in range(a.repeat)]
        print(f"heli-log metrics --json: first {first:.2f} s, then median {statistics.median(warm):.2f} s "
              f"(min {min(warm):.2f}, max {max(warm):.2f}) over {len(warm)} runs")  # fmt: skip

        t0 = time.perf_counter()
        log = logseries.read_step_channels(path)
        t1 = time.perf_counter()
        thrust, torque, dt = logseries.run_parameters(log)
        series = logseries.series_from_contents(log, thrust, torque, dt)
        t2 = time.perf_counter()
        metrics.compute(series)
        t3 = time.perf_counter()
        print(f"in one process: read channels {t1 - t0:.2f} s, build series {t2 - t1:.2f} s, "
              f"compute {t3 - t2:.2f} s ({len(series['t'])} steps)")  # fmt: skip
        if a.mcap_reader:
            t0 = time.perf_counter()
            old = mcap_reader_series(path, thrust, torque, dt)
            print(f"mcap package's reader, frames unpacked one by one: {time.perf_counter() - t0:.2f} s "
                  f"({old['n']} steps)")  # fmt: skip
        if a.plot:
            seconds = wall([*HELI_LOG, "plot", str(path), "--out", str(Path(tmp) / "figs")])
            print(f"heli-log plot (14 figures): {seconds:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
