"""Frames to JSON, and the JSON Schema of every message, both derived from the dialect.

The recorder turns every frame into JSON for Foxglove. pymavlink's ``decode`` plus
``json.dumps`` costs ~60 us per message here, too much for the recorder's budget of
15k messages/s, so each message gets a precomputed layout instead: one ``struct``
unpack of the payload, a reorder into declared field order, and one ``%``-format into
a JSON template. The values are those pymavlink decodes: float32 fields are written with 9 significant
digits, which read back as the same float32; doubles with 17, which read back exactly;
char arrays are cut at the first NUL and decoded as ASCII.

JSON Schemas are kept to the subset every viewer reads (Foxglove, and Lichtblick / Foxglove
Studio 1.x, whose reader ``parseJsonSchema`` accepts exactly one type string per field: no
``["number", "null"]``): ``integer``, ``number``, ``string``, arrays of one of those, nothing else.

NaN and infinity: JSON has neither, and ODOMETRY sends NaN covariances, a mission item a NaN
yaw ("keep the heading"). A field holding a non-finite value anywhere (a scalar, or any element
of an array) is left out of the object (number fields are therefore not ``required``), and the
message gets ``"_nonfinite": ["name=value", ...]`` instead: the field's value as text in the
JSON-with-NaN dialect of Python and JavaScript (``NaN``, ``Infinity``, ``-Infinity``), so
``json.loads(text.split("=", 1)[1])`` gives it back. A plot draws no point there, as for a gap.
The raw channel holds the exact bits anyway.

Time stamps (:attr:`Layout.stamp_field`): a message's own simulated time, the first present of
``time_usec``, ``time_unix_usec`` (SYSTEM_TIME: the simulator sends the simulated time there) and
``time_boot_ms``; the recorder takes log time from it (see :mod:`helisitl.logs.recorder`).
"""

import json
import operator
import re
import struct

from helisitl.protocol import dialect

# float32 needs 9 significant digits to come back exactly, a double 17; both format ~4x
# faster than repr().
_NUMBER_FORMATS = {"float": "%.9g", "double": "%.17g"}
NONFINITE_FIELD = "_nonfinite"
STAMP_FIELDS = (("time_usec", 1000), ("time_unix_usec", 1000), ("time_boot_ms", 1_000_000))  # (field, ns per unit)
_INTEGER_TYPES = {
    "int8_t",
    "uint8_t",
    "int16_t",
    "uint16_t",
    "int32_t",
    "uint32_t",
    "int64_t",
    "uint64_t",
    "uint8_t_mavlink_version",
}


class Layout:
    """How one message's payload maps onto its declared fields."""

    def __init__(self, cls):
        self.name = cls.msgname
        self.msgid = cls.id
        self.crc_extra = cls.crc_extra
        self.unpacker = struct.Struct(cls.unpacker.format)
        self.size = self.unpacker.size
        wire_offsets = []  # first struct item of each wire-order field
        offset = 0
        for count in cls.lengths:
            wire_offsets.append(offset)
            offset += count
        self.fields = []  # (name, mavlink type, array length or 0, struct item indices)
        for i, name in enumerate(cls.fieldnames):
            j = cls.orders[i]
            ftype = cls.fieldtypes[i]
            array_len = cls.array_lengths[j]
            items = cls.lengths[j]
            start = wire_offsets[j]
            indices = list(range(start, start + items))
            self.fields.append((name, ftype, array_len if ftype != "char" else 0, indices))
        self.has_text = any(f[1] == "char" for f in self.fields)
        self.has_double = any(f[1] == "double" for f in self.fields)
        self.time_index = next((f[3][0] for f in self.fields if f[0] == "time_usec"), None)
        self.stamp_field, self.stamp_ns, self.stamp_struct, self.stamp_offset = None, 0, None, 0
        for field, ns in STAMP_FIELDS:
            found = next((f for f in self.fields if f[0] == field and not f[2]), None)
            if found is not None:
                code = cls.unpacker.format.lstrip("<")  # one code per wire field: no arrays before it
                self.stamp_field, self.stamp_ns = field, ns
                self.stamp_offset = struct.calcsize("<" + _codes_before(code, cls.orders[cls.fieldnames.index(field)]))
                self.stamp_struct = struct.Struct("<" + ("Q" if ftype_size(found[1]) == 8 else "I"))
                break
        order = [k for f in self.fields for k in f[3]]
        self._reorder = operator.itemgetter(*order) if len(order) > 1 else (lambda t: (t[order[0]],))
        parts = []
        self._item_formats = []  # per item of the reordered tuple, for the non-finite slow path
        for name, ftype, array_len, items in self.fields:
            fmt = _NUMBER_FORMATS.get(ftype, "%d")
            self._item_formats += [fmt] * len(items)
            value = fmt if not array_len else "[" + ",".join([fmt] * len(items)) + "]"
            parts.append(f'"{name}":{value}')
        self._template = "{" + ",".join(parts) + "}"
        self._text_template = self._template.replace("%.9g", "%s").replace("%.17g", "%s").replace("%d", "%s")

    def unpack(self, payload: bytes) -> tuple:
        """Struct items in wire order; MAVLink 2 trims trailing zeros, so pad them back."""
        if len(payload) < self.size:
            payload = payload + bytes(self.size - len(payload))
        return self.unpacker.unpack_from(payload)

    def to_dict(self, items: tuple) -> dict:
        out = {}
        for name, ftype, array_len, idx in self.fields:
            if ftype == "char":
                out[name] = items[idx[0]].split(b"\x00", 1)[0].decode("ascii", errors="replace")
            elif array_len:
                out[name] = [items[k] for k in idx]
            else:
                out[name] = items[idx[0]]
        return out

    def stamp(self, payload) -> int | None:
        """The message's own time stamp in ns (``stamp_field`` times its unit), None if it has none."""
        if self.stamp_struct is None:
            return None
        end = self.stamp_offset + self.stamp_struct.size
        if len(payload) < end:  # MAVLink 2 trimmed trailing zeros
            payload = bytes(payload) + bytes(end - len(payload))
        return self.stamp_struct.unpack_from(payload, self.stamp_offset)[0] * self.stamp_ns

    def to_json(self, items: tuple) -> str:
        if not self.has_text:
            values = self._reorder(items)
            total = sum(values)
            if total - total == 0:
                return self._template % values
        # text, or NaN or infinity somewhere (or a harmless overflow of the sum)
        return json.dumps(self.json_object(items), separators=(",", ":"))

    def json_object(self, items: tuple) -> dict:
        """The JSON object of a message: non-finite fields moved to ``_nonfinite`` (module doc)."""
        out = self.to_dict(items)
        bad = [name for name, value in out.items() if not _finite(value)]
        if bad:
            out[NONFINITE_FIELD] = [f"{name}={json.dumps(out.pop(name), separators=(',', ':'))}" for name in bad]
        return out

    def json_schema(self) -> dict:
        """The message's JSON Schema: one type string per field (module doc)."""
        props, required = {}, []
        for name, ftype, array_len, _idx in self.fields:
            if ftype == "char":
                props[name] = {"type": "string"}
                required.append(name)
                continue
            integer = ftype in _INTEGER_TYPES
            scalar = {"type": "integer" if integer else "number"}
            props[name] = (
                {"type": "array", "items": scalar, "minItems": array_len, "maxItems": array_len}
                if array_len
                else scalar
            )
            if integer:  # integers are always finite; a number field may move to _nonfinite
                required.append(name)
        if any(f[1] in _NUMBER_FORMATS for f in self.fields):
            props[NONFINITE_FIELD] = {
                "type": "array", "items": {"type": "string"},
                "description": "fields holding NaN or +-inf, left out of the object: 'name=value', the value "
                               "as JSON with NaN/Infinity (as Python's json writes it)"}  # fmt: skip
        return {"title": self.name, "type": "object", "properties": props, "required": required}


def ftype_size(ftype: str) -> int:
    return struct.calcsize(_STRUCT_CODES[ftype.replace("_mavlink_version", "")])


_STRUCT_CODES = {"int8_t": "b", "uint8_t": "B", "int16_t": "h", "uint16_t": "H", "int32_t": "i", "uint32_t": "I",
                 "int64_t": "q", "uint64_t": "Q", "float": "f", "double": "d", "char": "c"}  # fmt: skip


def _codes_before(fmt: str, wire_index: int) -> str:
    """The struct codes of the wire fields before field number ``wire_index`` (counts kept)."""
    return "".join(re.findall(r"\d*[a-zA-Z?]", fmt)[:wire_index])


def _finite(value) -> bool:
    if isinstance(value, float):
        return value - value == 0
    if isinstance(value, list):
        return all(_finite(v) for v in value)
    return True


_layouts: dict[int, Layout] | None = None


def layouts() -> dict[int, Layout]:
    """Message id -> layout, for every message of the dialect."""
    global _layouts
    if _layouts is None:
        _layouts = {msgid: Layout(cls) for msgid, cls in dialect.load().mavlink_map.items()}
    return _layouts


def layout_by_name(name: str) -> Layout:
    for layout in layouts().values():
        if layout.name == name:
            return layout
    raise KeyError(name)
