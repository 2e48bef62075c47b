"""Frames to JSON, and the JSON Schema of every message, both derived from the dialect.

The recorder turns every frame into JSON for Foxglove. pymavlink's ``decode`` plus
``json.dumps`` costs ~60 us per message here, too much for the recorder's budget of
15k messages/s, so each message gets a precomputed layout instead: one ``struct``
unpack of the payload, a reorder into declared field order, and one ``%``-format into
a JSON template. The values are those pymavlink decodes: float32 fields are written with 9 significant
digits, which read back as the same float32; doubles with 17, which read back exactly;
char arrays are cut at the first NUL and decoded as ASCII.

JSON has no NaN or infinity (and ODOMETRY sends NaN covariances), so they become
``null``; the schema lets every number be null.
"""

import json
import operator
import struct

from helisitl.protocol import dialect

# float32 needs 9 significant digits to come back exactly, a double 17; both format ~4x
# faster than repr().
_NUMBER_FORMATS = {"float": "%.9g", "double": "%.17g"}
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

    def to_json(self, items: tuple) -> str:
        if self.has_text:
            return json.dumps(_finite(self.to_dict(items)), separators=(",", ":"))
        values = self._reorder(items)
        total = sum(values)
        if total - total == 0:
            return self._template % values
        # NaN or infinity somewhere (or a harmless overflow of the sum).
        if not self.has_double:
            # No float32 widens to 1e-300, so it marks the non-finite values unambiguously.
            text = self._template % tuple(v if v - v == 0 else 1e-300 for v in values)
            return text.replace("1e-300", "null")
        pairs = zip(self._item_formats, values, strict=True)
        return self._text_template % tuple(fmt % v if v - v == 0 else "null" for fmt, v in pairs)

    def json_schema(self) -> dict:
        props = {}
        for name, ftype, array_len, _idx in self.fields:
            if ftype == "char":
                props[name] = {"type": "string"}
                continue
            scalar = {"type": ["integer", "null"] if ftype in _INTEGER_TYPES else ["number", "null"]}
            props[name] = (
                {"type": "array", "items": scalar, "minItems": array_len, "maxItems": array_len}
                if array_len
                else scalar
            )
        return {"title": self.name, "type": "object", "properties": props, "required": [f[0] for f in self.fields]}


def _finite(value):
    if isinstance(value, float):
        return value if value == value and value not in (float("inf"), float("-inf")) else None
    if isinstance(value, list):
        return [_finite(v) for v in value]
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    return value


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
