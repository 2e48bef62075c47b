"""The names every reader of a run sees: the channel prefixes of its MCAP log and of its live view, and the
schema of their log lines.

The log writers (:mod:`helisitl.logs.channels`) and the live view (:mod:`helisitl.transport.live.topics`) name
their channels alike, so that a Foxglove layout made on a log also works on a live flight. Both import these
names from here, below them.

- ``/raw/<s>/<c>/<NAME>``: a frame as it was on the wire (the log only);
- ``/mav/<s>/<c>/<NAME>``: its JSON twin, schema ``mavlink.<NAME>``;
- ``/log/<process>``: log lines, schema ``foxglove.Log`` (:data:`FOXGLOVE_LOG_SCHEMA`);
- ``/bad/<s>/<c>/<NAME>``: frames that failed the receive checks (the log only).
"""

RAW_PREFIX, JSON_PREFIX, LOG_PREFIX, BAD_PREFIX = "/raw/", "/mav/", "/log/", "/bad/"

# Foxglove recognises its well-known schemas by their exact title
FOXGLOVE_LOG_SCHEMA = {
    "title": "foxglove.Log",
    "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "level": {"type": "integer", "description": "0 unknown, 1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer"},
    },
}
