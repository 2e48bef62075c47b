"""``heli-sitl compare``: every registered controller on one scenario, side by side.

Table 3 / Figure 17 of the paper, extended with the observers of [25] and [43] and a cascaded
PID (autopilot/registry.py), and any user's controller named (autopilot.plugins: its rows beside
them). Every controller flies in process, in worker processes (spawned,
``--jobs``): seed 1 of each is written as an MCAP log (the recorder's channels) and the logs go
through ``heli-log report`` (report.md with Table 3 and fig17_X.png); seeds 1..N are scored with
the same metrics and summarised as medians and worst cases in the same report. ``--set GAIN=V`` sets a
gain of the shipped ones, ``--set NAME.PARAM=V`` a parameter of the compared user's controller NAME
(:func:`split_sets`: in its declared range, refused before any run otherwise).

``score`` is the one objective: the comparison ranks by it and bench/tune_pid.py tunes the PID
on it. Worst position error after settling, plus a tenth of the worst position convergence
time, plus ten times the time outside any bound, plus 1000 if the vehicle is lost:

    J = max_{X,Y,Z} max|e| (m) + 0.1 max_{X,Y,Z} t_conv (s; the duration if never) + 10 t_out (s) + 1000 lost
"""

from __future__ import annotations

import json
import math
import multiprocessing
import statistics
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from autopilot import plugins
from autopilot.laws import registry
from autopilot.plugins import label_of
from helisitl.analysis import metrics
from helisitl.core.scenario import ScenarioError

PAPER_TABLE3 = {  # Ren et al. 2024, Table 3: max_t |X| (m), convergence time (s)
    "proposed": (12.5, 2.5), "no_fls": (13.0, 2.8), "no_hodo": (16.0, None), "ndo": (8.0, 10.0), "ftdo": (13.2, 2.0),
}  # fmt: skip


def score(m: dict) -> float:
    """The objective J above (lower is better)."""
    duration = m["duration_s"]
    errors = [m[a]["max_abs_error"] for a in ("X", "Y", "Z")]
    err = max(math.inf if e is None else e for e in errors)
    conv = max(duration if m[a]["convergence_time_s"] is None else m[a]["convergence_time_s"] for a in ("X", "Y", "Z"))
    outside = sum(m[a]["violation_time_s"] for a in metrics.AXES)
    return err + 0.1 * conv + 10.0 * outside + (1000.0 if m["lost"] else 0.0)


def fly(sc, name: str, duration: float, seed: int, params: dict | None = None):
    """(RunLog, metrics) of controller ``name`` on scenario ``sc``, in this process; ``params``: a user's
    controller's parameters set (``--set NAME.PARAM=V``, checked by :func:`split_sets`)."""
    from . import inprocess

    variant = sc.with_controller(name)
    variant.controller_overrides = params or None
    log = inprocess.run(variant, duration=duration, seed=seed)
    return log, metrics.compute(inprocess.series_from_runlog(log))


def split_sets(sc, overrides: dict, controllers) -> tuple[dict, dict[str, dict]]:
    """``--set`` values: (the gains', {controller: its parameters}): ``NAME.PARAM`` is parameter PARAM of the
    compared user's controller NAME (which may itself hold dots: the last one splits), in its declared range;
    ScenarioError naming what does not fit, before any run."""
    from autopilot import api

    gains, params = {}, {}
    for key, value in overrides.items():
        if "." not in key:
            gains[key] = value
            continue
        name, _, pname = key.rpartition(".")
        if name not in controllers:
            raise ScenarioError(f"--set {key}: {name!r} is not one of the compared controllers "
                                f"({', '.join(controllers)})")  # fmt: skip
        reg = plugins.resolve(name)
        if reg.built_in:
            raise ScenarioError(f"--set {key}: {name} is a shipped controller; its gains are set as --set GAIN=V")
        params.setdefault(name, {})[pname] = value
    for name, given in params.items():
        try:
            plugins.parameters_of(plugins.resolve(name), sc.controller.get(name), given)
        except api.ControllerError as exc:
            raise ScenarioError(f"--set: {exc}") from None
    return gains, params


def _job(scenario_arg: str, overrides: dict, name: str, duration: float, seed: int, log_path: str | None,
         params: dict | None = None) -> dict:  # fmt: skip
    """Worker: load, fly, score; write the MCAP log when ``log_path`` is given."""
    from helisitl.logs import logwrite

    from . import scenario

    sc = scenario.load(scenario_arg)
    if overrides:
        sc = sc.with_gains(**overrides)
    variant = sc.with_controller(name)
    log, m = fly(sc, name, duration, seed, params)
    if log_path is not None:
        meta = logwrite.runlog_metadata(variant, seed=seed, duration=duration, label=label_of(name), controller=name,
                                        overrides=json.dumps({**overrides, **{f"{name}.{k}": v for k, v in
                                                                              (params or {}).items()}}))  # fmt: skip
        logwrite.write_runlog(log, Path(log_path), meta, variant.gains.thrust_fullscale,
                              variant.gains.torque_fullscale)  # fmt: skip
    return m


def _median(values):
    finite = [v for v in values if v is not None]
    return statistics.median(finite) if len(finite) == len(values) and finite else None


def _worst(values):
    return None if any(v is None for v in values) else max(values)


def _row_values(m: dict) -> dict:
    return {
        "max_x": m["max_abs_position_m"][0],
        "err": max((m[a]["max_abs_error"] for a in ("X", "Y", "Z")), key=lambda v: -1 if v is None else v),
        "err_x": m["X"]["max_abs_error"],
        "conv_x": m["X"]["convergence_time_s"],
        "outside": sum(m[a]["violation_time_s"] for a in metrics.AXES),
        "thrust": m["max_thrust_N"] / 1000.0,
        "torque": m["max_torque_Nm"] / 1000.0,
        "obs": math.sqrt(sum(v * v for v in m["hodo_rms_error"]["d1"]))
        if None not in m["hodo_rms_error"]["d1"]
        else None,
        "score": score(m),
        "lost": 1.0 if m["lost"] else 0.0,
    }


def _num(v, digits):
    return "—" if v is None else f"{v:.{digits}f}"


COLUMNS = (("max_x", "max<sub>t</sub> \\|X\\| (m)", 2), ("err_x", "max \\|e<sub>X</sub>\\| after 10 s (m)", 3),
           ("err", "max \\|e<sub>P</sub>\\| after 10 s, X Y Z (m)", 3), ("conv_x", "X convergence (s)", 2),
           ("outside", "time outside bounds (s)", 3), ("thrust", "peak thrust (kN)", 1),
           ("torque", "peak torque (kN m)", 1), ("obs", "RMS \\|D̂<sub>1</sub> − D<sub>1</sub>\\| (m/s²)", 3),
           ("score", "score J", 3))  # fmt: skip


def seeds_table(results: dict[str, list[dict]]) -> str:
    """Markdown: per controller, the median and the worst case over the seeds of every column."""
    head = "| controller | " + " | ".join(f"{title} median / worst" for _, title, _ in COLUMNS) + " | lost |"
    lines = [head, "|" + "---|" * (len(COLUMNS) + 2)]
    for name, runs in results.items():
        rows = [_row_values(m) for m in runs]
        cells = []
        for key, _, digits in COLUMNS:
            values = [r[key] for r in rows]
            cells.append(f"{_num(_median(values), digits)} / {_num(_worst(values), digits)}")
        lost = sum(r["lost"] for r in rows)
        lines.append(f"| {label_of(name)} | " + " | ".join(cells) + f" | {lost:.0f} of {len(rows)} |")
    return "\n".join(lines)


def paper_table(seed1: dict[str, dict]) -> str:
    """Markdown: the paper's Table 3 beside this run's seed-1 figures."""
    lines = ["| controller | paper max<sub>t</sub> \\|X\\| (m) | paper convergence (s) | max<sub>t</sub> \\|X\\| (m) "
             "| X convergence (s) | max \\|e<sub>X</sub>\\| after 10 s (m) | time outside bounds (s) |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, m in seed1.items():
        paper = PAPER_TABLE3.get(name)
        p_x, p_c = ("—", "—") if paper is None else (_num(paper[0], 1), _num(paper[1], 1))
        r = _row_values(m)
        lines.append(f"| {label_of(name)} | {p_x} | {p_c} | {_num(r['max_x'], 2)} | {_num(r['conv_x'], 2)} "
                     f"| {_num(r['err_x'], 3)} | {r['outside']:.3f} |")  # fmt: skip
    return "\n".join(lines)


def compare(scenario_arg: str, overrides: dict, duration: float, seeds: list[int], out_dir: Path,
            controllers=registry.NAMES, jobs: int = 2, progress=None,
            params: dict[str, dict] | None = None) -> tuple[Path, dict]:  # fmt: skip
    """Fly every controller on every seed; write the logs of the first seed and the report. ``overrides``: the
    gains set; ``params``: user's controllers' parameters set, by controller (:func:`split_sets`)."""
    params = params or {}
    from helisitl.logs import logreport

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {name: out_dir / f"{name.replace(':', '_')}.mcap" for name in controllers}
    with ProcessPoolExecutor(max(1, jobs), mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {(name, seed): pool.submit(_job, scenario_arg, overrides, name, duration, seed,
                                             str(paths[name]) if seed == seeds[0] else None, params.get(name))
                   for seed in seeds for name in controllers}  # fmt: skip
        results = {name: [] for name in controllers}
        for (name, _seed), fut in futures.items():
            results[name].append(fut.result())
            if progress is not None:
                progress()
    report, _ = logreport.write_report([paths[n] for n in controllers], out_dir)
    seed1 = {name: runs[0] for name, runs in results.items()}
    text = report.read_text()
    text += "\n".join([
        "", f"## Beside the paper's Table 3 (seed {seeds[0]})", "",
        "The paper's figures are read from its Table 3 (its first column is max<sub>t</sub> |X|, E25); "
        "the paper gives no rows for 'without SPA' and the cascaded PID.", "",
        paper_table(seed1), "",
        f"## Over {len(seeds)} seed{'s' if len(seeds) > 1 else ''} ({', '.join(map(str, seeds))}), "
        f"{duration:g} s each: median / worst", "",
        "Worst = the largest value over the seeds (— for a convergence time: some seed never converged). "
        "Score J = max |e<sub>P</sub>| + 0.1 max t<sub>conv</sub> + 10 t<sub>outside</sub> + 1000 lost "
        "(helisitl/run/compare.py; the PID was tuned on it, bench/tune_pid.py). RMS |D̂<sub>1</sub> − D<sub>1</sub>|: "
        "the position-loop observer against the lumped disturbance after 10 s (for the PID, its velocity integrator; "
        "without an observer, D<sub>1</sub> itself).", "",
        seeds_table(results), "",
    ])  # fmt: skip
    report.write_text(text)
    (out_dir / "metrics.json").write_text(json.dumps({"seeds": seeds, "duration_s": duration, "results": results},
                                                     indent=1))  # fmt: skip
    return report, results
