"""The 3-D scene of the live view from the run's messages (sans-IO): Foxglove's well-known schemas.

:meth:`Scene.note` takes a decoded message (a dict of its fields, as the JSON twins hold them, so a live
frame and a logged twin move the scene alike) and returns the scene messages it makes due:

- ``/scene/pose`` (foxglove.PoseInFrame): the helicopter (the simulator's ODOMETRY: position, attitude);
- ``/scene/trail`` (foxglove.PosesInFrame): its last :data:`TRAIL_POSES` poses (each pose encoded once, as it
  joins the trail: the whole line is ~100 kB of JSON, which ``json.dumps`` took ~4 ms to make each time);
- ``/scene/objects`` (foxglove.SceneUpdate): the box of the position bounds in force (HELI_CTRL_POS
  ``bound_low``/``bound_up``: it moves as they move), the safe reference (``pos_r``, the SPA + DSC output),
  the desired position (``pos_d``) and the mission's waypoints (local NED items, from the mission traffic, or
  :meth:`Scene.set_waypoints` from a download);
- ``/scene/tf`` (foxglove.FrameTransform): the NED frame under Foxglove's z-up ``world``.

Each at most :data:`SCENE_RATE_HZ` times a simulated second; the transform once a simulated second.
:meth:`Scene.wants` says, before a message is decoded, whether it would make anything (the live feed decodes
only those); :meth:`Scene.update` returns the bodies unencoded (the trail's as its JSON text), for a caller that
encodes only the newest of them.
"""

from __future__ import annotations

import json
import math
from collections import deque

from helisitl.protocol.constants import FRAME_LOCAL_NED, LOCAL_SCALE_SPEC, MISSION_TYPE_MISSION, SIM_COMPID

from .topics import NED_FRAME, SCENE_OBJECTS, SCENE_POSE, SCENE_SCHEMAS, SCENE_TF, SCENE_TRAIL, WORLD_FRAME, Publication

SCENE_RATE_HZ = 10.0
TRAIL_POSES = 600  # a minute of flight at the scene's rate
TF_PERIOD_NS = 1_000_000_000
MAX_WAYPOINTS = 1000
SCENE_INPUTS = frozenset({"ODOMETRY", "HELI_CTRL_POS", "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_CLEAR_ALL"})
# NED -> Foxglove's ENU world: x and y swapped, z flipped (half a turn about (1, 1, 0)/sqrt 2)
NED_IN_WORLD = {"x": math.sqrt(0.5), "y": math.sqrt(0.5), "z": 0.0, "w": 0.0}
BOX_COLOR = {"r": 0.2, "g": 0.6, "b": 1.0, "a": 0.15}
SAFE_REF_COLOR = {"r": 0.1, "g": 0.9, "b": 0.2, "a": 0.9}
DESIRED_COLOR = {"r": 1.0, "g": 0.6, "b": 0.0, "a": 0.8}
WAYPOINT_COLOR = {"r": 0.9, "g": 0.1, "b": 0.8, "a": 0.9}
IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


def stamp(t_ns: int) -> dict:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def vec(p) -> dict:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def pose(p, q=IDENTITY) -> dict:
    return {"position": vec(p), "orientation": q}


def odometry_quaternion(q) -> dict:
    """MAVLink's (w, x, y, z) body-to-NED quaternion as Foxglove's {x, y, z, w}."""
    return {"x": float(q[1]), "y": float(q[2]), "z": float(q[3]), "w": float(q[0])}


def scene_publication(topic: str, body: dict | str, t_ns: int) -> Publication:
    """A scene message encoded (``body`` a dict, or its JSON text), under its well-known schema."""
    data = body if isinstance(body, str) else json.dumps(body)
    return Publication(topic, SCENE_SCHEMAS[topic]["title"], SCENE_SCHEMAS[topic], data, t_ns)


def _finite(values) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


class Scene:
    def __init__(self, rate_hz: float = SCENE_RATE_HZ, *, vehicle_sysid: int = 1, trail: int = TRAIL_POSES):
        self.period = max(1, round(1e9 / rate_hz))
        self.vehicle = vehicle_sysid
        self.trail: deque = deque(maxlen=trail)
        self._trail_json: deque = deque(maxlen=trail)  # the same poses, each as its JSON text
        self.waypoints: list[tuple[float, float, float]] = []
        self._pending: dict | None = None  # a mission being transferred: {"count": n, "items": {seq: xyz}}
        self._slots = {SCENE_POSE: -1, SCENE_OBJECTS: -1}
        self._tf_at: int | None = None
        self._last_ctrl: dict | None = None

    def note(self, name: str, source: tuple[int, int], msg: dict, t_ns: int) -> list:
        """The scene messages ``msg`` (fields of ``name`` from ``source`` = (sysid, compid)) makes due."""
        return [scene_publication(topic, body, t_ns) for topic, body in self.update(name, source, msg, t_ns)]

    def wants(self, name: str, source: tuple[int, int], t_ns: int) -> bool:
        """Whether :meth:`update` of this message at ``t_ns`` would do anything (nothing changes)."""
        if name == "ODOMETRY":
            return source == (self.vehicle, SIM_COMPID) and t_ns // self.period != self._slots[SCENE_POSE]
        if name == "HELI_CTRL_POS":
            return source[0] == self.vehicle and t_ns // self.period != self._slots[SCENE_OBJECTS]
        return name.startswith("MISSION_")

    def update(self, name: str, source: tuple[int, int], msg: dict, t_ns: int) -> list[tuple[str, dict | str]]:
        """(topic, body) of each scene message ``msg`` makes due, not yet encoded (the trail's: its JSON text)."""
        out = []
        if name == "ODOMETRY" and source == (self.vehicle, SIM_COMPID):
            out += self._odometry(msg, t_ns)
        elif name == "HELI_CTRL_POS" and source[0] == self.vehicle:
            self._last_ctrl = msg
            if self._due(SCENE_OBJECTS, t_ns):
                out.append((SCENE_OBJECTS, self.objects(t_ns)))
        elif name.startswith("MISSION_"):
            self._mission(name, msg)
        return out

    def _due(self, topic: str, t_ns: int) -> bool:
        slot = t_ns // self.period
        if slot == self._slots[topic]:
            return False
        self._slots[topic] = slot
        return True

    def _odometry(self, msg: dict, t_ns: int) -> list:
        position, q = (msg.get("x"), msg.get("y"), msg.get("z")), msg.get("q") or ()
        if not (_finite(position) and len(q) == 4 and _finite(q)) or not self._due(SCENE_POSE, t_ns):
            return []
        out = []
        if self._tf_at is None or t_ns - self._tf_at >= TF_PERIOD_NS or t_ns < self._tf_at:
            self._tf_at = t_ns
            out.append((SCENE_TF, self.transform(t_ns)))
        here = pose(position, odometry_quaternion(q))
        self.trail.append(here)
        self._trail_json.append(json.dumps(here))
        out.append((SCENE_POSE, {"timestamp": stamp(t_ns), "frame_id": NED_FRAME, "pose": here}))
        head = json.dumps({"timestamp": stamp(t_ns), "frame_id": NED_FRAME})[:-1]
        out.append((SCENE_TRAIL, f'{head}, "poses": [{", ".join(self._trail_json)}]}}'))
        return out

    @staticmethod
    def transform(t_ns: int) -> dict:
        return {"timestamp": stamp(t_ns), "parent_frame_id": WORLD_FRAME, "child_frame_id": NED_FRAME,
                "translation": vec((0, 0, 0)), "rotation": NED_IN_WORLD}  # fmt: skip

    def objects(self, t_ns: int) -> dict:
        """The SceneUpdate of the bounds box, the references and the waypoints as they stand."""
        entities = []
        ctrl = self._last_ctrl or {}
        low, up = ctrl.get("bound_low") or (), ctrl.get("bound_up") or ()
        common = {"timestamp": stamp(t_ns), "frame_id": NED_FRAME, "lifetime": stamp(0), "frame_locked": False,
                  "cubes": [], "spheres": [], "lines": []}  # fmt: skip
        if len(low) == 3 and len(up) == 3 and _finite(low) and _finite(up):
            centre = [(a + b) / 2 for a, b in zip(low, up, strict=True)]
            size = [abs(b - a) for a, b in zip(low, up, strict=True)]
            entities.append({**common, "id": "bounds",
                             "cubes": [{"pose": pose(centre), "size": vec(size), "color": BOX_COLOR}]})  # fmt: skip
        for key, entity, color, diameter in (("pos_r", "safe_reference", SAFE_REF_COLOR, 0.5),
                                             ("pos_d", "desired", DESIRED_COLOR, 0.3)):  # fmt: skip
            p = ctrl.get(key) or ()
            if len(p) == 3 and _finite(p):
                ball = {"pose": pose(p), "size": vec((diameter,) * 3), "color": color}
                entities.append({**common, "id": entity, "spheres": [ball]})
        if self.waypoints:
            balls = [{"pose": pose(w), "size": vec((0.6,) * 3), "color": WAYPOINT_COLOR} for w in self.waypoints]
            path = {"type": 0, "pose": pose((0, 0, 0)), "thickness": 2.0, "scale_invariant": True,
                    "points": [vec(w) for w in self.waypoints], "color": WAYPOINT_COLOR}  # fmt: skip
            entities.append({**common, "id": "waypoints", "spheres": balls, "lines": [path]})
        return {"deletions": [], "entities": entities}

    def set_waypoints(self, points) -> None:
        """The mission's local NED points as downloaded (a view started after the upload); bad points dropped."""
        self.waypoints = [tuple(float(v) for v in p) for p in points if len(p) == 3 and _finite(p)][:MAX_WAYPOINTS]

    def _mission(self, name: str, msg: dict) -> None:
        """The mission as it crosses the bus (an upload or a download, whoever asked): complete once every
        item of its MISSION_COUNT has been seen; a clear empties it."""
        if msg.get("mission_type", MISSION_TYPE_MISSION) != MISSION_TYPE_MISSION:
            return
        if name == "MISSION_CLEAR_ALL":
            self.waypoints, self._pending = [], None
        elif name == "MISSION_COUNT":
            count = msg.get("count", 0)
            self._pending = {"count": count, "items": {}} if 0 <= count <= MAX_WAYPOINTS else None
            if count == 0:
                self.waypoints, self._pending = [], None
        elif name == "MISSION_ITEM_INT" and self._pending is not None:
            seq = msg.get("seq", -1)
            if 0 <= seq < self._pending["count"]:
                local = msg.get("frame") == FRAME_LOCAL_NED
                xyz = (msg["x"] / LOCAL_SCALE_SPEC, msg["y"] / LOCAL_SCALE_SPEC, msg.get("z", 0.0)) if local else None
                self._pending["items"][seq] = xyz
            items = self._pending["items"]
            if len(items) == self._pending["count"]:
                self.waypoints = [items[k] for k in sorted(items) if items[k] is not None and _finite(items[k])]
                self._pending = None
