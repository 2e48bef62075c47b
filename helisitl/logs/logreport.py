"""``heli-log report``: several runs side by side (the paper's Table 3 and Figure 17).

Writes ``report.md`` into the output directory: a Table 3 style table (max_t |X|, X convergence
time, time outside the bounds, peak thrust and torque, per run), a table of every axis, the runs' metadata, and the
Figure 17 style overlay ``fig17_X.png`` (X of every run with the desired X and the bounds).
Each run is named by its metadata (``run``, which ``heli-sitl run --ablations`` sets) or else
by its file name. Metrics are those of ``heli-log metrics`` with the same settle time and
tolerances. Bounds and desired signal in the overlay are the first run's (the runs of one
scenario share them; the report says so when scenarios differ).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from helisitl.analysis import metrics

from . import logplot

RUN_COLORS = ("#1f4e9c", "#ff7f0e", "#2ca02c", "#8e44ad", "#17becf", "#7f7f7f", "#bcbd22", "#e377c2")


class Run:
    def __init__(self, path: Path, series: dict, label: str, meta: dict, truncated: bool, m: dict):
        self.path, self.series, self.label, self.meta, self.truncated, self.metrics = \
            path, series, label, meta, truncated, m  # fmt: skip


def load_runs(paths, settle: float, tol_pos: float, tol_deg: float) -> list[Run]:
    from . import logseries

    runs, seen = [], {}
    for p in paths:
        path = Path(p)
        s, log = logseries.load(path, extra=True)
        label = log.run.get("run", path.stem)
        seen[label] = seen.get(label, 0) + 1
        if seen[label] > 1:
            label = f"{label} ({seen[label]})"
        m = metrics.compute(s, settle=settle, tol_pos=tol_pos, tol_deg=tol_deg)
        runs.append(Run(path, s, label, log.run, log.truncated, m))
    return runs


def _num(v, digits: int) -> str:
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{digits}f}"


def table3(runs: list[Run]) -> str:
    head = ("| run | max<sub>t</sub> \\|X\\| (m) | X convergence time (s) | max \\|e<sub>X</sub>\\| after settling (m) "
            "| time outside bounds, X Y Z (s) | time outside bounds, φ θ ψ (s) | peak thrust (kN) | peak torque (kN m) "
            "| note |")  # fmt: skip
    lines = [head, "|" + "---|" * 9]
    for r in runs:
        m = r.metrics
        viol_pos = sum(m[a]["violation_time_s"] for a in metrics.AXES[:3])
        viol_att = sum(m[a]["violation_time_s"] for a in metrics.AXES[3:])
        notes = [n for n, flag in (("vehicle lost", m["lost"]), ("truncated log", r.truncated)) if flag]
        lines.append(f"| {r.label} | {_num(m['max_abs_position_m'][0], 2)} | {_num(m['X']['convergence_time_s'], 3)} "
                     f"| {_num(m['X']['max_abs_error'], 3)} | {viol_pos:.3f} | {viol_att:.3f} "
                     f"| {_num(m['max_thrust_N'] / 1e3, 1)} | {_num(m['max_torque_Nm'] / 1e3, 1)} | "
                     f"{', '.join(notes)} |")  # fmt: skip
    return "\n".join(lines)


def axes_table(runs: list[Run]) -> str:
    units = {"X": "m", "Y": "m", "Z": "m", "phi": "deg", "theta": "deg", "psi": "deg"}
    lines = ["| run | axis | max \\|e\\| | RMS e | convergence (s) | outside bounds (s) | min margin |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in runs:
        for axis in metrics.AXES:
            a, u = r.metrics[axis], units[axis]
            lines.append(f"| {r.label} | {axis} | {_num(a['max_abs_error'], 4)} {u} | {_num(a['rms_error'], 4)} {u} "
                         f"| {_num(a['convergence_time_s'], 3)} | {a['violation_time_s']:.3f} "
                         f"| {_num(a['min_margin'], 3)} {u} |")  # fmt: skip
    return "\n".join(lines)


def _window(series: dict) -> tuple[float, float]:
    """The y range of the overlay: the bounds of X with half their gap as margin on each side, so
    that a run that flies away (lost, or without SPA) does not flatten the runs that do not."""
    low, up = float(np.nanmin(series["low"][:, 0])), float(np.nanmax(series["up"][:, 0]))
    gap = up - low if up > low else 1.0
    return low - 0.5 * gap, up + 0.5 * gap


def overlay_figure(runs: list[Run], out: Path) -> Path:
    fig = Figure(figsize=(11, 7), dpi=logplot.DPI, layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(3, 1)
    top, bottom = fig.add_subplot(grid[0:2, 0]), fig.add_subplot(grid[2, 0])
    first = runs[0].series
    fig.suptitle("Fig. 17 style: X (north position) under the different control schemes\n"
                 + ", ".join(f"{r.label}" for r in runs), fontsize=12)  # fmt: skip
    for ax, span in ((top, None), (bottom, logplot.ZOOM_S)):
        keep = slice(None) if span is None else first["t"] <= first["t"][0] + span
        t = first["t"][keep]
        ax.fill_between(t, first["low"][keep, 0], first["up"][keep, 0], color=logplot.COLORS["bound"], alpha=0.06,
                        linewidth=0)  # fmt: skip
        ax.plot(t, first["up"][keep, 0], color=logplot.COLORS["bound"], lw=1.2, ls="--", label="X_up, X_low (bounds)")
        ax.plot(t, first["low"][keep, 0], color=logplot.COLORS["bound"], lw=1.2, ls="--")
        ax.plot(t, first["desired"][keep, 0], color="black", lw=1.0, ls=":", label="X_d (desired)")
        for k, r in enumerate(runs):
            s = r.series
            sel = slice(None) if span is None else s["t"] <= s["t"][0] + span
            x = s["state"][:, 0]
            off = span is None and bool(((x < _window(first)[0]) | (x > _window(first)[1])).any())
            label = r.label + (" (lost)" if r.metrics["lost"] else "") + (" (leaves the plot)" if off else "")
            ax.plot(s["t"][sel], s["state"][sel, 0], color=RUN_COLORS[k % len(RUN_COLORS)], lw=1.1, label=label)
        ax.set_ylabel("X (m)")
        ax.grid(True, alpha=0.3)
    top.set_ylim(*_window(first))
    early = [r.series["state"][r.series["t"] <= r.series["t"][0] + logplot.ZOOM_S, 0] for r in runs]
    bottom.set_ylim(*logplot.padded_limits(*early, pad=0.15))  # the start-up of the runs, not the far bound
    top.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), fontsize=9, ncol=min(4, len(runs) + 2), frameon=False)
    bottom.set_title(f"first {logplot.ZOOM_S:g} s", fontsize=9, loc="left")
    bottom.set_xlabel("time (s)")
    path = out / "fig17_X.png"
    fig.savefig(path)
    return path


def _meta_lines(runs: list[Run]) -> list[str]:
    lines = ["| run | file | scenario | seed | duration (s) | mode | git revision |", "|---|---|---|---|---|---|---|"]
    for r in runs:
        m = r.meta
        lines.append(
            f"| {r.label} | `{r.path}` | {m.get('scenario', '?')} | {m.get('seed', '?')} "
            f"| {r.metrics['duration_s']:.3f} | {m.get('mode', '?')} | {m.get('git_revision', '?')[:12]} |"
        )
    return lines


def write_report(paths, out_dir, settle: float = 10.0, tol_pos: float = 0.1,
                 tol_deg: float = 1.0) -> tuple[Path, list[Run]]:  # fmt: skip
    runs = load_runs(paths, settle, tol_pos, tol_deg)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figure = overlay_figure(runs, out)
    scenarios = {r.meta.get("scenario") for r in runs}
    text = [
        "# heli-sitl runs side by side",
        "",
        f"Metrics of ARCHITECTURE.md (`heli-log metrics`): errors are state minus safe reference, after "
        f"{settle:g} s of settling; convergence is the first time after which the error stays below "
        f"{tol_pos:g} m / {tol_deg:g} deg; max<sub>t</sub> |X| is over the whole run (the first column of "
        f"the paper's Table 3).",
        "",
        "## Table 3 style: X axis",
        "",
        table3(runs),
        "",
        f"![Figure 17 style: X of every run]({figure.name})",
        "",
    ]
    if len(scenarios) > 1:
        text += ["The runs fly different scenarios; the bounds and desired X drawn are the first run's.", ""]
    text += ["## Every axis", "", axes_table(runs), "", "## Runs", "", *_meta_lines(runs), ""]
    report = out / "report.md"
    report.write_text("\n".join(text))
    return report, runs
