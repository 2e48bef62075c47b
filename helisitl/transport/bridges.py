"""A run's UDP bridges (:mod:`helisitl.transport.bridge`): one port serving every vehicle (``--udp``; MAVProxy's
``vehicle N`` switches between them) and one port per vehicle (``--udp-per-vehicle``, PX4's 14540 + i) for
single-vehicle clients such as MAVSDK, each serving only its vehicle's frames.
"""

from __future__ import annotations

from collections.abc import Iterable

from helisitl.transport.bridge import UdpBridge, start_bridge
from helisitl.transport.bus import Bus


def per_vehicle_urls(base: str, sysids: Iterable[int]) -> dict[int, str]:
    """sysid -> the URL of its own port: ``base``'s port + the vehicle's index (PX4's 14540 + i; system ids
    1..N are indexes 0..N-1), e.g. ``udpin:127.0.0.1:14540`` -> 14540 for system 1, 14541 for system 2."""
    kind, _, where = base.partition(":")
    host, _, port = where.rpartition(":")
    try:
        first = int(port)
    except ValueError:
        raise ValueError(f"expected {kind}:HOST:PORT, got {base!r}") from None
    ordered = sorted(set(sysids))
    if not ordered or ordered[0] < 1 or first + ordered[-1] - 1 > 65535:
        raise ValueError(f"{base!r}: no port for system ids {ordered} (base port + system id - 1 <= 65535)")
    return {sysid: f"{kind}:{host}:{first + sysid - 1}" for sysid in ordered}


def start_vehicle_bridges(bus: Bus, base: str, sysids: Iterable[int], **kw) -> dict[int, UdpBridge]:
    """One bridge per vehicle (:func:`per_vehicle_urls`), each serving only that vehicle's frames, each
    dropping frames that claim any of the vehicles' ids; ``kw`` as for :func:`start_bridge`."""
    urls = per_vehicle_urls(base, sysids)
    kw.setdefault("vehicle_sysids", tuple(urls))
    bridges: dict[int, UdpBridge] = {}
    try:
        for sysid, url in urls.items():
            bridges[sysid] = start_bridge(bus, url, serve_sysids=(sysid,), **kw)
    except BaseException:
        for bridge in bridges.values():
            bridge.close()
        raise
    return bridges


class Bridges:
    """Several bridges of one run, closed together (the one port and the per-vehicle ports)."""

    def __init__(self, bridges: list[UdpBridge]):
        self.bridges = bridges

    def close(self) -> None:
        for bridge in self.bridges:
            bridge.close()


def open_bridges(bus: Bus, one_port: str | None, per_vehicle: str | None, sysids: Iterable[int],
                 **kw) -> Bridges | None:  # fmt: skip
    """The bridges a run asks for: ``one_port`` serving every vehicle (``--udp``), ``per_vehicle`` the base URL of
    one port per vehicle (``--udp-per-vehicle``); None when neither is given. ``kw`` as for :func:`start_bridge`."""
    sysids = tuple(sysids)
    opened: list[UdpBridge] = []
    try:
        if one_port:
            opened.append(start_bridge(bus, one_port, vehicle_sysids=sysids, **kw))
        if per_vehicle:
            opened += start_vehicle_bridges(bus, per_vehicle, sysids, **kw).values()
    except BaseException:
        Bridges(opened).close()
        raise
    return Bridges(opened) if opened else None
