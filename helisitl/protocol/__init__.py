"""MAVLink: dialect/ (the XML and its generation), constants (modes, command ids, frames, results,
axis names and HELI_* enums, from the dialect), codec (the per-step messages), frames (framing,
signing, link counters), jsonform (decoded messages as JSON for the logs)."""
