"""Mission files: QGC WPL 110 (read and written with pymavlink.mavwp) and a readable TOML form.

QGC WPL 110 is the plain-text format of QGroundControl, MAVProxy and Mission Planner: one item
per line, ``seq current frame command p1 p2 p3 p4 x y z autocontinue``. Unlike ArduPilot, this
autopilot does not take item 0 as the home position: every line is flown.

The readable form (TOML; YAML too when PyYAML is installed) lists the items in order:

    frame = "local"              # local: x north, y east (m); global: lat, lon (deg)
    [[item]]
    waypoint = [5.0, 0.0, 10.0]  # x, y, alt (m above the origin; z = -alt), or lat, lon, alt
    hold = 2.0                   # s (optional)
    radius = 0.5                 # acceptance radius, m (optional; 0 = the vehicle's default)
    yaw = 90                     # deg (optional; absent = keep the heading)
    [[item]]
    speed = 2.0                  # DO_CHANGE_SPEED, m/s
    [[item]]
    loiter = [5.0, 5.0, 10.0]
    seconds = 5
    [[item]]
    land = [0.0, 0.0]            # x, y (the ground below); or [x, y, alt]
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

from .items import FRAME_GLOBAL_RELATIVE_ALT_INT, FRAME_LOCAL_NED, MissionItem

QGC_HEADER = "QGC WPL 110"
FRAMES = {"local": FRAME_LOCAL_NED, "global": FRAME_GLOBAL_RELATIVE_ALT_INT}
KINDS = ("waypoint", "loiter", "land", "speed")


class MissionFileError(ValueError):
    """A mission file that cannot be used; the message names the file, the item and the problem."""


def load(path) -> list[MissionItem]:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise MissionFileError(f"{path}: cannot read: {exc.strerror}") from None
    if text.startswith("QGC WPL"):
        return _load_qgc(path)
    if path.suffix.lower() in (".yaml", ".yml"):
        try:
            import yaml
        except ImportError:
            raise MissionFileError(f"{path}: YAML mission files need PyYAML (pip install pyyaml); "
                                   "TOML works without it") from None  # fmt: skip
        try:
            raw = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise MissionFileError(f"{path}: not valid YAML: {exc}") from None
    else:
        try:
            raw = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise MissionFileError(f"{path}: neither QGC WPL 110 nor valid TOML: {exc}") from None
    return from_dict(raw, str(path))


def _load_qgc(path: Path) -> list[MissionItem]:
    from helisitl.protocol import dialect

    dialect.load()
    from pymavlink import mavwp

    loader = mavwp.MAVWPLoader()
    try:
        loader.load(str(path))
    except (mavwp.MAVWPError, ValueError, IndexError) as exc:
        raise MissionFileError(f"{path}: not a usable QGC WPL file: {exc}") from None
    return [MissionItem(w.command, w.frame, w.param1, w.param2, w.param3, w.param4, w.x, w.y, w.z, w.autocontinue)
            for w in (loader.wp(i) for i in range(loader.count()))]  # fmt: skip


def save_qgc(items, path) -> None:
    from helisitl.protocol import dialect

    mod = dialect.load()
    from pymavlink import mavwp

    loader = mavwp.MAVWPLoader()
    for seq, it in enumerate(items):
        loader.add(mod.MAVLink_mission_item_message(1, 1, seq, it.frame, it.command, int(seq == 0), it.autocontinue,
                                                    it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z,
                                                    0))  # fmt: skip
    loader.save(str(path))


def from_dict(raw, source: str = "<mission>") -> list[MissionItem]:
    if not isinstance(raw, dict):
        raise MissionFileError(f"{source}: expected a table with 'frame' and a list 'item'")
    frame_name = raw.get("frame", "local")
    if frame_name not in FRAMES:
        raise MissionFileError(f"{source}: frame must be one of {', '.join(FRAMES)}, not {frame_name!r}")
    frame = FRAMES[frame_name]
    entries = raw.get("item", [])
    if not isinstance(entries, list) or not entries:
        raise MissionFileError(f"{source}: no [[item]] entries")
    return [_item(entry, frame, f"{source}: item {i}") for i, entry in enumerate(entries)]


def _number(entry, key, where, default=None) -> float:
    value = entry.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MissionFileError(f"{where}: {key} must be a number, not {value!r}")
    if not math.isfinite(value):
        raise MissionFileError(f"{where}: {key} must be finite")
    return float(value)


def _point(entry, key, frame, where, needs_alt=True) -> tuple[float, float, float]:
    value = entry[key]
    if not isinstance(value, list) or len(value) not in ((3,) if needs_alt else (2, 3)):
        shape = "[x, y, alt]" if frame == FRAME_LOCAL_NED else "[lat, lon, alt]"
        raise MissionFileError(f"{where}: {key} must be {shape}{'' if needs_alt else ' or without alt'}")
    numbers = [_number({"v": v}, "v", f"{where}: {key}") for v in value]
    a, b = numbers[0], numbers[1]
    alt = numbers[2] if len(numbers) == 3 else 0.0
    return (a, b, 0.0 - alt) if frame == FRAME_LOCAL_NED else (a, b, alt)  # 0.0 - alt: no "-0" for the ground


def _item(entry, frame, where) -> MissionItem:
    if not isinstance(entry, dict):
        raise MissionFileError(f"{where}: expected a table")
    kinds = [k for k in KINDS if k in entry]
    if len(kinds) != 1:
        raise MissionFileError(f"{where}: give exactly one of {', '.join(KINDS)}")
    kind = kinds[0]
    known = {kind, "hold", "radius", "yaw", "seconds"}
    unknown = sorted(set(entry) - known)
    if unknown:
        raise MissionFileError(f"{where}: unknown key {unknown[0]!r}")
    yaw = None if "yaw" not in entry else _number(entry, "yaw", where)
    if kind == "speed":
        return MissionItem.speed(_number(entry, "speed", where))
    if kind == "land":
        x, y, z = _point(entry, "land", frame, where, needs_alt=False)
        return MissionItem.land(x, y, z, yaw=yaw, frame=frame)
    x, y, z = _point(entry, kind, frame, where)
    if kind == "loiter":
        return MissionItem.loiter(x, y, z, _number(entry, "seconds", where, 0.0), frame=frame)
    return MissionItem.waypoint(x, y, z, hold=_number(entry, "hold", where, 0.0),
                                radius=_number(entry, "radius", where, 0.0), yaw=yaw, frame=frame)  # fmt: skip


def to_toml(items) -> str:
    """The readable form of items (those it can express: waypoint, loiter, land, speed)."""
    from helisitl.protocol.constants import DO_CHANGE_SPEED, NAV_LAND, NAV_LOITER_TIME

    frames = {it.frame for it in items if it.command != DO_CHANGE_SPEED}
    if len(frames) > 1 or not frames <= set(FRAMES.values()):
        raise MissionFileError("the readable form has one frame, local NED or global relative altitude: "
                               "save this mission as QGC WPL 110 (.txt, .waypoints)")  # fmt: skip
    frame = "global" if frames == {FRAME_GLOBAL_RELATIVE_ALT_INT} else "local"
    lines = [f'frame = "{frame}"']
    for it in items:
        alt = -it.z if frame == "local" else it.z
        point = f"[{it.x!r}, {it.y!r}, {alt!r}]"
        lines.append("\n[[item]]")
        if it.command == DO_CHANGE_SPEED:
            lines.append(f"speed = {it.param2!r}")
            continue
        if it.command == NAV_LAND:
            lines.append(f"land = {point}")
        elif it.command == NAV_LOITER_TIME:
            lines += [f"loiter = {point}", f"seconds = {it.param1!r}"]
        else:
            lines += [f"waypoint = {point}", f"hold = {it.param1!r}", f"radius = {it.param2!r}"]
        if it.command != NAV_LOITER_TIME and not math.isnan(it.param4):
            lines.append(f"yaw = {it.param4!r}")
    return "\n".join(lines) + "\n"
