"""Moving MAVLink frames: bus (zenoh, one key per message) and bridge (UDP <-> bus)."""
