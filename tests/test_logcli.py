"""heli-log info / metrics / plot / report / export on logs.

Known answers come from a constructed run (an in-process RunLog built by hand, written with the
recorder's channels by helisitl.logs.logwrite): a violation of known length, a known convergence
time, a known thrust peak and HODO error. A 3 s run of the real processes checks the rest:
metrics equal the launcher's, figures are drawn, CSV values round-trip.
"""

import csv
import json
import math

import numpy as np
import pytest
from matplotlib.image import imread

from autopilot.laws.controller import O_ALOW, O_AUP, O_D1, O_FLS1, O_PLOW, O_POS_R, O_PUP, OUT_SIZE
from helisitl.analysis import metrics
from helisitl.logs import logcli, logwrite, recorder
from helisitl.logs.logplot import COLORS
from helisitl.protocol.frames import FrameDecoder
from helisitl.run import cli, inprocess, scenario
from helisitl.run.inprocess import RunLog

DT = 0.001
N = 4000  # 4 s
CONVERGED_AT = 1250  # step from which |e_X| < 0.1 m for good
VIOLATION = range(2000, 2300)  # steps with X above its upper bound
THRUST_FS, TORQUE_FS = 40000.0, 20000.0


def constructed_run() -> RunLog:
    """X tracks 2.0 m with error 0.5 m until 1.25 s, 0.0625 m after; the upper bound of X drops
    0.25 m below the state for 300 steps; one thrust peak of 30 kN, one torque of -15 kN m; the
    HODO estimate of d1 x is 0.125 off. Every value is exact in float32."""
    t = np.arange(N, dtype=np.int64) * 1000 * 1e-6
    meas = np.zeros((N, 12), np.float32)
    meas[:, 0] = 2.0625
    meas[:CONVERGED_AT, 0] = 2.5
    meas[:, 1], meas[:, 2] = 1.0, -5.0
    out = np.zeros((N, OUT_SIZE), np.float32)
    out[:, O_POS_R : O_POS_R + 3] = (2.0, 1.0, -5.0)
    out[:, O_PLOW : O_PLOW + 3] = -20.0
    out[:, O_PUP : O_PUP + 3] = 20.0
    out[VIOLATION.start : VIOLATION.stop, O_PUP] = 1.8125
    out[:, O_ALOW : O_ALOW + 3] = -0.5
    out[:, O_AUP : O_AUP + 3] = 0.5
    out[:, O_FLS1] = 0.25  # FLS output on x
    out[:, O_D1] = 0.625
    truth = np.zeros((N, 12), np.float32)
    truth[:, 0] = 0.5  # d1 x
    truth[:, 6] = 0.25  # Delta f_V x: lumped D1 x = 0.5 + 0.25 - 0.25 = 0.5
    cmd = np.zeros((N, 4), np.float32)
    cmd[:, 0] = 10000.0
    cmd[3000, 0] = 30000.0
    cmd[3100, 2] = -15000.0
    return RunLog(t, meas, out, truth, cmd, lost=False, dt=DT)


def write_constructed(path, run=None):
    meta = {"scenario": "constructed", "seed": 0, "duration": N * DT, "dt": DT, "mode": "in-process",
            "thrust_fullscale": THRUST_FS, "torque_fullscale": TORQUE_FS, "run": "constructed"}  # fmt: skip
    return logwrite.write_runlog(run or constructed_run(), path, meta, THRUST_FS, TORQUE_FS)


def heli_log(capsys, *argv) -> tuple[int, str, str]:
    code = logcli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def constructed_log(tmp_path_factory):
    return write_constructed(tmp_path_factory.mktemp("constructed") / "constructed.mcap")


@pytest.fixture(scope="module")
def process_run(paper_process_run):
    """A 3 s paper run of the real processes (tests/conftest.py, shared with test_viewers)."""
    return paper_process_run


# -- metrics: exact answers ------------------------------------------------------------


def test_metrics_of_a_constructed_log_are_exact(constructed_log, capsys):
    code, out, _ = heli_log(capsys, "metrics", constructed_log, "--json", "--settle", "1")
    assert code == 0
    m = json.loads(out)
    x = m["X"]
    assert x["convergence_time_s"] == 1.25  # t of step 1250: the error is below 0.1 m from then on
    assert x["violation_time_s"] == len(VIOLATION) * DT  # 300 steps outside
    assert x["min_margin"] == -0.25  # 1.8125 - 2.0625
    assert x["max_abs_error"] == 0.5  # steps 1000..1249 count after settling at 1 s
    after = np.r_[np.full(CONVERGED_AT - 1000, 0.5), np.full(N - CONVERGED_AT, 0.0625)]
    assert x["rms_error"] == float(np.sqrt(np.mean(after**2)))
    for axis in ("Y", "Z"):
        assert m[axis]["max_abs_error"] == 0.0 and m[axis]["convergence_time_s"] == 0.0
        assert m[axis]["violation_time_s"] == 0.0
    assert m["Y"]["min_margin"] == 19.0 and m["Z"]["min_margin"] == 15.0  # 20 - |Y|, 20 - |Z|
    assert m["phi"]["min_margin"] == pytest.approx(0.5 * 180 / math.pi)
    assert m["max_thrust_N"] == 30000.0 and m["max_torque_Nm"] == 15000.0
    assert m["hodo_rms_error"]["d1"] == [0.125, 0.0, 0.0]
    assert m["max_abs_position_m"] == [2.5, 1.0, 5.0]
    assert m["duration_s"] == pytest.approx(N * DT, abs=1e-12) and m["lost"] is False


def test_metrics_json_equals_the_in_process_metrics_of_the_same_run(constructed_log, capsys):
    _code, out, _ = heli_log(capsys, "metrics", constructed_log, "--json")
    assert json.loads(out) == metrics.compute(inprocess.series_from_runlog(constructed_run()))


def test_a_lost_vehicle_is_read_back_from_the_log(tmp_path, capsys):
    run = constructed_run()
    lost = RunLog(run.t[:2500], run.meas[:2500], run.out[:2500], run.truth[:2500], run.cmd[:2500], True, DT)
    path = write_constructed(tmp_path / "lost.mcap", lost)
    _code, out, _ = heli_log(capsys, "metrics", path, "--json")
    assert json.loads(out)["lost"] is True and json.loads(out)["duration_s"] == pytest.approx(2.5)


def test_tolerance_and_settle_options_change_what_they_should(constructed_log, capsys):
    _c, out, _ = heli_log(capsys, "metrics", constructed_log, "--json", "--tol", "0.05/1", "--settle", "2")
    m = json.loads(out)
    assert m["X"]["convergence_time_s"] is None  # 0.0625 m never gets below 0.05 m
    assert m["X"]["max_abs_error"] == 0.0625  # after 2 s only the small error is left


def test_launcher_metrics_equal_heli_log_metrics_json(process_run, capsys):
    m, log = process_run
    code, out, _ = heli_log(capsys, "metrics", log, "--json")
    assert code == 0 and json.loads(out) == m


# -- truncated logs ---------------------------------------------------------------------


def test_a_truncated_log_still_yields_metrics_and_every_command_says_so(constructed_log, tmp_path, capsys):
    data = constructed_log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])  # the recorder killed mid-run: no footer
    code, out, err = heli_log(capsys, "metrics", cut, "--json", "--settle", "1")
    assert code == 0 and "truncated" in err
    m = json.loads(out)
    kept = round(m["duration_s"] / DT)
    assert 0 < kept < N
    run = constructed_run()
    prefix = RunLog(run.t[:kept], run.meas[:kept], run.out[:kept], run.truth[:kept], run.cmd[:kept], False, DT)
    assert m == metrics.compute(inprocess.series_from_runlog(prefix), settle=1.0)
    code, out, _ = heli_log(capsys, "info", cut)
    assert code == 0 and "TRUNCATED" in out
    code, out, err = heli_log(capsys, "plot", cut, "--out", tmp_path / "figs")
    assert code == 0 and "truncated" in err and len(out.split()) == 15  # 14 of the paper + angle spectra
    code, _out, err = heli_log(capsys, "export", cut, "--csv", tmp_path / "csv", "--topic", "ODOMETRY")
    assert code == 0 and "truncated" in err
    with open(tmp_path / "csv" / "ODOMETRY_1_220.csv") as f:
        assert sum(1 for _ in f) - 1 >= kept  # every ODOMETRY of the complete chunks
    code, _out, err = heli_log(capsys, "report", cut, "--out", tmp_path / "report")
    assert code == 0 and "truncated" in err and "truncated log" in (tmp_path / "report" / "report.md").read_text()


# -- info ---------------------------------------------------------------------------------


def test_info_lists_channels_counts_rates_counters_and_metadata(process_run, capsys):
    _m, log = process_run
    code, out, _ = heli_log(capsys, "info", log)
    assert code == 0
    rows = {line.split()[0]: line.split()[1:] for line in out.splitlines() if line.startswith("/raw/")}
    # lockstep: every control frame (the scenario's rate of simulated time, the plant sub-stepping at 1 kHz
    # between): one state per control frame over the 3 s of log
    frame_hz = scenario.load("paper").control_rate_hz
    count, rate = rows["/raw/1/220/ODOMETRY"]
    assert int(count) == round(3.0 * frame_hz) and float(rate) == pytest.approx(frame_hz, rel=2e-3)
    assert int(rows["/raw/1/1/HIL_ACTUATOR_CONTROLS"][0]) == round(3.0 * frame_hz)
    assert "scenario paper, seed 1" in out and "lockstep" in out
    assert "dropped 0 (crc 0" in out  # the recorder's final counters
    assert "3.000 s of simulated time" in out and "version" in out and "complete" in out


# -- plots ----------------------------------------------------------------------------------


def _has_colour(image, hex_colour: str, tolerance: float = 0.04) -> bool:
    rgb = np.array([int(hex_colour[i : i + 2], 16) / 255 for i in (1, 3, 5)])
    return bool((np.abs(image[:, :, :3] - rgb).max(axis=2) < tolerance).sum() > 200)


def test_plot_draws_every_figure_of_a_real_run(process_run, tmp_path, capsys):
    _m, log = process_run
    code, out, _ = heli_log(capsys, "plot", log, "--out", tmp_path)
    assert code == 0
    names = sorted(p.name for p in tmp_path.glob("*.png"))
    assert len(names) == 15 and names[0] == "fig03_X.png" and names[-2] == "fig16_trajectory.png"
    assert names[-1] == "fig_angle_spectra.png"  # the angle spectra, dominant peak marked
    for name in names:
        image = imread(tmp_path / name)
        ink = (image[:, :, :3] < 0.9).any(axis=2).mean()
        assert image.shape[0] > 400 and image[:, :, :3].std() > 0.05 and ink > 0.02, name  # not blank
    for axis in ("03_X", "07_phi"):  # state, safe reference and bounds on one plot
        image = imread(tmp_path / f"fig{axis}.png")
        for part in ("state", "ref", "bound"):
            assert _has_colour(image, COLORS[part]), (axis, part)


# -- export ---------------------------------------------------------------------------------


def f32(values) -> list:
    return np.array([float(v) for v in values], np.float32).tolist()


def test_export_round_trips_the_values_of_the_raw_frames(process_run, tmp_path, capsys):
    _m, log = process_run
    code, out, _ = heli_log(capsys, "export", log, "--csv", tmp_path, "--topic", "ODOMETRY",
                            "--topic", "HELI_CTRL_*")  # fmt: skip
    assert code == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["HELI_CTRL_ATT_1_1.csv", "HELI_CTRL_POS_1_1.csv",
                                                          "ODOMETRY_1_220.csv"]  # fmt: skip
    decoder = FrameDecoder()
    frames = [decoder.decode(f) for topic, _t, f in recorder.read_log(log, topics=("/raw/1/220/ODOMETRY",),
                                                                       order="file")]  # fmt: skip
    with open(tmp_path / "ODOMETRY_1_220.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(frames) >= round(3.0 * scenario.load("paper").control_rate_hz)
    for row, msg in zip(rows, frames, strict=True):  # against pymavlink's own decoding (via mcap's reader)
        assert row["time_s"] == f"{msg.time_usec * 1e-6:.6f}" and int(row["time_usec"]) == msg.time_usec
        # float32 fields are written with 9 significant digits: they read back as the same float32
        fields = ("x", "y", "z", "vx", "yawspeed")
        assert f32(row[k] for k in fields) == f32(getattr(msg, k) for k in fields)
        assert f32(row[f"q[{i}]"] for i in range(4)) == f32(msg.q)
        assert math.isnan(float(row["pose_covariance[0]"]))


def test_export_of_a_constructed_log_gives_back_the_values_written(constructed_log, tmp_path, capsys):
    heli_log(capsys, "export", constructed_log, "--csv", tmp_path, "--topic", "HIL_ACTUATOR_CONTROLS")
    with open(tmp_path / "HIL_ACTUATOR_CONTROLS_1_1.csv") as f:
        rows = list(csv.DictReader(f))
    thrust = np.array([float(r["controls[0]"]) for r in rows], np.float32) * THRUST_FS
    assert (thrust == constructed_run().cmd[:, 0]).all()
    assert rows[1234]["time_s"] == "1.234000"


# -- report and ablations --------------------------------------------------------------------


def test_report_puts_runs_side_by_side(constructed_log, process_run, tmp_path, capsys):
    _m, log = process_run
    code, out, _ = heli_log(capsys, "report", constructed_log, log, "--out", tmp_path, "--settle", "1")
    assert code == 0
    text = (tmp_path / "report.md").read_text()
    rows = [line for line in text.splitlines() if line.startswith("| constructed |")]
    assert rows[0].split("|")[2:7] == [" 2.50 ", " 1.250 ", " 0.500 ", " 0.300 ", " 0.000 "]
    assert any(line.startswith(f"| {log.stem} |") for line in text.splitlines())
    assert "fig17_X.png" in text and imread(tmp_path / "fig17_X.png")[:, :, :3].std() > 0.05


def test_ablations_write_one_log_per_run_and_the_report(tmp_path, capsys):
    code = cli.main(["run", "--scenario", "paper", "--in-process", "--ablations", "--duration", "1",
                     "--log", str(tmp_path)])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 0
    assert sorted(p.name for p in tmp_path.glob("*.mcap")) == ["proposed.mcap", "without-fls.mcap",
                                                               "without-hodo.mcap", "without-spa.mcap"]  # fmt: skip
    text = (tmp_path / "report.md").read_text()
    for name in ("proposed", "without FLS", "without HODO", "without SPA"):
        assert f"| {name} |" in text and name in out
    code, out, _ = heli_log(capsys, "metrics", tmp_path / "without-spa.mcap", "--json")
    sc = scenario.load("paper").with_gains(use_spa=False)
    direct = metrics.compute(inprocess.series_from_runlog(inprocess.run(sc, duration=1.0, seed=1)))
    logged = json.loads(out)
    # positions go through the log unchanged, so the Table 3 figures agree exactly
    assert logged["X"] == direct["X"] and logged["max_abs_position_m"] == direct["max_abs_position_m"]


def test_a_log_written_by_logwrite_is_a_valid_mcap_file(constructed_log):
    reader = recorder.read_log(constructed_log)
    assert reader.truncated is False  # mcap's own seeking reader finds the summary
    assert reader.metadata["heli-sitl.run"]["scenario"] == "constructed"
    topics = {topic for topic, _t, _d in recorder.read_log(constructed_log, topics=("/mav/1/220/",), order="file")}
    assert topics == {"/mav/1/220/ODOMETRY", "/mav/1/220/HELI_SIM_TRUTH"}  # JSON twins for Foxglove


def test_the_foxglove_layout_plots_fields_that_a_log_has(constructed_log):
    """Every plotted path of foxglove/heli-sitl.json names a JSON topic of a run log and a field
    (with an index inside the array) of that topic's schema."""
    from pathlib import Path

    from mcap.reader import make_reader

    layout = json.loads((Path(__file__).parents[1] / "foxglove" / "heli-sitl.json").read_text())
    with open(constructed_log, "rb") as f:
        summary = make_reader(f).get_summary()
    schemas = {ch.topic: json.loads(summary.schemas[ch.schema_id].data) for ch in summary.channels.values()
               if ch.schema_id}  # fmt: skip
    paths = [p["value"] for panel in layout["configById"].values() for p in panel.get("paths", [])
             if "/HELI_CTRL_USER." not in p["value"]]  # a user's controller's: test_controller_api_log  # fmt: skip
    assert len(paths) >= 30
    for value in paths:
        topic, field = value.split(".")[0], value.split(".")[1]
        name, _, index = field.partition("[")
        prop = schemas[topic]["properties"][name]
        if index:
            assert prop["type"] == "array" and int(index.rstrip("]")) < prop["maxItems"], value
        else:
            assert "number" in prop["type"], value
    assert {"/log/sim"} <= {p.get("topicToRender") for p in layout["configById"].values()}


# -- bad input ---------------------------------------------------------------------------------


@pytest.mark.parametrize("command", ["info", "metrics", "plot", "report", "export", "recover"])
def test_bad_input_is_one_clear_line_and_a_non_zero_exit(command, tmp_path, capsys):
    extra = {"plot": ["--out", tmp_path / "o"], "report": ["--out", tmp_path / "o"],
             "export": ["--csv", tmp_path / "o"]}.get(command, [])  # fmt: skip
    code, _out, err = heli_log(capsys, command, tmp_path / "missing.mcap", *extra)
    assert code == 2 and "no such file" in err and "Traceback" not in err
    text = tmp_path / "notes.txt"
    text.write_text("not a log\n")
    code, _out, err = heli_log(capsys, command, text, *extra)
    assert code == 2 and "not an MCAP file" in err


def test_a_log_without_the_run_channels_is_refused_by_metrics_and_plot(tmp_path, capsys):
    from helisitl.protocol import constants as c
    from helisitl.protocol import dialect

    writer = logwrite.LogWriter(tmp_path / "heartbeats.mcap", {"scenario": "none"})
    mav = writer.mav((1, 1))
    writer.message((1, 1), mav.heartbeat_encode(c.MAV_TYPE_GENERIC, c.MAV_AUTOPILOT_GENERIC, 0, 0, c.MAV_STATE_ACTIVE))
    path = writer.finish()
    assert dialect.load() is not None
    for command, extra in (("metrics", []), ("plot", ["--out", tmp_path / "figs"])):
        code, _out, err = heli_log(capsys, command, path, *extra)
        assert code == 2 and "no ODOMETRY" in err
    code, out, _ = heli_log(capsys, "info", path)  # info still describes what is there
    assert code == 0 and "/raw/1/1/HEARTBEAT" in out
    code, _out, err = heli_log(capsys, "export", path, "--csv", tmp_path / "csv", "--topic", "ODOMETRY")
    assert code == 2 and "no channel matches ODOMETRY" in err
