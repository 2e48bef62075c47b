"""Helpers for tests that drive a run from outside, as a user's client does: a free UDP port for the
bridge, a Ctrl-C to a ``heli-sitl run`` subprocess, and a wait until the vehicle behind the bridge flies.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import time


def free_udp_port() -> int:
    """A loopback UDP port free now (for a bridge's ``udpin:127.0.0.1:PORT``)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def interrupt(proc: subprocess.Popen, timeout: float = 60.0) -> None:
    """Stop a ``heli-sitl run`` started as a subprocess as Ctrl-C does (the launcher stops its children and
    finishes the log); killed if it has not ended within ``timeout`` wall seconds."""
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def wait_udp_flying(port: int, t_sim: float, timeout: float = 120.0) -> None:
    """Until the vehicle behind the UDP bridge at ``port`` has flown to simulated time ``t_sim`` (a probe of
    its own, system 254, reads ATTITUDE); AssertionError after ``timeout`` wall seconds."""
    from helisitl.protocol import dialect
    from helisitl.protocol.constants import MAV_AUTOPILOT_INVALID

    probe = dialect.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=254, source_component=190)
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            probe.mav.heartbeat_send(dialect.load().MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, 0)
            msg = probe.recv_match(type="ATTITUDE", blocking=True, timeout=0.5)
            if msg is not None and msg.time_boot_ms >= t_sim * 1000:
                return
        raise AssertionError(f"the vehicle did not fly to t = {t_sim} s within {timeout} s")
    finally:
        probe.close()
