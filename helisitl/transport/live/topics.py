"""Topic names and schemas of the live view: the log's layout (``helisitl.logs.channels``) and the 3-D scene.

The JSON channels are named as the recorder names them, ``/mav/<s>/<c>/<NAME>`` with schema ``mavlink.<NAME>``
(:meth:`helisitl.protocol.jsonform.Layout.json_schema`), and the process logs ``/log/<name>`` with
``foxglove.Log``. Those names come from :mod:`helisitl.protocol.topics`, below
both the logs and this layer. The scene uses Foxglove's well-known schemas
(they are recognised by their exact names) in their JSON form: a NED frame under Foxglove's z-up ``world``.
"""

from __future__ import annotations

import dataclasses

from helisitl.protocol.topics import FOXGLOVE_LOG_SCHEMA, JSON_PREFIX, LOG_PREFIX  # noqa: F401

WORLD_FRAME, NED_FRAME = "world", "ned"  # Foxglove's 3-D panel is z-up; the vehicle flies in NED
SCENE_TF, SCENE_POSE, SCENE_TRAIL, SCENE_OBJECTS = "/scene/tf", "/scene/pose", "/scene/trail", "/scene/objects"


def _obj(title: str | None = None, **props) -> dict:
    out = {"type": "object", "properties": props}
    if title:
        out["title"] = title
    return out


def _numbers(*names: str, title: str | None = None) -> dict:
    return _obj(title, **{n: {"type": "number"} for n in names})


TIME = _obj(None, sec={"type": "integer"}, nsec={"type": "integer"})
VECTOR3 = _numbers("x", "y", "z", title="foxglove.Vector3")
QUATERNION = _numbers("x", "y", "z", "w", title="foxglove.Quaternion")
COLOR = _numbers("r", "g", "b", "a", title="foxglove.Color")
POSE = _obj("foxglove.Pose", position=VECTOR3, orientation=QUATERNION)


def _array(items: dict) -> dict:
    return {"type": "array", "items": items}


FRAME_TRANSFORM = _obj("foxglove.FrameTransform", timestamp=TIME, parent_frame_id={"type": "string"},
                       child_frame_id={"type": "string"}, translation=VECTOR3, rotation=QUATERNION)  # fmt: skip
POSE_IN_FRAME = _obj("foxglove.PoseInFrame", timestamp=TIME, frame_id={"type": "string"}, pose=POSE)
POSES_IN_FRAME = _obj("foxglove.PosesInFrame", timestamp=TIME, frame_id={"type": "string"}, poses=_array(POSE))
_CUBE = _obj("foxglove.CubePrimitive", pose=POSE, size=VECTOR3, color=COLOR)
_SPHERE = _obj("foxglove.SpherePrimitive", pose=POSE, size=VECTOR3, color=COLOR)
_LINE = _obj("foxglove.LinePrimitive", type={"type": "integer", "description": "0 line strip, 1 loop, 2 list"},
             pose=POSE, thickness={"type": "number"}, scale_invariant={"type": "boolean"}, points=_array(VECTOR3),
             color=COLOR)  # fmt: skip
_ENTITY = _obj("foxglove.SceneEntity", timestamp=TIME, frame_id={"type": "string"}, id={"type": "string"},
               lifetime=TIME, frame_locked={"type": "boolean"}, cubes=_array(_CUBE), spheres=_array(_SPHERE),
               lines=_array(_LINE))  # fmt: skip
_DELETION = _obj("foxglove.SceneEntityDeletion", timestamp=TIME, type={"type": "integer"}, id={"type": "string"})
SCENE_UPDATE = _obj("foxglove.SceneUpdate", deletions=_array(_DELETION), entities=_array(_ENTITY))
SCENE_SCHEMAS = {SCENE_TF: FRAME_TRANSFORM, SCENE_POSE: POSE_IN_FRAME, SCENE_TRAIL: POSES_IN_FRAME,
                 SCENE_OBJECTS: SCENE_UPDATE}  # fmt: skip


def json_topic(sysid: int, compid: int, name: str) -> str:
    return f"{JSON_PREFIX}{sysid}/{compid}/{name}"


def log_topic(process: str) -> str:
    return LOG_PREFIX + process


@dataclasses.dataclass(frozen=True, slots=True)
class Publication:
    """One message to serve: its topic, schema (name and JSON Schema), JSON text and log time (ns)."""

    topic: str
    schema_name: str
    schema: dict
    data: str
    log_ns: int
