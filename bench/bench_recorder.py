"""What the recorder costs per frame and what its settings make of the log size.

    .venv/bin/python bench/bench_recorder.py [--log PATH] [--seconds S] [--flush-steps N]

Replays the raw frames of a run log (default: the largest complete log under logs/; the 180 s paper
run is the reference), in the order they reached the recorder, through the recorder's own writing
path (``helisitl.logs.recorder.McapSink.write``: frame checks, log time, JSON twins, the MCAP writer),
without zenoh, and prints for each variant the CPU time per frame (``time.process_time``), the
share of a core at the recorded frame rate, and the size of the resulting file scaled to 180 s:

- the JSON twins at every frame against the default decimation (the per-step messages' twins at
  ``recorder.JSON_RATE_HZ``) and raw frames only;
- the default with mcap's own ``Writer.add_message`` instead of the thin path of helisitl/logs/mcapwriter.py
  (the same bytes);
- chunk size (256 KiB, 1 MiB, 4 MiB) and compression (zstd at mcap's level 3, lz4, none);
- the same run at a 250 Hz controller frame rate (the per-step messages of every 4th step only),
  which is what the log would hold if the plant sub-steps between controller frames;
- how much of the file the message indexes are (16 bytes a message, not compressed).

``--flush-steps`` finishes a chunk every N steps as the live recorder does once per wall second
(default 1000: a lockstep run near real time; 0: only when a chunk is full). Another helper's
load on the machine makes the CPU figures noisy: the script repeats each variant and takes the
median.
"""

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mcap.reader import make_reader  # noqa: E402
from mcap.writer import CompressionType, Writer  # noqa: E402

from helisitl.logs import channels, logread, recorder  # noqa: E402
from helisitl.protocol.jsonform import layout_by_name  # noqa: E402

PER_STEP = {"ODOMETRY", "HIL_ACTUATOR_CONTROLS", "HELI_CTRL_POS", "HELI_CTRL_ATT", "HELI_SIM_TRUTH"}


def find_log() -> Path | None:
    candidates = []
    for path in (REPO / "logs").glob("*.mcap"):
        try:
            log = logread.read(path, lambda _t: False)
        except logread.LogError:
            continue
        if not log.truncated:
            candidates.append((path.stat().st_size, path))
    return max(candidates)[1] if candidates else None


def load_frames(path: Path, seconds: float) -> tuple[list, float]:
    """(bus key, frame, time_usec or None) of every raw frame in file order (the order of arrival)."""
    frames, last_ns = [], 0
    stamp = {}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if not channel.topic.startswith("/raw/") or message.log_time > seconds * 1e9:
                continue
            _, _, s, c, name = channel.topic.split("/")
            if name not in stamp:
                layout = layout_by_name(name)
                stamp[name] = layout if layout.time_index is not None else None
            layout = stamp[name]
            t_us = layout.unpack(message.data[10 : 10 + message.data[1]])[layout.time_index] if layout else None
            frames.append((f"heli/bench/{s}/{c}/mav/{name}", bytes(message.data), t_us if name in PER_STEP else None))
            last_ns = max(last_ns, message.log_time)
    return frames, last_ns * 1e-9


def replay(frames, out: Path, flush_steps: int, **sink_options) -> tuple[float, int, int]:
    """(CPU s, file bytes, messages) of writing ``frames`` through a McapSink."""
    sink = recorder.McapSink(out, {"bench": "1"}, **sink_options)
    write = sink.write
    period = flush_steps * 1000 if flush_steps else None
    next_flush = period
    t0 = time.process_time()
    for key, frame, t_us in frames:
        if period is not None and t_us is not None and t_us >= next_flush:
            sink.writer.flush()
            next_flush += period
        write(key, frame, 0)
    stats = sink.finish()
    cpu = time.process_time() - t0
    return cpu, out.stat().st_size, stats.frames + stats.json + stats.logs


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", type=Path, help="a run log (default: the largest complete log under logs/)")
    ap.add_argument("--seconds", type=float, default=60.0, help="replay the first S simulated seconds (default 60)")
    ap.add_argument("--flush-steps", type=int, default=1000, help="finish a chunk every N steps (default 1000)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per variant, median CPU (default 3)")
    a = ap.parse_args()
    path = a.log or find_log()
    if path is None:
        print("no log: run `heli-sitl run --scenario paper --log logs/paper.mcap` first")
        return 2
    frames, span = load_frames(path, a.seconds)
    steps = sum(1 for _k, _f, t in frames if t is not None) / len(PER_STEP)
    rate = len(frames) / span  # frames per simulated second
    scale = 180.0 / span
    print(f"log: {path}: {len(frames)} raw frames over {span:.1f} s of simulated time ({rate:.0f} frames/s, "
          f"{steps:.0f} steps); sizes scaled to 180 s; chunks finished every {a.flush_steps} steps")  # fmt: skip
    quarter = [f for f in frames if f[2] is None or f[2] % 4000 == 0]
    every = {"json_rates": dict.fromkeys(recorder.PER_STEP_MESSAGES)}
    none = {"json_rate_hz": 0, "json_rates": dict.fromkeys(recorder.PER_STEP_MESSAGES, 0)}
    variants = [
        ("JSON twin of every frame", frames, every),
        (f"per-step twins at {recorder.JSON_RATE_HZ:g} Hz (default)", frames, {}),
        ("default, mcap's own Writer.add_message", frames, {"writer": Writer}),
        ("raw frames only", frames, none),
        ("default, chunks 256 KiB", frames, {"chunk": 1 << 18}),
        ("default, chunks 4 MiB", frames, {"chunk": 1 << 22}),
        ("default, lz4", frames, {"compression": CompressionType.LZ4}),
        ("default, no compression", frames, {"compression": CompressionType.NONE}),
        ("250 Hz controller frames, default", quarter, {}),
        ("250 Hz controller frames, raw only", quarter, none),
    ]
    print(f"{'variant':42s} {'us/frame':>9s} {'% core at this rate':>20s} {'MB/180 s':>9s} {'index MB':>9s}")
    with tempfile.TemporaryDirectory() as tmp:
        for label, chosen, options in variants:
            options = dict(options)
            chunk = options.pop("chunk", channels.CHUNK_SIZE)
            compression = options.pop("compression", channels.COMPRESSION)
            writer = options.pop("writer", channels.LogWriter)
            saved = channels.CHUNK_SIZE, channels.COMPRESSION, channels.LogWriter
            channels.CHUNK_SIZE, channels.COMPRESSION, channels.LogWriter = chunk, compression, writer
            try:
                runs = [replay(chosen, Path(tmp) / "bench.mcap", a.flush_steps, **options) for _ in range(a.repeat)]
            finally:
                channels.CHUNK_SIZE, channels.COMPRESSION, channels.LogWriter = saved
            cpu = statistics.median(r[0] for r in runs)
            size, messages = runs[0][1], runs[0][2]
            per_frame = cpu / len(chosen)
            share = per_frame * len(chosen) / span  # CPU seconds per simulated second = of a core at 1x
            print(f"{label:42s} {per_frame * 1e6:9.1f} {share:19.0%} {size * scale / 1e6:9.1f} "
                  f"{messages * 16 * scale / 1e6:9.1f}")  # fmt: skip
    print("% core: CPU per simulated second, i.e. at real time; at N x real time multiply by N.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
