"""``heli-sitl montecarlo``: run a batch, then write its summary, report, histograms and worst log.

    heli-sitl montecarlo --scenario paper --seeds 1000 [--jobs J] [--duration S]
                         [--vary mass_factor=0.9:1.1 ...] [--controller proposed|no_fls|no_hodo|no_spa]
                         [--cluster tcp://HOST:PORT] [--out DIR]

Output in DIR: summary.json, runs.json (every run's metrics), report.md with hist-*.png, and
worst-seed-N.mcap (the worst run flown again with its log, checked to give the batch's metrics).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import time
import uuid
from pathlib import Path

from helisitl.analysis import metrics
from helisitl.run import scenario as scenario_mod

from . import executors
from .montecarlo import CONTROLLERS, VARY_KEYS, MonteCarloError, Spec, default_jobs, parse_vary, summarise
from .options import parse_seeds


def parse_seed_arg(text: str) -> list[int]:
    """'1000' -> 1..1000; '5-9,42' -> [5, 6, 7, 8, 9, 42]."""
    text = text.strip()
    if text.isdigit():
        n = int(text)
        if n < 1:
            raise MonteCarloError("--seeds must be at least 1")
        return list(range(1, n + 1))
    seeds = parse_seeds(text)
    if not seeds or min(seeds) < 0:
        raise MonteCarloError(f"--seeds: no valid seeds in {text!r}")
    return sorted(set(seeds))


def add_parser(sub) -> None:
    mc = sub.add_parser("montecarlo", help="fly many seeds (and uncertain parameters); violation probabilities",
                        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    mc.add_argument("--scenario", default="paper", help="shipped name (paper, hover) or a TOML file")
    mc.add_argument("--seeds", default="100", help="N (seeds 1..N) or a list/range such as 1-50,99")
    mc.add_argument("--jobs", type=int, help=f"worker processes (default: all {default_jobs()} cores)")
    mc.add_argument("--duration", type=float, help="simulated seconds per run (default: the scenario's)")
    mc.add_argument("--vary", action="append", default=[], metavar="KEY=LOW:HIGH",
                    help="draw KEY uniformly per run; keys: " + ", ".join(VARY_KEYS))  # fmt: skip
    mc.add_argument(
        "--controller",
        default="proposed",
        help="controller variant: "
        + ", ".join(CONTROLLERS)
        + ", or a user's controller (heli-sitl controllers, package.module:attribute)",
    )
    mc.add_argument("--settle", type=float, default=10.0, help="metrics: errors counted after S s (default 10)")
    mc.add_argument("--cluster", metavar="ADDRESS", help="Dask scheduler address (tcp://127.0.0.1:8786)")
    mc.add_argument("--out", metavar="DIR", help="output directory (default logs/montecarlo-<scenario>-<id>)")
    mc.add_argument("--worst", type=int, default=5, help="how many worst seeds to list (default 5)")
    mc.add_argument("--no-log", action="store_true", help="do not fly the worst seed again for its MCAP log")
    mc.set_defaults(func=cmd_montecarlo)


def make_spec(a) -> Spec:
    sc = scenario_mod.load(a.scenario)
    if a.controller not in CONTROLLERS:  # a user's controller: refused here, before any worker starts
        try:
            sc.with_controller(a.controller)
        except scenario_mod.ScenarioError as exc:
            raise MonteCarloError(f"--controller: {exc} (variants: {', '.join(CONTROLLERS)})") from None
    duration = sc.duration if a.duration is None else a.duration
    if not duration > 0:
        raise MonteCarloError(f"--duration must be positive, got {duration}")
    vary = parse_vary(a.vary)
    return Spec(sc.raw, sc.source, float(duration), a.controller, tuple((k, *vary[k]) for k in sorted(vary)),
                float(a.settle))  # fmt: skip


def cmd_montecarlo(a) -> int:
    from tqdm import tqdm

    spec = make_spec(a)
    seeds = parse_seed_arg(a.seeds)
    jobs = default_jobs() if a.jobs is None else a.jobs
    if jobs < 1:
        raise MonteCarloError(f"--jobs must be at least 1, got {jobs}")
    out_dir = Path(a.out) if a.out else Path("logs") / f"montecarlo-{spec.scenario().name}-{uuid.uuid4().hex[:8]}"
    out_dir.mkdir(parents=True, exist_ok=True)
    where = f"Dask cluster {a.cluster}" if a.cluster else f"{jobs} local process{'es' if jobs > 1 else ''}"
    print(f"montecarlo: {len(seeds)} runs of {spec.scenario().name} ({spec.duration:g} s, controller "
          f"{spec.controller}) on {where}", file=sys.stderr)  # fmt: skip
    records, interrupted = [], False
    previous_term = signal.signal(signal.SIGTERM, _terminate)  # kill PID: stop like Ctrl-C, keep the summary
    start = time.perf_counter()
    bar = tqdm(total=len(seeds), unit="run", desc="montecarlo", file=sys.stderr, smoothing=0.05)

    def on_result(rec):
        records.append(rec)
        bar.update(1)
        elapsed = time.perf_counter() - start
        bar.set_postfix_str(f"{sum(r['steps'] for r in records) / max(elapsed, 1e-9) / 1e6:.2f} M seed-steps/s",
                            refresh=False)  # fmt: skip

    try:
        if a.cluster:
            executors.run_dask(spec, seeds, a.cluster, on_result)
        else:
            executors.run_local(spec, seeds, jobs, on_result)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
        signal.signal(signal.SIGTERM, previous_term)
    wall = time.perf_counter() - start
    summary = summarise(records, spec, a.scenario, len(seeds), worst=a.worst)
    summary.update(interrupted=interrupted, wall_s=wall, executor=where,
                   seed_steps_per_s=summary["steps"] / wall if wall > 0 else None,
                   load_average=list(os.getloadavg()))  # fmt: skip
    write_outputs(out_dir, summary, records)
    print(text_summary(summary))
    if interrupted:
        print(f"montecarlo: interrupted after {len(records)} of {len(seeds)} runs; summary of those in {out_dir}/",
              file=sys.stderr)  # fmt: skip
        return 130
    if not a.no_log and summary["worst"]:
        write_worst_log(out_dir, spec, summary, records)
        (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
        (out_dir / "report.md").write_text(markdown(summary))
    print(f"summary: {out_dir / 'summary.json'}\nreport: {out_dir / 'report.md'}")
    return 0


def _terminate(signum, frame):
    raise KeyboardInterrupt


def write_outputs(out_dir: Path, summary: dict, records: list[dict]) -> None:
    (out_dir / "runs.json").write_text(json.dumps(sorted(records, key=lambda r: r["seed"])))
    summary["histograms"] = histograms(out_dir, records)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    (out_dir / "report.md").write_text(markdown(summary))


def write_worst_log(out_dir: Path, spec: Spec, summary: dict, records: list[dict]) -> None:
    """Fly the worst seed again with the full log (inprocess.run), check its metrics, write the MCAP."""
    from helisitl.analysis import online_metrics
    from helisitl.logs import logwrite
    from helisitl.run import inprocess

    from .montecarlo import draw, perturbed

    worst = summary["worst"][0]
    seed = worst["seed"]
    sc = perturbed(spec.scenario(), draw(seed, spec.vary_dict()))
    log = inprocess.run(sc, duration=spec.duration, seed=seed)
    replayed = online_metrics.contract(metrics.compute(inprocess.series_from_runlog(log), settle=spec.settle))
    batch = next(r for r in records if r["seed"] == seed).get("metrics")
    path = out_dir / f"worst-seed-{seed}.mcap"
    meta = logwrite.runlog_metadata(sc, seed=seed, duration=spec.duration, label=f"montecarlo worst seed {seed}",
                                    vary=json.dumps(worst["params"]), controller=spec.controller)  # fmt: skip
    logwrite.write_runlog(log, path, meta, sc.gains.thrust_fullscale, sc.gains.torque_fullscale)
    summary["worst_log"] = {"path": path.name, "replay_metrics_equal": _same(replayed, batch)}


def _same(a, b) -> bool:
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def histograms(out_dir: Path, records: list[dict]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r["metrics"] for r in records if "metrics" in r]
    names = []
    for key, label in (("max_abs_error", "max |error| after settling"), ("convergence_time_s", "convergence time (s)"),
                       ("min_margin", "minimum margin to a bound")):  # fmt: skip
        fig, axes = plt.subplots(2, 3, figsize=(11, 6))
        for ax, axis in zip(axes.flat, metrics.AXES, strict=True):
            values = [m[axis][key] for m in ok if m[axis][key] is not None and math.isfinite(m[axis][key])]
            ax.hist(values, bins=40, color="tab:blue" if key != "min_margin" else "tab:green")
            unit = "m" if axis in "XYZ" else "deg"
            ax.set_title(f"{axis} ({unit if key != 'convergence_time_s' else 's'})", fontsize=10)
            if key == "min_margin":
                ax.axvline(0.0, color="tab:red", lw=1)
        fig.suptitle(f"{label}, {len(ok)} runs")
        fig.subplots_adjust(left=0.06, right=0.98, bottom=0.07, top=0.88, wspace=0.25, hspace=0.35)
        name = f"hist-{key}.png"
        fig.savefig(out_dir / name, dpi=90)
        plt.close(fig)
        names.append(name)
    return names


def _f(v, digits=4):
    return "-" if v is None else f"{v:.{digits}g}"


def text_summary(s: dict) -> str:
    lines = [f"{s['runs_scored']} runs scored ({len(s['diverged'])} diverged, {len(s['failed'])} failed) in "
             f"{s['wall_s']:.1f} s, {s['seed_steps_per_s'] / 1e6:.2f} M seed-steps/s",
             f"{'axis':<6}{'P(violation)':>13}{'95% CI':>20}{'max err med':>13}{'p95':>10}{'max':>10}"
             f"{'conv p95 (s)':>13}{'margin min':>12}"]  # fmt: skip
    for axis, a in s["axes"].items():
        lo, hi = a["ci95"]
        lines.append(f"{axis:<6}{_f(a['p_violation']):>13}{f'[{lo:.4f}, {hi:.4f}]':>20}"
                     f"{_f(a['max_abs_error'].get('median')):>13}{_f(a['max_abs_error'].get('p95')):>10}"
                     f"{_f(a['max_abs_error'].get('max')):>10}{_f(a['convergence_time_s'].get('p95')):>13}"
                     f"{_f(a['min_margin'].get('min')):>12}")  # fmt: skip
    any_ = s["any_axis"]
    lines.append(f"any axis: {any_['violations']} of {s['runs_scored']}, CI95 [{any_['ci95'][0]:.4f}, "
                 f"{any_['ci95'][1]:.4f}]")  # fmt: skip
    for w in s["worst"][:3]:
        lines.append(f"worst seed {w['seed']}: {w['replay']}")
    return "\n".join(lines)


def markdown(s: dict) -> str:
    vary = ", ".join(f"{k} in [{lo:g}, {hi:g}]" for k, (lo, hi) in s["vary"].items()) or "none (noise seeds only)"
    out = [f"# Monte Carlo: {s['scenario']}, controller {s['controller']}", "",
           f"- runs: {s['runs_scored']} scored of {s['runs_requested']} requested"
           + (" (INTERRUPTED)" if s["interrupted"] else ""),
           f"- duration {s['duration_s']:g} s per run; uncertain parameters: {vary}",
           f"- diverged (NaN or vehicle lost, counted as a violation on every axis): {len(s['diverged'])}"
           + (f" (seeds {', '.join(map(str, s['diverged'][:20]))})" if s["diverged"] else ""),
           f"- failed (raised): {len(s['failed'])}",
           f"- wall {s['wall_s']:.1f} s on {s['executor']}, {s['seed_steps_per_s'] / 1e6:.2f} M seed-steps/s, "
           f"load average {', '.join(f'{v:.2f}' for v in s['load_average'])}", "",
           "## Probability of leaving a bound (at least once during a run)", "",
           f"Interval: {s['interval']}.", "",
           "| axis | violations | P | 95 % interval | max error median / p95 / max | convergence s median / p95 / "
           "max (never) | min margin median / p5 / min |",
           "|---|---|---|---|---|---|---|"]  # fmt: skip
    for axis, a in s["axes"].items():
        e, c, m = a["max_abs_error"], a["convergence_time_s"], a["min_margin"]
        out.append(f"| {axis} ({a['unit']}) | {a['violations']} | {_f(a['p_violation'])} | "
                   f"[{a['ci95'][0]:.4f}, {a['ci95'][1]:.4f}] | {_f(e.get('median'))} / {_f(e.get('p95'))} / "
                   f"{_f(e.get('max'))} | {_f(c.get('median'))} / {_f(c.get('p95'))} / {_f(c.get('max'))} "
                   f"({a['never_converged']}) | {_f(m.get('median'))} / {_f(m.get('p5'))} / "
                   f"{_f(m.get('min'))} |")  # fmt: skip
    any_ = s["any_axis"]
    out += ["", f"Any axis: {any_['violations']} runs, P = {_f(any_['p'])}, 95 % interval "
            f"[{any_['ci95'][0]:.4f}, {any_['ci95'][1]:.4f}].", "", "## Worst seeds", ""]  # fmt: skip
    for w in s["worst"]:
        if "error" in w:
            out.append(f"- seed {w['seed']}: FAILED: {w['error']}")
            continue
        outside = sum(w["violation_time_s"].values())
        margin = min((v for v in w["min_margin"].values() if v is not None), default=None)
        params = ", ".join(f"{k} = {v:.4f}" for k, v in w["params"].items())
        out.append(f"- seed {w['seed']}{' (DIVERGED)' if w['diverged'] else ''}: {outside:.3f} s outside, "
                   f"smallest margin {_f(margin)}{'; ' + params if params else ''}  ")  # fmt: skip
        out.append(f"  `{w['replay']}`")
    if "worst_log" in s:
        wl = s["worst_log"]
        out += ["", f"Worst run's log: [{wl['path']}]({wl['path']}) (flown again with the full log; its metrics "
                f"{'equal' if wl['replay_metrics_equal'] else 'DIFFER FROM'} the batch's)."]  # fmt: skip
    out += ["", "## Histograms", ""]
    out += [f"![{name}]({name})" for name in s.get("histograms", [])]
    return "\n".join(out) + "\n"
