"""The fault injector of issue 12 (part D, helisitl/testing/faults.py): seeded, close to its spec,
and each fault does what it says, on a bus key, on a UDP link and on a process."""

import socket
import subprocess
import sys
import time
import types

import pytest

from helisitl.testing import faults
from helisitl.testing.faults import FaultLine, FaultSpec, FaultSpecError, FaultStats, UdpFaultProxy


def _line(text: str, stream: str = "1/220/mav/ODOMETRY"):
    stats = FaultStats()
    return FaultLine(FaultSpec.parse(text), stream, stats, faults._Scheduler()), stats


def _through(text: str, n: int, stream: str = "1/220/mav/ODOMETRY", wait: float = 0.0) -> tuple[list, FaultStats]:
    line, stats = _line(text, stream)
    out = []
    for i in range(n):
        line.send(out.append, i.to_bytes(4, "little"))
    if wait:
        line._scheduler.flush(wait)
    return out, stats


def test_a_spec_reads_back_as_it_was_written_and_bad_parts_are_named():
    spec = FaultSpec.parse("drop=0.05, delay_ms=5,seed=3,names=ODOMETRY+HIL_ACTUATOR_CONTROLS,procs=sim")
    assert (spec.drop, spec.delay_ms, spec.seed) == (0.05, 5.0, 3)
    assert spec.names == {"ODOMETRY", "HIL_ACTUATOR_CONTROLS"} and spec.procs == {"sim"}
    assert FaultSpec.parse(spec.text()) == spec
    assert spec.applies("ODOMETRY", "sim") and not spec.applies("ODOMETRY", "autopilot")
    assert not spec.applies("HEARTBEAT", "sim")
    for bad, why in (("drop=2", "between 0 and 1"), ("lose=0.1", "unknown fault"), ("drop", "NAME=VALUE"),
                     ("seed=x", "not a number"), ("delay_ms=-1", "delay_ms")):  # fmt: skip
        with pytest.raises(FaultSpecError, match=why):
            FaultSpec.parse(bad)


def test_the_drop_rate_is_seeded_and_close_to_the_spec():
    first, stats = _through("drop=0.05,seed=3", 20_000)
    again, _ = _through("drop=0.05,seed=3", 20_000)
    other, _ = _through("drop=0.05,seed=4", 20_000)
    assert first == again  # the same seed loses the same samples
    assert first != other
    assert stats.dropped == 20_000 - len(first)
    # binomial(20000, 0.05): sd ~31; 5 sd either side
    assert 1000 - 160 < stats.dropped < 1000 + 160
    survivors = [int.from_bytes(b, "little") for b in first]
    assert survivors == sorted(survivors)  # loss alone never reorders


def test_each_key_has_its_own_stream_of_decisions():
    a, _ = _through("drop=0.3,seed=1", 2000, "1/220/mav/ODOMETRY")
    b, _ = _through("drop=0.3,seed=1", 2000, "1/1/mav/HIL_ACTUATOR_CONTROLS")
    assert a != b


def test_duplicates_send_the_same_bytes_twice_in_place():
    out, stats = _through("dup=0.1,seed=2", 5000)
    values = [int.from_bytes(b, "little") for b in out]
    assert len(out) == 5000 + stats.duplicated and 400 < stats.duplicated < 600
    assert sorted(set(values)) == list(range(5000)) and values == sorted(values)


def test_reorder_swaps_a_sample_with_its_successor():
    out, stats = _through("reorder=0.1,seed=5", 5000, wait=1.0)
    values = [int.from_bytes(b, "little") for b in out]
    assert sorted(values) == list(range(5000))  # nothing lost
    swaps = sum(1 for a, b in zip(values, values[1:], strict=False) if a > b)
    assert swaps > 0 and 350 < stats.reordered < 650
    assert all(abs(v - i) <= 2 for i, v in enumerate(values))  # held for one successor only


def test_a_held_sample_without_successor_goes_after_hold_ms():
    line, stats = _line("reorder=1,hold_ms=30,seed=1")
    out = []
    start = time.monotonic()
    line.send(out.append, b"only")
    assert out == []
    while not out and time.monotonic() - start < 2.0:
        time.sleep(0.002)
    assert out == [b"only"] and time.monotonic() - start >= 0.03


def test_corrupt_flips_exactly_one_bit():
    line, stats = _line("corrupt=1,seed=9")
    frame = bytes(range(40))
    out = []
    for _ in range(200):
        line.send(out.append, frame)
    assert stats.corrupted == 200
    for got in out:
        diff = [a ^ b for a, b in zip(got, frame, strict=True)]
        assert sum(bin(d).count("1") for d in diff) == 1


def test_delay_keeps_the_order_and_stays_within_the_bound():
    line, stats = _line("delay_ms=5,seed=1")
    arrived = []
    sent = {}
    for i in range(200):
        sent[i] = time.monotonic()
        line.send(lambda p: arrived.append((int.from_bytes(p, "little"), time.monotonic())), i.to_bytes(4, "little"))
        time.sleep(0.0005)
    line._scheduler.flush(2.0)
    assert [i for i, _ in arrived] == list(range(200))
    lags = [t - sent[i] for i, t in arrived]
    assert max(lags) < 0.5  # bounded (a loaded machine adds its own scheduling delay)
    assert stats.delayed > 150


def test_the_bus_hook_applies_the_environment_spec_to_the_named_process_only(monkeypatch):
    from helisitl.transport.bus import Bus, BusConfig, free_tcp_port

    monkeypatch.setenv(faults.ENV, "drop=0.5,seed=7,procs=sim,names=HEARTBEAT")
    port = free_tcp_port()
    run = f"faults-{port}"
    with Bus(run, 9, 9, "test", BusConfig.hub(port)) as hub, Bus(run, 1, 220, "sim", BusConfig.member(port)) as sim:
        sub = hub.subscribe("HEARTBEAT")
        assert sim.wait_for_subscriber("HEARTBEAT", 10.0)
        pub = sim._publisher(sim.key("HEARTBEAT"), "application/mavlink")
        assert isinstance(pub, faults.FaultyPublisher)
        assert not isinstance(hub._publisher(hub.key("HEARTBEAT"), "application/mavlink"), faults.FaultyPublisher)
        assert not isinstance(sim._publisher(sim.key("ODOMETRY"), "application/mavlink"), faults.FaultyPublisher)
        for _ in range(400):
            sim.publish(sim.mav.heartbeat_encode(2, 0, 0, 0, 4))
        got = []
        while (msg := sub.recv(timeout=1.0)) is not None:
            got.append(msg.get_seq())
        dropped = faults.bus_faults_from_env().stats.dropped
        assert len(got) == 400 - dropped and 120 < dropped < 280


def test_the_udp_proxy_relays_both_ways_and_loses_what_its_spec_says():
    server = faults._udp_socket()  # room for the burst: the kernel's own loss is not the spec's
    server.bind(("127.0.0.1", 0))
    server.settimeout(2.0)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.settimeout(2.0)
    with UdpFaultProxy(server.getsockname(), up=FaultSpec.parse("drop=0.2,seed=1")) as proxy:
        source = None
        for i in range(30):  # the spec may lose the first ones: send until one arrives
            client.sendto(b"hello%d" % i, proxy.address)
            try:
                source = server.recvfrom(100)[1]
                break
            except TimeoutError:
                pass
        assert source is not None and source != client.getsockname()  # the proxy's own socket for this client
        server.sendto(b"answer", source)  # "down": no faults
        assert client.recvfrom(100)[0] == b"answer"
        up = proxy.stats["up"]
        samples0, dropped0 = up.samples, up.dropped
        for i in range(500):
            client.sendto(i.to_bytes(2, "little"), proxy.address)
            if i % 20 == 0:
                time.sleep(0.002)  # the kernel drops what overflows a socket: a loss that is not the spec's
        server.settimeout(0.3)
        received = 0
        try:
            while True:
                server.recvfrom(100)
                received += 1
        except TimeoutError:
            pass
        assert up.samples - samples0 == 500
        assert received == 500 - (up.dropped - dropped0)
        assert 60 < up.dropped - dropped0 < 140


def test_pause_stops_a_process_and_resume_lets_it_go_on(tmp_path):
    out = tmp_path / "ticks"
    code = f"import time\nwhile True:\n    open({str(out)!r}, 'a').write('x')\n    time.sleep(0.01)\n"
    proc = subprocess.Popen([sys.executable, "-c", code])
    try:
        deadline = time.monotonic() + 20
        while (not out.exists() or out.stat().st_size < 3) and time.monotonic() < deadline:
            time.sleep(0.01)
        with faults.paused(proc, seconds=0.3):
            time.sleep(0.05)
            size = out.stat().st_size
            time.sleep(0.25)
            assert out.stat().st_size == size  # stopped: not one tick
        deadline = time.monotonic() + 10
        while out.stat().st_size == size and time.monotonic() < deadline:
            time.sleep(0.01)
        assert out.stat().st_size > size
        faults.kill(proc)
        assert proc.wait(10) == -9
        faults.kill(proc)  # gone already: fine
    finally:
        proc.kill()
        proc.wait()


# -- the publisher hook the injector installs through ------------------------------------------------
@pytest.fixture
def fresh_hooks(monkeypatch):
    from helisitl.transport import hooks

    monkeypatch.setattr(hooks, "_hooks", [])
    monkeypatch.setattr(hooks, "_installed", {})
    monkeypatch.delenv(hooks.HOOK_ENV, raising=False)
    monkeypatch.delenv(faults.ENV, raising=False)
    return hooks


def test_the_fault_spec_names_the_injector_as_the_installer_the_transport_loads(fresh_hooks, monkeypatch):
    hooks = fresh_hooks
    assert hooks.installers_from_env({}) == []
    assert hooks.installers_from_env({faults.ENV: "drop=0.1"}) == [hooks.FAULTS_INSTALLER]
    monkeypatch.setenv(faults.ENV, "drop=1,names=HEARTBEAT")
    assert isinstance(hooks.wrap(object(), "heli/r/1/1/mav/HEARTBEAT", "sim"), faults.FaultyPublisher)
    plain = object()
    assert hooks.wrap(plain, "heli/r/1/1/mav/ODOMETRY", "sim") is plain  # outside the spec: itself


def test_a_hook_named_in_the_environment_wraps_each_publisher_once_declared(fresh_hooks, monkeypatch):
    hooks, seen = fresh_hooks, []
    probe = types.ModuleType("hook_probe")
    probe.install = lambda: lambda pub, key, proc: seen.append((key, proc)) or ("wrapped", pub)
    monkeypatch.setitem(sys.modules, "hook_probe", probe)
    monkeypatch.setenv(hooks.HOOK_ENV, "hook_probe:install")
    assert hooks.wrap("pub", "heli/r/1/1/mav/X", "autopilot") == ("wrapped", "pub")
    assert hooks.wrap("pub2", "heli/r/1/1/mav/Y", "autopilot") == ("wrapped", "pub2")  # installed once, used twice
    assert seen == [("heli/r/1/1/mav/X", "autopilot"), ("heli/r/1/1/mav/Y", "autopilot")]


@pytest.mark.parametrize("name", ["no_such_module_here:install", "json:no_such_function", "missing-colon"])
def test_a_hook_that_does_not_load_is_reported_and_the_publisher_left_as_it_is(fresh_hooks, monkeypatch, caplog, name):
    monkeypatch.setenv(fresh_hooks.HOOK_ENV, name)
    pub = object()
    assert fresh_hooks.wrap(pub, "heli/r/1/1/mav/X", "sim") is pub
    assert fresh_hooks.wrap(pub, "heli/r/1/1/mav/X", "sim") is pub
    errors = [r.getMessage() for r in caplog.records if "not installed" in r.getMessage()]
    assert len(errors) == 1 and repr(name) in errors[0]  # said once, not at every publisher
