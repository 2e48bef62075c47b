"""``heli-sitl router`` and the autopilot's link watch, without namespaces: the router's command line (a bad
endpoint, exposure beyond loopback), a client with the wrong password refused by it, and the watch's decision."""

import threading
import time

import pytest
import zenoh

from autopilot.link_watch import LinkLost, LinkWatch
from helisitl.protocol.constants import EXIT_USAGE
from helisitl.run import cli, router
from helisitl.transport.bus import BusConfig, free_tcp_port

pytestmark = pytest.mark.timeout(60)


def _args(*argv):
    return cli.build_parser().parse_args(["router", *argv])


@pytest.mark.parametrize("endpoint", ["tcp/nonsense", "tcp/", "udp:1.2.3.4"])
def test_a_bad_endpoint_is_a_usage_error_naming_it(endpoint, capsys):
    assert cli.main(["router", "--listen", endpoint]) == EXIT_USAGE
    assert repr(endpoint) in capsys.readouterr().err


def test_beyond_loopback_the_router_needs_authentication_or_insecure(tmp_path):
    with pytest.raises(router.RouterUsage, match="beyond loopback without authentication"):
        router.router_config(_args("--listen", "tcp/0.0.0.0:7447"))
    users = tmp_path / "users"
    users.write_text("heli:secret\n")
    assert (
        router.router_config(_args("--listen", "tcp/0.0.0.0:7447", "--bus-auth-dictionary", str(users))).mode
        == "router"
    )
    assert router.router_config(_args("--listen", "tcp/0.0.0.0:7447", "--bus-insecure")).insecure
    assert router.router_config(_args()).listen == (router.DEFAULT_LISTEN,)


def _client(port, password):
    return BusConfig(mode="client", listen=(), connect=(f"tcp/127.0.0.1:{port}",), user="heli", password=password)


def test_the_router_forwards_between_its_clients_and_refuses_a_wrong_password(tmp_path):
    users = tmp_path / "users"
    users.write_text("heli:secret\n")
    port = free_tcp_port()
    config = router.router_config(_args("--listen", f"tcp/127.0.0.1:{port}", "--bus-auth-dictionary", str(users)))
    stop = threading.Event()
    serving = threading.Thread(target=router.serve, args=(config, stop), daemon=True)
    serving.start()
    try:
        time.sleep(0.5)
        with pytest.raises(zenoh.ZError):
            zenoh.open(_client(port, "wrong").zenoh_config())
        with (
            zenoh.open(_client(port, "secret").zenoh_config()) as a,
            zenoh.open(_client(port, "secret").zenoh_config()) as b,
        ):
            sub = b.declare_subscriber("t/x")
            got, deadline = None, time.monotonic() + 20
            while got is None and time.monotonic() < deadline:
                a.put("t/x", b"1")
                got = sub.try_recv()
                time.sleep(0.05)
            assert got is not None
    finally:
        stop.set()
        serving.join(10)


def test_the_link_watch_starts_with_the_first_state_and_names_the_link():
    watch = LinkWatch(5.0, lambda: "the lockstep line from the simulator 1/220 (zenoh, via tcp/10.0.0.2:7447)")
    assert watch.check(0, 0.0) is False and watch.check(0, 100.0) is False  # no state yet: not a lost link
    assert watch.check(1, 100.0) is False and watch.check(2, 104.0) is False
    assert watch.check(2, 108.9) is False
    with pytest.raises(LinkLost, match=r"5\.0 s of wall time after 2 states, on the lockstep line .* tcp/10.0.0.2"):
        watch.check(2, 109.0)
    with pytest.raises(ValueError):
        LinkWatch(0.0, str)


def test_the_requester_says_a_silence_once_and_its_end_and_answers_the_same_frame():
    from helisitl.transport.lockstep import LockstepRequester

    class Answers:  # silent for the first 40 waits (a link down), then the answer echoing stamp 8000
        def __init__(self):
            self.waits = 0

        def wait(self, timeout):
            self.waits += 1
            if self.waits > 40:
                return (8000,)
            time.sleep(timeout)  # the requester measures the silence by the wall clock
            return None

        def try_recv(self):
            return None

    said, sent = [], []
    counters = {"resends": 0, "stale": 0, "held": 0}
    req = LockstepRequester(sent.append, Answers(), counters, stamp=0, resend_s=0.001, max_silent=1000,
                            on_quiet=lambda t, s, back: said.append((t, back)))  # fmt: skip
    req.send(b"state")
    assert req.await_answer(8000, time.monotonic()) == (8000,)
    assert said == [(8000, False), (8000, True)]
    assert set(sent) == {b"state"} and counters["resends"] == 40
