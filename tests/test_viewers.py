"""Logs that Foxglove and Lichtblick read right: schemas, layouts, log-time order.

Lichtblick (and Foxglove Studio 1.x) turn a JSON Schema into message definitions with
``parseJsonSchema`` (packages/mcap-support/src/parseJsonSchema.ts in the lichtblick repository);
it throws on anything outside a small subset, and then the channel shows nothing. ``reader_fields``
below applies the same rules (written from reading that file): the root and every nested object
``"type": "object"`` with ``properties``; a field is ``oneOf`` numeric constants, or ``type`` exactly
one of boolean, string (no contentEncoding but base64), number, integer, object, or array whose
``items.type`` is boolean, string (no contentEncoding), number, integer or object. A list of
types, ``"null"`` or a missing type is "Unsupported type".
"""

import json
import math
import re
import struct
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from helisitl.core import scenario
from helisitl.logs import logread, recorder
from helisitl.logs.recorder import FOXGLOVE_LOG_SCHEMA, McapSink
from helisitl.protocol import dialect, jsonform
from helisitl.protocol.frames import FrameEncoder

mod = dialect.load()
REPO = Path(__file__).resolve().parents[1]
LAYOUTS = {
    "foxglove": REPO / "foxglove" / "heli-sitl.json",
    "lichtblick": REPO / "foxglove" / "heli-sitl-lichtblick.json",
}
# Message-path math modifiers each viewer knows (Foxglove's docs, "FoxQL functions"; Lichtblick's
# panels/Plot/mathFunctions.ts plus the plot's own derivative)
MODIFIERS = {
    "foxglove": {"abs", "acos", "asin", "atan", "ceil", "cos", "degrees", "log", "log1p", "log2", "log10",
                 "negative", "radians", "round", "sign", "sin", "sqrt", "tan", "trunc", "derivative"},
    "lichtblick": {"abs", "acos", "asin", "atan", "ceil", "cos", "log", "log1p", "log2", "log10", "round", "sign",
                   "sin", "sqrt", "tan", "trunc", "negative", "deg2rad", "rad2deg", "derivative"},
}  # fmt: skip
APPLY = {"degrees": math.degrees, "rad2deg": math.degrees, "negative": lambda v: -v, "abs": abs}


class Unsupported(Exception):
    pass


def reader_fields(schema: dict, name: str = "") -> list[tuple[str, str, bool]]:
    """(field, type, is array) as Lichtblick's JSON Schema reader would define them; Unsupported otherwise."""
    if schema.get("type") != "object":
        raise Unsupported(f'expected "type": "object" for {name or "the root"}, got {schema.get("type")!r}')
    if not isinstance(schema.get("properties"), dict):
        raise Unsupported(f"{name or 'the root'} has no properties object")
    out = []
    for field, sub in schema["properties"].items():
        path = f"{name}.{field}" if name else field
        if isinstance(sub.get("oneOf"), list):
            if not all(isinstance(alt.get("const"), int | float) for alt in sub["oneOf"]):
                raise Unsupported(f"{path}: oneOf alternatives must have number values")
            out.append((path, "uint32", False))
            continue
        kind = sub.get("type")
        if kind == "boolean" or kind in ("number", "integer"):
            out.append((path, kind, False))
        elif kind == "string":
            if sub.get("contentEncoding") not in (None, "base64"):
                raise Unsupported(f"{path}: contentEncoding {sub['contentEncoding']!r}")
            out.append((path, "string", False))
        elif kind == "object":
            out += reader_fields(sub, path)
        elif kind == "array":
            items = sub.get("items")
            item = items.get("type") if isinstance(items, dict) else None
            if item == "string" and items.get("contentEncoding") is not None:
                raise Unsupported(f"{path}: contentEncoding for array items")
            if item == "object":
                out += reader_fields(items, path)
            elif item in ("boolean", "string", "number", "integer"):
                out.append((path, item, True))
            else:
                raise Unsupported(f"Unsupported type {item!r} for array item {path}")
        else:
            raise Unsupported(f"Unsupported type {kind!r} for {path}")
    return out


def test_the_reader_rules_refuse_what_lichtblick_refuses():
    ok = {"type": "object", "properties": {
        "a": {"type": "number"}, "b": {"type": "array", "items": {"type": "integer"}},
        "c": {"type": "object", "properties": {"d": {"type": "string"}}}}}  # fmt: skip
    assert reader_fields(ok) == [("a", "number", False), ("b", "integer", True), ("c.d", "string", False)]
    for bad in ({"type": ["number", "null"]}, {"type": "null"}, {},
                {"type": "array", "items": {"type": ["number", "null"]}},
                {"type": "string", "contentEncoding": "gzip"}, {"oneOf": [{"const": "x"}]}):  # fmt: skip
        with pytest.raises(Unsupported):
            reader_fields({"type": "object", "properties": {"f": bad}})
    with pytest.raises(Unsupported):
        reader_fields({"type": ["object"], "properties": {}})


def test_every_schema_the_recorder_can_write_passes_the_reader_rules():
    """All messages of the dialect (the recorder writes a schema for whatever arrives) and foxglove.Log."""
    for layout in jsonform.layouts().values():
        schema = layout.json_schema()
        fields = reader_fields(schema)
        declared = {f[0] for f in layout.fields}
        assert declared <= {f[0] for f in fields}, layout.name
        assert set(schema["required"]) <= set(schema["properties"])
    assert [f[0] for f in reader_fields(FOXGLOVE_LOG_SCHEMA)] == ["timestamp.sec", "timestamp.nsec", "level",
                                                                  "message", "name", "file", "line"]  # fmt: skip


def nonfinite_restored(obj: dict) -> dict:
    """The message with its _nonfinite fields put back (module doc of jsonform)."""
    out = dict(obj)
    for entry in out.pop(jsonform.NONFINITE_FIELD, []):
        name, _, text = entry.partition("=")
        out[name] = json.loads(text)
    return out


def test_nan_and_infinity_leave_the_object_and_come_back_from_nonfinite():
    nan, inf = float("nan"), float("inf")
    odo = mod.MAVLink_odometry_message(5, 1, 8, 1.0, inf, -inf, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0,
                                       [nan] + [0.5] * 20, [nan] * 21, 0, 0, 0)  # fmt: skip
    frame = FrameEncoder(1, 1).pack(odo)
    layout = jsonform.layouts()[odo.id]
    text = layout.to_json(layout.unpack(frame[10 : 10 + frame[1]]))
    data = json.loads(text)  # strict JSON
    assert {"y", "z", "pose_covariance", "velocity_covariance"}.isdisjoint(data) and data["x"] == 1.0
    assert not set(layout.json_schema()["required"]) & {"y", "z", "pose_covariance", "velocity_covariance"}
    back = nonfinite_restored(data)
    assert back["y"] == inf and back["z"] == -inf and math.isnan(back["pose_covariance"][0])
    assert back["pose_covariance"][1:] == [0.5] * 20 and all(math.isnan(v) for v in back["velocity_covariance"])


# -- a run's log ----------------------------------------------------------------------------


def json_channels(path) -> tuple[dict, dict]:
    """{topic: schema} of the JSON channels and {topic: first message} of a log."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {ch.topic: json.loads(summary.schemas[ch.schema_id].data) for ch in summary.channels.values()
                   if ch.message_encoding == "json"}  # fmt: skip
        first = {}
        for _s, channel, message in reader.iter_messages(topics=list(schemas), log_time_order=False):
            first.setdefault(channel.topic, json.loads(message.data))
    return schemas, first


def test_every_schema_of_a_run_log_passes_the_reader_rules_and_its_messages_fit(paper_process_run):
    _m, log = paper_process_run
    schemas, first = json_channels(log)
    assert len(schemas) >= 20 and set(first) == set(schemas)
    for topic, schema in schemas.items():
        fields = dict((f[0], f[1:]) for f in reader_fields(schema))
        message = first[topic]
        for name in schema.get("required", []):
            assert name in message, (topic, name)
        for name, value in message.items():  # every value has the declared type
            if isinstance(value, dict):
                continue
            kind, is_array = fields[name]
            values = value if is_array else [value]
            assert isinstance(value, list) == is_array, (topic, name)
            expected = {"number": (int, float), "integer": int, "string": str}[kind]
            assert all(isinstance(v, expected) and not isinstance(v, bool) for v in values), (topic, name, value)


PATH = re.compile(
    r"^(?P<topic>(/[A-Za-z0-9_-]+)+)\.(?P<field>[A-Za-z0-9_]+)(\[(?P<index>\d+)\])?"
    r"(\.@(?P<mod>[A-Za-z0-9_]+))?$"
)


def layout_paths(layout: dict) -> list[str]:
    return [p["value"] for panel in layout["configById"].values() for p in panel.get("paths", [])]


def resolve(value: str, schemas: dict, first: dict, viewer: str) -> float:
    """The number a plot of ``value`` draws first: topic, field, index and modifier all checked."""
    match = PATH.match(value)
    assert match, f"not a message path of the grammar: {value}"
    topic, field, index, modifier = match["topic"], match["field"], match["index"], match["mod"]
    assert topic in schemas, f"{value}: no JSON channel {topic}"
    prop = schemas[topic]["properties"][field]
    message = nonfinite_restored(first[topic])
    if index is not None:
        assert prop["type"] == "array" and int(index) < prop["maxItems"], value
        assert prop["items"]["type"] in ("number", "integer"), value
        number = message[field][int(index)]
    else:
        assert prop["type"] in ("number", "integer"), value
        number = message[field]
    if modifier is not None:
        assert modifier in MODIFIERS[viewer], f"{value}: {viewer} has no .@{modifier}"
        number = APPLY[modifier](number)
    assert isinstance(number, int | float) and math.isfinite(number), value
    return number


@pytest.mark.parametrize("viewer", sorted(LAYOUTS))
def test_every_layout_path_resolves_in_a_run_log_modifiers_included(viewer, paper_process_run):
    _m, log = paper_process_run
    schemas, first = json_channels(log)
    layout = json.loads(LAYOUTS[viewer].read_text())
    # a user's controller's signals (HELI_CTRL_USER) are not in this shipped controller's run: test_controller_api_log
    paths = [p for p in layout_paths(layout) if "/HELI_CTRL_USER." not in p]
    assert len(paths) >= 40
    for value in paths:
        resolve(value, schemas, first, viewer)
    degrees = [v for v in paths if "ATTITUDE.roll" in v]
    assert degrees and resolve(degrees[0], schemas, first, viewer) == pytest.approx(
        math.degrees(first["/mav/1/1/ATTITUDE"]["roll"])
    )
    for panel in layout["configById"].values():  # the log panel names a channel of the log
        if "topicToRender" in panel:
            assert panel["topicToRender"] in schemas


def test_the_two_layouts_differ_only_in_the_degrees_modifier():
    foxglove, lichtblick = (LAYOUTS[v].read_text() for v in ("foxglove", "lichtblick"))
    assert ".@degrees" in foxglove and ".@rad2deg" not in foxglove
    assert lichtblick == foxglove.replace(".@degrees", ".@rad2deg")


def test_log_time_is_in_order_on_every_channel_and_equals_each_own_stamp(paper_process_run):
    _m, log = paper_process_run
    scanned = logread.read(log)  # every channel decoded, in file order
    stamped = 0
    for topic, info in scanned.channels.items():
        times = scanned.tables[topic].log_time if topic in scanned.tables else np.array(
            [t for t, _ in scanned.json.get(topic, [])], np.int64)  # fmt: skip
        assert len(times) == info.count, topic
        assert (np.diff(times) >= 0).all(), f"log time goes backwards on {topic}"
        table = scanned.tables.get(topic)
        if table is not None and table.layout.stamp_field is not None:
            own = table.column(table.layout.stamp_field).astype(np.int64) * table.layout.stamp_ns
            assert (own == table.log_time).all(), f"{topic}: log time is not the message's own stamp"
            stamped += 1
        if topic.startswith("/mav/") and topic.replace("/mav/", "/raw/", 1) in scanned.tables:
            raw = scanned.tables[topic.replace("/mav/", "/raw/", 1)]
            assert set(times.tolist()) <= set(raw.log_time.tolist()), "a JSON twin is logged with its frame"
    assert stamped >= 10
    meta = scanned.metadata[recorder.RECORDER_METADATA]
    assert meta["stamps_ignored"] == meta["stamps_behind"] == meta["write_errors"] == "0"
    frames = round(3.0 * scenario.parse_file("paper").control_rate_hz)  # one ODOMETRY per control frame, 3 s
    odometry = scanned.tables["/raw/1/220/ODOMETRY"]
    assert len(odometry) == frames and scanned.channels["/mav/1/220/ODOMETRY"].count == 150  # 50 Hz twins


# -- hostile time stamps ---------------------------------------------------------------------------


def frame(msg, sysid: int, compid: int) -> bytes:
    return FrameEncoder(sysid, compid).pack(msg)


def test_huge_time_stamps_never_move_the_clock_nor_crash_the_writer(tmp_path):
    sink = McapSink(tmp_path / "hostile.mcap")
    sim, gcs = "heli/r/1/220/mav/", "heli/r/255/190/mav/"
    truth = lambda t: mod.MAVLink_heli_sim_truth_message(t, [0] * 3, [0] * 3, [0] * 3, [0] * 3)  # noqa: E731
    sink.write(sim + "HELI_SIM_TRUTH", frame(truth(1000), 1, 220), 1)
    for t in (2**64 - 1, 2**64 // 1000, 10**15):  # a UDP client's time_usec, Unix time of MAVProxy
        sink.write(gcs + "HELI_SIM_TRUTH", frame(truth(t), 255, 190), 2)
        sink.write(gcs + "SYSTEM_TIME", frame(mod.MAVLink_system_time_message(t, 5), 255, 190), 2)
    sink.write(sim + "HELI_SIM_TRUTH", frame(truth(2**64 - 1), 1, 220), 3)  # even as the simulator: refused
    sink.write("heli/r/log/gcs", json.dumps({"message": "x", "time_usec": 10**30}).encode(), 4)
    sink.write("heli/r/log/gcs", b'{"message": "y", "time_usec": -5}', 4)
    sink.write(sim + "HELI_SIM_TRUTH", frame(truth(2000), 1, 220), 5)
    stats = sink.finish()
    assert stats.write_errors == 0 and stats.frames == 9 and stats.logs == 2
    assert stats.stamps_ignored == 6 + 1 + 2 and stats.clock_refused == 1 and stats.last_time_usec == 2000
    scanned = logread.read(tmp_path / "hostile.mcap")
    assert not scanned.truncated
    assert scanned.tables["/raw/1/220/HELI_SIM_TRUTH"].log_time.tolist() == [1_000_000, 1_000_000, 2_000_000]
    assert scanned.tables["/raw/255/190/HELI_SIM_TRUTH"].log_time.tolist() == [1_000_000] * 3
    assert [t for t, _ in scanned.json["/log/gcs"]] == [1_000_000, 1_000_000]


def test_other_sources_stamps_are_log_times_near_the_clock_and_never_go_backwards(tmp_path):
    sink = McapSink(tmp_path / "order.mcap", json_rate_hz=None)
    odo = lambda t: mod.MAVLink_heli_sim_truth_message(t, [0] * 3, [0] * 3, [0] * 3, [0] * 3)  # noqa: E731
    att = lambda ms: mod.MAVLink_attitude_message(ms, 0, 0, 0, 0, 0, 0)  # noqa: E731
    sink.write("heli/r/1/220/mav/HELI_SIM_TRUTH", frame(odo(123_453_000), 1, 220), 0)
    # the autopilot's older frames arrive after the simulator's newer, 1.45 s late on a loaded recorder (CI)
    for ms in (122_000, 123_350, 123_400, 123_390):
        sink.write("heli/r/1/1/mav/ATTITUDE", frame(att(ms), 1, 1), 0)
    sink.write("heli/r/1/1/mav/HEARTBEAT", frame(mod.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3), 1, 1), 0)
    stats = sink.finish()
    scanned = logread.read(tmp_path / "order.mcap")
    assert scanned.tables["/raw/1/1/ATTITUDE"].log_time.tolist() == [
        122_000_000_000, 123_350_000_000, 123_400_000_000, 123_400_000_000]  # fmt: skip
    assert stats.stamps_behind == 1 and stats.stamps_ignored == 0
    assert scanned.tables["/raw/1/1/HEARTBEAT"].log_time.tolist() == [123_453_000_000]  # no stamp: the clock
    assert [t for t, _ in scanned.json["/mav/1/1/ATTITUDE"]] == scanned.tables["/raw/1/1/ATTITUDE"].log_time.tolist()


def test_json_twins_are_decimated_per_channel_on_one_grid_and_configurable(tmp_path):
    sink = McapSink(tmp_path / "rate.mcap", json_rates={"HELI_SIM_TRUTH": 200})
    for k in range(100):
        t = k * 1000
        sink.write(
            "heli/r/1/220/mav/HELI_SIM_TRUTH",
            frame(mod.MAVLink_heli_sim_truth_message(t, [k] * 3, [0] * 3, [0] * 3, [0] * 3), 1, 220),
            0,
        )
        sink.write(
            "heli/r/1/220/mav/ODOMETRY",
            frame(
                mod.MAVLink_odometry_message(
                    t, 1, 8, k, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [0.0] * 21, [0.0] * 21, 0, 0, 0
                ),
                1,
                220,
            ),
            0,
        )
    stats = sink.finish()
    scanned = logread.read(tmp_path / "rate.mcap")
    assert len(scanned.tables["/raw/1/220/ODOMETRY"]) == 100  # raw: every frame
    assert [t for t, _ in scanned.json["/mav/1/220/ODOMETRY"]] == [k * 20_000_000 for k in range(5)]  # 50 Hz
    assert [d["x"] for _, d in scanned.json["/mav/1/220/ODOMETRY"]] == [0, 20, 40, 60, 80]
    assert len(scanned.json["/mav/1/220/HELI_SIM_TRUTH"]) == 20 and stats.json == 25
    assert scanned.metadata[recorder.RECORDER_METADATA]["json_rate_hz.HELI_SIM_TRUTH"] == "200"


def test_logread_reads_a_file_with_a_short_chunk_as_truncated(tmp_path):
    sink = McapSink(tmp_path / "ok.mcap")
    sink.write("heli/r/1/220/mav/HEARTBEAT", frame(mod.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3), 1, 220), 0)
    sink.finish()
    good = (tmp_path / "ok.mcap").read_bytes()
    data_end = good.index(b"\x0f" + struct.pack("<Q", 4))  # the DataEnd record
    short = good[:data_end] + b"\x06" + struct.pack("<Q", 10) + bytes(10) + good[data_end:]
    (tmp_path / "short.mcap").write_bytes(short)
    scanned = logread.read(tmp_path / "short.mcap")  # used to raise struct.error
    assert scanned.truncated and scanned.channels["/raw/1/220/HEARTBEAT"].count == 1


def test_heli_log_json_rewrites_the_twins_at_any_rate_from_the_raw_frames(tmp_path, capsys):
    from helisitl.logs import logcli

    sink = McapSink(tmp_path / "run.mcap", {"scenario": "x"})  # 50 Hz twins, as recorded
    for k in range(200):
        sink.write(
            "heli/r/1/220/mav/HELI_SIM_TRUTH",
            frame(mod.MAVLink_heli_sim_truth_message(k * 1000, [k] * 3, [0] * 3, [0] * 3, [0] * 3), 1, 220),
            k,
        )
    sink.write("heli/r/log/sim", b'{"message": "done"}', 0)
    sink.finish()
    assert logcli.main(["json", str(tmp_path / "run.mcap"), "--out", str(tmp_path / "all.mcap")]) == 0
    assert logcli.main(["json", str(tmp_path / "run.mcap"), "--out", str(tmp_path / "100.mcap"),
                        "--json-rate", "100"]) == 0  # fmt: skip
    capsys.readouterr()
    before, every, hundred = (logread.read(tmp_path / n) for n in ("run.mcap", "all.mcap", "100.mcap"))
    raw = before.tables["/raw/1/220/HELI_SIM_TRUTH"]
    for log in (every, hundred):
        again = log.tables["/raw/1/220/HELI_SIM_TRUTH"]
        assert (again.payload == raw.payload).all() and (again.log_time == raw.log_time).all()
        assert log.json["/log/sim"][0][1]["message"] == "done" and log.run == {"scenario": "x"}
    assert [d["d1"][0] for _, d in every.json["/mav/1/220/HELI_SIM_TRUTH"]] == list(range(200))
    assert len(hundred.json["/mav/1/220/HELI_SIM_TRUTH"]) == 20 and len(before.json["/mav/1/220/HELI_SIM_TRUTH"]) == 10
    assert every.metadata[recorder.RECORDER_METADATA]["json_rate_hz"] == "all"
