"""A user's controller's named signals in the run's log: the in-process log has them (HELI_CTRL_USER, as
heli-autopilot sends them), ``heli-log plot`` draws them by name, the shipped layouts plot the channel."""

import json

import numpy as np
import pytest

from helisitl.core import scenario as scenario_core
from helisitl.logs import logcli, logsignals, logwrite
from helisitl.run import inprocess, scenario

PLAIN = "tests.test_controller_api:Hover"  # publishes "seen" = t


@pytest.fixture(scope="module")
def user_run(tmp_path_factory):
    """(RunLog, MCAP path) of two seconds of hover flown by the plain test controller, logged in process."""
    sc = scenario.load("hover").with_controller(PLAIN)
    run = inprocess.run(sc, duration=2.0)
    path = tmp_path_factory.mktemp("signals") / "user.mcap"
    meta = logwrite.runlog_metadata(sc, seed=sc.seed, duration=2.0, controller=PLAIN)
    logwrite.write_runlog(run, path, meta, sc.gains.thrust_fullscale, sc.gains.torque_fullscale)
    return run, path


def test_the_in_process_log_has_every_frames_signals_by_name(user_run):
    run, path = user_run
    t, signals = logsignals.read_signals(path)
    assert list(signals) == ["seen"] and len(t) == len(run.t) == 2.0 * scenario_core.parse_file("hover").control_rate_hz
    np.testing.assert_array_equal(t, run.t)
    np.testing.assert_array_equal(signals["seen"], run.signals["seen"])  # float32 both ways: exact
    assert signals["seen"][-1] == pytest.approx(run.t[-1])


def test_heli_log_plot_draws_the_signals_named_and_refuses_an_unknown_name(user_run, tmp_path, capsys):
    _run, path = user_run
    assert logcli.main(["plot", str(path), "--out", str(tmp_path / "a"), "--signals", "seen"]) == 0
    assert (tmp_path / "a" / "fig_signals.png").stat().st_size > 10_000
    assert logcli.main(["plot", str(path), "--out", str(tmp_path / "b"), "--signals", "nope"]) != 0
    assert "no signal 'nope' in this log (it has: seen)" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()  # refused before anything was drawn


def test_a_shipped_controllers_log_has_no_signals_and_asking_to_plot_them_says_why(tmp_path, capsys):
    sc = scenario.load("hover")
    path = tmp_path / "pid.mcap"
    logwrite.write_runlog(inprocess.run(sc, duration=1.0), path, logwrite.runlog_metadata(sc, seed=1, duration=1.0),
                          sc.gains.thrust_fullscale, sc.gains.torque_fullscale)  # fmt: skip
    assert logsignals.read_signals(path)[1] == {}
    assert logcli.main(["plot", str(path), "--out", str(tmp_path / "b"), "--signals", "seen"]) != 0
    assert "published no signals" in capsys.readouterr().err


@pytest.mark.parametrize("viewer", ["foxglove", "lichtblick"])
def test_the_shipped_layouts_plot_the_signals_channel_and_its_paths_resolve(viewer, user_run):
    from test_viewers import LAYOUTS, json_channels, layout_paths, resolve

    _run, path = user_run
    schemas, first = json_channels(path)
    layout = json.loads(LAYOUTS[viewer].read_text())
    paths = [p for p in layout_paths(layout) if "/HELI_CTRL_USER." in p]
    assert "/mav/1/1/HELI_CTRL_USER.value[0]" in paths and "Plot!signals" in json.dumps(layout["layout"])
    for value in paths:
        resolve(value, schemas, first, viewer)
    assert resolve(paths[0], schemas, first, viewer) == first["/mav/1/1/HELI_CTRL_USER"]["value"][0]
