"""The bus's key scheme: where each kind of sample lives, so that a subscriber picks messages by name
and source from the key alone, without decoding anything.

Key layout (``<run_id>`` is one chunk of ``[A-Za-z0-9_.-]``, so runs never see each other)::

    heli/<run_id>/<sysid>/<compid>/mav/<MSG_NAME>    one MAVLink 2 frame per sample (or a batch of them),
                                                     encoding "application/mavlink"
    heli/<run_id>/log/<process_name>                 one JSON log record per sample
    heli/<run_id>/alive/<sysid>/<compid>/<name>      liveliness token of each process
    heli-lockstep/<run_id>/<sysid>/<compid>/<NAME>   the private lockstep line (:func:`lockstep_key`)
    heli-lockstep/<run_id>/local/<sysid>/<compid>/<host>/<path>   a local line's announcement
                                                     (:func:`local_line_key`)

The key names the frame's source (the sender's own ids, or the original source for a frame relayed
from UDP).
"""

import re

PREFIX = "heli"
ENCODING = "application/mavlink"
LOG_ENCODING = "text/json"
_CHUNK = re.compile(r"^[A-Za-z0-9_.\-]+$")


def check_chunk(what: str, value: str) -> str:
    """``value`` itself when it is one key chunk (a run id, a process name), else ValueError."""
    if not _CHUNK.match(value):
        raise ValueError(f"{what} {value!r} must be letters, digits, '_', '.' or '-'")
    return value


def mav_key(run_id: str, sysid, compid, name: str) -> str:
    return f"{PREFIX}/{run_id}/{sysid}/{compid}/mav/{name}"


def lockstep_key(run_id: str, sysid, compid, name: str) -> str:
    """The private line of the lockstep exchange: one frame per sample, express, read by the peer
    waiting for it (the simulator's ODOMETRY, the autopilot's HIL_ACTUATOR_CONTROLS). It lies
    outside the run's tree (:func:`run_key`) so that no recorder, bridge or ground station receives
    these samples: every receiver of a sample costs its sender and its peer a wake-up on this
    2-core class of machine (a third process receiving the ping-pong raised its round trip from
    ~190 to ~300 us). The same frames go on their ``mav/`` keys too, in batches
    (:class:`~helisitl.transport.batching.FrameBatcher`)."""
    return f"{PREFIX}-lockstep/{run_id}/{sysid}/{compid}/{name}"


def log_key(run_id: str, name: str) -> str:
    return f"{PREFIX}/{run_id}/log/{name}"


def alive_key(run_id: str, sysid, compid, name: str) -> str:
    return f"{PREFIX}/{run_id}/alive/{sysid}/{compid}/{name}"


def run_key(run_id: str) -> str:
    """Everything a run publishes (frames and logs; not liveliness)."""
    return f"{PREFIX}/{run_id}/**"


def line_token_key(run_id: str, sysid, compid, endpoint: str = "*") -> str:
    """Liveliness key announcing where a process's lockstep line listens (``/`` of the endpoint as ``~``)."""
    return f"{PREFIX}-lockstep/{run_id}/endpoint/{sysid}/{compid}/{endpoint.replace('/', '~')}"


def local_line_key(run_id: str, sysid, compid, host: str = "*", path: str = "*") -> str:
    """Liveliness key announcing a process's local lockstep line (:mod:`~helisitl.transport.local_line`):
    the identity of its host and its socket's path (``/`` as ``~``)."""
    return f"{PREFIX}-lockstep/{run_id}/local/{sysid}/{compid}/{host}/{path.replace('/', '~')}"


def local_line_from_key(key: str) -> tuple[str, str] | None:
    """(host, path) of a :func:`local_line_key`, None for a key that is not one."""
    parts = key.split("/")
    if len(parts) != 7 or parts[2] != "local" or not parts[6].startswith("~"):
        return None
    return parts[5], parts[6].replace("~", "/")
