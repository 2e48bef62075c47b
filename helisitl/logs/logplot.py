"""``heli-log plot``: the figures of the paper's Section 5 (Figures 3-16) from a run log, as PNG.

One figure per constrained state (X, Y, Z, phi, theta, psi: Figures 3-5 and 7-9) with the state,
its desired signal, the safe reference (SPA + DSC output) and the time-varying bounds, over the
whole run and, below, over the first seconds where the controller converges; velocities and
rates against their filtered virtual controls (6, 10); the control inputs with their full-scale
limits (11); the tracking errors z1..z4 (12, 13); d1 and d2 against the HODO estimates and the
lumped disturbance the HODO actually estimates (14, 15); the 3-D path (16); and, not in the paper,
the amplitude spectra of phi, theta, psi after 10 s with their dominant oscillation marked
(``fig_angle_spectra``: a rocking the time plots hide); a user's controller's named signals, when its log has
them (``fig_signals``, :mod:`.logsignals`). SI units, angles
in degrees; every figure says which run it shows. Drawn with matplotlib's Agg canvas (no display).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from helisitl.analysis import metrics

from . import logseries, logsignals

DEG = 180.0 / math.pi
ZOOM_S = 10.0  # the lower panel of a state figure: the first seconds, where the errors converge
DPI = 110
MAX_SPANS = 200  # shaded violation intervals drawn per axis (a run outside all the time gets its first 200)
COLORS = {"state": "#1f4e9c", "desired": "#2ca02c", "ref": "#ff7f0e", "bound": "#c0392b", "est": "#8e44ad"}
AXES = (  # key, index in the series, name, symbol, unit, scale
    ("X", 0, "north position", "X", "m", 1.0),
    ("Y", 1, "east position", "Y", "m", 1.0),
    ("Z", 2, "down position (NED: negative is up)", "Z", "m", 1.0),
    ("phi", 3, "roll angle", "φ", "deg", DEG),
    ("theta", 4, "pitch angle", "θ", "deg", DEG),
    ("psi", 5, "yaw angle", "ψ", "deg", DEG),
)
FIGURE_NUMBERS = {"X": 3, "Y": 4, "Z": 5, "phi": 7, "theta": 8, "psi": 9}


def load(path, sysid: int | None = None) -> tuple[dict, str, bool]:
    """(series with the figure extras, a one-line description of the run, truncated) of a log (``sysid``: of that
    vehicle)."""
    series, log = logseries.load(path, extra=True, sysid=sysid)
    return series, describe_run(log.run, Path(path), log.truncated, series["lost"]), log.truncated


def describe_run(run: dict, path: Path, truncated: bool, lost: bool = False) -> str:
    parts = [run.get("run", path.stem)]
    if "scenario" in run:
        parts.append(f"scenario {run['scenario']}")
    if "seed" in run:
        parts.append(f"seed {run['seed']}")
    if "mode" in run:
        parts.append(run["mode"])
    text = ", ".join(parts)
    if lost:
        text += " — VEHICLE LOST"
    return text + (" — TRUNCATED LOG" if truncated else "")


def _new_figure(rows: int, height: float, title: str, run: str) -> tuple[Figure, list]:
    fig = Figure(figsize=(11, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = [fig.add_subplot(rows, 1, i + 1) for i in range(rows)]
    fig.suptitle(f"{title}\n{run}", fontsize=12)
    return fig, axes


def _save(fig: Figure, out: Path, name: str) -> Path:
    path = out / f"{name}.png"
    fig.savefig(path)
    return path


def _violation_spans(t: np.ndarray, outside: np.ndarray) -> list[tuple[float, float]]:
    """Contiguous intervals where ``outside`` holds, as (start, end) times."""
    if not outside.any():
        return []
    edges = np.diff(np.concatenate(([0], outside.astype(np.int8), [0])))
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    step = t[1] - t[0] if len(t) > 1 else 0.0
    return [(t[a], t[b - 1] + step) for a, b in zip(starts[:MAX_SPANS], ends[:MAX_SPANS], strict=True)]


def _state_panel(ax, t, s, i, scale, symbol, unit, legend: bool) -> None:
    low, up = s["low"][:, i] * scale, s["up"][:, i] * scale
    state = s["state"][:, i] * scale
    ax.fill_between(t, low, up, color=COLORS["bound"], alpha=0.06, linewidth=0)
    ax.plot(t, up, color=COLORS["bound"], lw=1.2, ls="--", label=f"{symbol}_up, {symbol}_low (bounds)")
    ax.plot(t, low, color=COLORS["bound"], lw=1.2, ls="--")
    ax.plot(t, s["desired"][:, i] * scale, color=COLORS["desired"], lw=1.0, ls=":", label=f"{symbol}_d (desired)")
    ax.plot(t, s["ref"][:, i] * scale, color=COLORS["ref"], lw=1.4, label=f"{symbol}_r (safe reference)")
    ax.plot(t, state, color=COLORS["state"], lw=1.0, label=f"{symbol} (state)")
    for k, (a, b) in enumerate(_violation_spans(t, (state < low) | (state > up))):
        ax.axvspan(a, b, color=COLORS["bound"], alpha=0.25, linewidth=0, label="outside the bounds" if k == 0 else None)
    ax.set_ylabel(f"{symbol} ({unit})")
    ax.grid(True, alpha=0.3)
    if legend:
        ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), fontsize=9, ncol=5, frameon=False)


def padded_limits(*arrays, pad=0.08) -> tuple[float, float]:
    lo = min(float(np.nanmin(a)) for a in arrays)
    hi = max(float(np.nanmax(a)) for a in arrays)
    span = hi - lo if hi > lo else 1.0
    return lo - pad * span, hi + pad * span


def state_figure(s: dict, key: str, run: str, out: Path) -> Path:
    _key, i, name, symbol, unit, scale = next(a for a in AXES if a[0] == key)
    t = s["t"]
    number = FIGURE_NUMBERS[key]
    fig = Figure(figsize=(11, 7), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(3, 1)
    top, bottom = fig.add_subplot(grid[0:2, 0]), fig.add_subplot(grid[2, 0])
    fig.suptitle(f"Fig. {number} style: {symbol}, {name}: state, desired signal, safe reference and "
                 f"time-varying bounds\n{run}", fontsize=12)  # fmt: skip
    _state_panel(top, t, s, i, scale, symbol, unit, legend=True)
    # the desired attitude comes out of the thrust extraction and can swing far at start-up:
    # scale to what is constrained (state, safe reference, bounds) and let it run off the panel
    top.set_ylim(*padded_limits(*(s[k][:, i] * scale for k in ("state", "ref", "low", "up")), pad=0.05))
    first = t <= t[0] + ZOOM_S
    _state_panel(bottom, t[first], {k: s[k][first] for k in ("low", "up", "state", "desired", "ref")},
                 i, scale, symbol, unit, legend=False)  # fmt: skip
    # keep the zoom on the state and its references: a far bound would flatten them
    near = [s[k][first, i] * scale for k in ("state", "ref")]
    bottom.set_ylim(*padded_limits(*near, pad=0.25))
    bottom.set_title(f"first {ZOOM_S:g} s", fontsize=9, loc="left")
    bottom.set_xlabel("time (s)")
    return _save(fig, out, f"fig{number:02d}_{key}")


def _multi(s, run, out, name, title, rows, height=8.0) -> Path:
    """A figure of stacked panels; ``rows`` = [(ylabel, [(values, label, style), ...]), ...]."""
    fig, axes = _new_figure(len(rows), height, title, run)
    for ax, (ylabel, lines) in zip(axes, rows, strict=True):
        for values, label, style in lines:
            ax.plot(s["t"], values, label=label, **style)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8, ncol=len(lines), framealpha=0.85)
    axes[-1].set_xlabel("time (s)")
    return _save(fig, out, name)


def _solid(color, lw=1.0):
    return {"color": color, "lw": lw}


def _dashed(color, lw=1.2):
    return {"color": color, "lw": lw, "ls": "--"}


def velocity_figure(s, run, out) -> Path:
    names = ("V_X (north)", "V_Y (east)", "V_Z (down)")
    rows = [(f"{n} (m/s)", [(s["velocity_ref"][:, k], "commanded (filtered virtual control δ2)",
                             _dashed(COLORS["ref"])),
                            (s["velocity"][:, k], "state", _solid(COLORS["state"]))])
            for k, n in enumerate(names)]  # fmt: skip
    return _multi(s, run, out, "fig06_velocity", "Fig. 6 style: velocities (NED) and their commands", rows)


def rates_figure(s, run, out) -> Path:
    names = ("p (roll rate)", "q (pitch rate)", "r (yaw rate)")
    rows = [(f"{n} (deg/s)", [(s["rates_ref"][:, k] * DEG, "commanded (filtered virtual control δ4)",
                               _dashed(COLORS["ref"])),
                              (s["rates"][:, k] * DEG, "state", _solid(COLORS["state"]))])
            for k, n in enumerate(names)]  # fmt: skip
    return _multi(s, run, out, "fig10_angular_velocity", "Fig. 10 style: body rates and their commands", rows)


def controls_figure(s, run, out) -> Path:
    thrust_fs, torque_fs = s["thrust_fullscale"], s["torque_fullscale"]
    limit = {"color": COLORS["bound"], "lw": 1.0, "ls": ":"}
    n = len(s["t"])
    rows = [("T_mr (kN)", [(s["thrust"] / 1e3, "main rotor thrust", _solid(COLORS["state"])),
                           (np.full(n, thrust_fs / 1e3), "full scale", limit)])]  # fmt: skip
    for k, axis in enumerate("XYZ"):
        rows.append((f"Σ_{axis} (kN·m)", [(s["torque"][:, k] / 1e3, f"torque about body {axis.lower()}",
                                           _solid(COLORS["state"])),
                                          (np.full(n, torque_fs / 1e3), "± full scale", limit),
                                          (np.full(n, -torque_fs / 1e3), None, limit)]))  # fmt: skip
    return _multi(s, run, out, "fig11_control_inputs", "Fig. 11 style: control inputs", rows, height=9.0)


def _xyz_rows(values, unit, symbol, scale=1.0):
    colors = ("#1f4e9c", "#2ca02c", "#c0392b")
    return [(f"{symbol} {axis} ({unit})", [(values[:, k] * scale, f"{symbol} {axis}", _solid(colors[k]))])
            for k, axis in enumerate(("x", "y", "z"))]  # fmt: skip


def errors_figures(s, run, out) -> list[Path]:
    position = _multi(s, run, out, "fig12_position_errors",
                      "Fig. 12 style: position subsystem tracking errors z1 = P − δ1 (m), z2 = V − δ2 (m/s)",
                      [("z1 (m)", [(s["z1"][:, k], f"z1 {a}", _solid(c)) for k, (a, c) in
                                   enumerate(zip("XYZ", ("#1f4e9c", "#2ca02c", "#c0392b"), strict=True))]),
                       ("z2 (m/s)", [(s["z2"][:, k], f"z2 {a}", _solid(c)) for k, (a, c) in
                                     enumerate(zip("XYZ", ("#1f4e9c", "#2ca02c", "#c0392b"), strict=True))])],
                      height=6.5)  # fmt: skip
    attitude = _multi(s, run, out, "fig13_attitude_errors",
                      "Fig. 13 style: attitude subsystem tracking errors z3 = Ω − δ3 (deg), z4 = μ − δ4 (deg/s)",
                      [("z3 (deg)", [(s["z3"][:, k] * DEG, f"z3 {a}", _solid(c)) for k, (a, c) in
                                     enumerate(zip("φθψ", ("#1f4e9c", "#2ca02c", "#c0392b"), strict=True))]),
                       ("z4 (deg/s)", [(s["z4"][:, k] * DEG, f"z4 {a}", _solid(c)) for k, (a, c) in
                                       enumerate(zip("pqr", ("#1f4e9c", "#2ca02c", "#c0392b"), strict=True))])],
                      height=6.5)  # fmt: skip
    return [position, attitude]


def disturbance_figure(s, run, out, key: str, number: int, unit: str) -> Path:
    rows = []
    for k, axis in enumerate("XYZ"):
        rows.append((f"{key} {axis} ({unit})", [
            (s[f"{key}_lumped"][:, k], f"D{key[1]} = {key} + Δf − φ̂ (what the HODO estimates)",
             {"color": "#7f8c8d", "lw": 1.0}),
            (s[key][:, k], f"{key} (external disturbance)", _dashed(COLORS["desired"], 1.4)),
            (s[f"{key}_hat"][:, k], f"{key}_hat (HODO estimate)", _solid(COLORS["est"], 1.0)),
        ]))  # fmt: skip
    return _multi(s, run, out, f"fig{number:02d}_{key}", f"Fig. {number} style: {key} and its HODO estimate", rows)


def trajectory_figure(s, run, out) -> Path:
    fig = Figure(figsize=(9, 8), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d")
    fig.suptitle(f"Fig. 16 style: three-dimensional trajectory\n{run}", fontsize=12)
    p, d, r = s["state"][:, 0:3], s["desired"][:, 0:3], s["ref"][:, 0:3]
    ax.plot(d[:, 0], d[:, 1], -d[:, 2], color=COLORS["desired"], lw=1.0, ls=":", label="desired P_d")
    ax.plot(r[:, 0], r[:, 1], -r[:, 2], color=COLORS["ref"], lw=1.4, label="safe reference P_r")
    ax.plot(p[:, 0], p[:, 1], -p[:, 2], color=COLORS["state"], lw=1.0, label="flown path P")
    ax.scatter(*p[0, 0:2], -p[0, 2], color="black", s=25, label="start")
    ax.set_xlabel("X north (m)")
    ax.set_ylabel("Y east (m)")
    ax.set_zlabel("height −Z (m)")
    ax.legend(loc="upper left", fontsize=9)
    return _save(fig, out, "fig16_trajectory")


def spectra_figure(s, run, out, settle: float = 10.0) -> Path:
    """Amplitude spectra of the three angles after ``settle`` s, dominant peak above 0.2 Hz marked."""
    t = np.asarray(s["t"], float)
    after = t >= settle
    if np.count_nonzero(after) < 16:  # a short run: use all of it
        after = np.ones_like(t, bool)
    dt = float(s["dt"])
    fig, axes = _new_figure(3, 8.0, f"Angle spectra after {settle:g} s (amplitude, Hann window)", run)
    for ax, (_key, i, name, symbol, unit, scale) in zip(axes, AXES[3:], strict=True):
        x = np.asarray(s["state"], float)[after, i] * scale
        f, amp = metrics.spectrum(x, dt)
        keep = (f > 0) & (f <= 50.0)
        ax.loglog(f[keep], np.maximum(amp[keep], 1e-6), color=COLORS["state"], lw=0.8, label=f"{symbol} spectrum")
        peak = metrics.dominant_oscillation(x, dt)
        if peak is not None:
            ax.axvline(
                peak[0],
                color=COLORS["bound"],
                lw=1.0,
                ls=":",
                label=f"dominant above {metrics.OSC_FMIN_HZ:g} Hz: {peak[0]:.2f} Hz, {peak[1]:.2f} {unit}",
            )
        ax.axvspan(f[keep][0] if keep.any() else 1e-3, metrics.OSC_FMIN_HZ, color="#dddddd", alpha=0.5,
                   label="trajectory and disturbance band")  # fmt: skip
        ax.set_ylabel(f"{symbol} amplitude ({unit})")
        ax.set_title(name, fontsize=10, loc="left")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="lower left", fontsize=8)
    axes[-1].set_xlabel("frequency (Hz)")
    return _save(fig, out, "fig_angle_spectra")


def signals_figure(t: np.ndarray, signals: dict, names: list[str], run: str, out: Path) -> Path:
    """One panel per signal of ``names`` against time: ``fig_signals.png`` in ``out``."""
    fig, axes = _new_figure(len(names), max(2.5, 1.6 * len(names)), "controller signals (HELI_CTRL_USER)", run)
    for ax, name in zip(axes, names, strict=True):
        ax.plot(t, signals[name], label=name, **_solid("#1f4e9c"))
        ax.set_ylabel(name)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    return _save(fig, out, "fig_signals")


def plot_all(path, out_dir, signals: str | None = None, sysid: int | None = None) -> tuple[list[Path], bool]:
    """Every figure of a log into ``out_dir``; returns (paths, truncated). ``signals``: the user's controller's
    signals to draw, comma-separated (None: all it has, none when it has none; LogError naming an unknown one);
    ``sysid``: that vehicle's (None: the first source of each channel)."""
    s, run, truncated = load(path, sysid)
    t_signals, published = logsignals.read_signals(path, sysid)
    chosen = logsignals.pick(published, signals) if signals is not None or published else []
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [signals_figure(t_signals, published, chosen, run, out)] if chosen else []
    paths += [state_figure(s, key, run, out) for key in ("X", "Y", "Z")]
    paths.append(velocity_figure(s, run, out))
    paths += [state_figure(s, key, run, out) for key in ("phi", "theta", "psi")]
    paths.append(rates_figure(s, run, out))
    paths.append(controls_figure(s, run, out))
    paths += errors_figures(s, run, out)
    paths.append(disturbance_figure(s, run, out, "d1", 14, "m/s²"))
    paths.append(disturbance_figure(s, run, out, "d2", 15, "rad/s²"))
    paths.append(trajectory_figure(s, run, out))
    paths.append(spectra_figure(s, run, out))
    return sorted(paths), truncated
