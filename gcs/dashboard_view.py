"""``heli-gcs watch`` on a terminal: the dashboard of :mod:`gcs.dashboard` drawn with rich (the thin shell).

It reads through the :class:`gcs.Vehicle` the command made (its clock rule, its joined STATUSTEXTs) and, on
the bus, a few small lossy subscriptions of its own for what the Vehicle does not take: the controller's
HELI_CTRL_ATT, the autopilot's HELI_LINK_STATS and the simulator's HELI_SIM_TRUTH (a ring of a few samples
each: a dashboard that falls behind skips to the newest, and decodes a bounded amount a refresh). Over a
MAVLink URL it shows what the UDP bridge forwards (no HELI_CTRL_ATT or truth: their fields say ``-``).

The screen is redrawn :data:`REFRESH_HZ` times a wall second, in the terminal's alternate screen (what
``top`` does, so it works over SSH and in tmux), until ``duration`` simulated seconds or Ctrl-C.
"""

from __future__ import annotations

import time

from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from helisitl.protocol.constants import ANGLE_AXES, AUTOPILOT_COMPID, SIM_COMPID

from .dashboard import DashboardModel, DashboardState, bar, number, vector

REFRESH_HZ = 4.0
PUMP_S = 0.02  # wall seconds between two reads of the link
SIDE_CAPACITY = 8  # samples each side subscription holds (lossy: the newest)
MAX_BAR_WIDTH = 60
NEAR_POSITION_M, NEAR_ANGLE_RAD = 0.5, 0.087  # a margin under these is shown yellow (0.087 rad: 5 deg)
SIDE_STREAMS = ((AUTOPILOT_COMPID, "HELI_CTRL_ATT"), (AUTOPILOT_COMPID, "HELI_LINK_STATS"),
                (SIM_COMPID, "HELI_SIM_TRUTH"))  # fmt: skip


class Source:
    """The Vehicle's messages and texts, and on the bus the side streams, into a model."""

    def __init__(self, vehicle, model: DashboardModel):
        self.v, self.model = vehicle, model
        self.seen_texts = 0  # the texts the Vehicle already holds are shown too
        bus = getattr(vehicle.transport, "bus", None)
        sysid = vehicle.target[0]
        self.side = [] if bus is None else [bus.subscribe(f"{sysid}/{compid}/mav/{name}", capacity=SIDE_CAPACITY,
                                                          lossy=True) for compid, name in SIDE_STREAMS]  # fmt: skip

    def pump(self) -> None:
        msgs = self.v.pump()
        for sub in self.side:
            msgs += sub.drain(SIDE_CAPACITY * 64)
        for msg in msgs:
            self.model.note(msg)
        for text in self.v.new_texts(self.seen_texts):
            self.model.text(text)
        self.seen_texts = self.v.texts_received

    def close(self) -> None:
        for sub in self.side:
            sub.close()


def _angle(value, axis: int, digits: int = 3) -> str:
    """Angles in degrees on the screen (the CLI's unit), metres as they are."""
    if value is None or axis not in ANGLE_AXES:
        return number(value, digits)
    return number(value * 57.29577951308232, digits - 1)


def bar_width(columns: int) -> int:
    """Cells of the bars on a screen ``columns`` wide (the axis table's other columns take about 70)."""
    return max(10, min(MAX_BAR_WIDTH, columns - 72))


def render(state: DashboardState, columns: int = 160) -> Group:
    armed = {None: ("?", "yellow"), True: ("ARMED", "bold red"), False: ("disarmed", "green")}[state.armed]
    head = Text.assemble(("heli-gcs watch  ", "bold"), f"t={number(state.time_s)} s  ",
                         f"rtf x{number(state.rtf)}  ", f"mode {state.mode or '?'}  ", armed,
                         f"  messages {state.messages}")  # fmt: skip
    width = bar_width(columns)
    axes = Table(title="axes against their bounds (m; deg)", title_justify="left", expand=False)
    for name, justify in (("axis", "left"), ("value", "right"), ("lower", "right"), ("position in bounds", "left"),
                          ("upper", "right"), ("margin", "right"), ("track err", "right")):  # fmt: skip
        axes.add_column(name, justify=justify, no_wrap=True)
    for k, a in enumerate(state.axes):
        margin = a.margin
        near = NEAR_ANGLE_RAD if k in ANGLE_AXES else NEAR_POSITION_M
        style = "" if margin is None else "red" if margin < 0 else "yellow" if margin < near else ""
        axes.add_row(a.name, _angle(a.value, k), _angle(a.lower, k, 2), Text(bar(a, width), style=style),
                     _angle(a.upper, k, 2), Text(_angle(margin, k, 2), style=style), _angle(a.error, k, 4))  # fmt: skip
    hodo = Table(title="HODO estimates against truth (HELI_SIM_TRUTH)", title_justify="left")
    for name in ("disturbance", "estimate", "truth", "estimate - truth"):
        hodo.add_column(name, no_wrap=True)
    for name, hat, truth in (("d1", state.d1_hat, state.d1), ("d2", state.d2_hat, state.d2)):
        diff = None if hat is None or truth is None else tuple(h - t for h, t in zip(hat, truth, strict=True))
        hodo.add_row(name, vector(hat), vector(truth), vector(diff))
    link = Text("link counters (autopilot): " + ("-" if state.link is None else
                "  ".join(f"{k} {v}" for k, v in state.link.items())))  # fmt: skip
    texts = Table(title="last STATUSTEXT", title_justify="left", show_header=False, expand=False)
    texts.add_column("text", no_wrap=True, overflow="ellipsis", max_width=150)
    for text in state.texts or ("-",):
        texts.add_row(Text(text))
    return Group(head, axes, hodo, link, texts)


def run(vehicle, duration: float | None = None, console: Console | None = None) -> None:
    """The dashboard until ``duration`` simulated seconds have passed (None: until Ctrl-C)."""
    model = DashboardModel(vehicle.target[0])
    source = Source(vehicle, model)
    start = vehicle.time() or 0.0
    period = 1.0 / REFRESH_HZ
    try:
        with Live(console=console, screen=True, auto_refresh=False) as live:
            drawn = 0.0
            while duration is None or (vehicle.time() or 0.0) - start < duration:
                source.pump()
                if time.monotonic() - drawn >= period:
                    live.update(render(model.state(), live.console.width), refresh=True)
                    drawn = time.monotonic()
                time.sleep(PUMP_S)
    except KeyboardInterrupt:
        pass
    finally:
        source.close()
