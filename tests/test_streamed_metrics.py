"""Long logs score in bounded memory and to the same bits: numpy's pairwise sum fed in pieces, the metrics of
a series fed in blocks, and ``heli-log metrics`` / the launcher's scoring streaming a log chunk by chunk all
equal what ``metrics.compute`` makes of the whole series."""

import json

import numpy as np
import pytest
from test_logcli import THRUST_FS, TORQUE_FS, write_constructed
from test_logsplit import replay

from helisitl.analysis import metrics
from helisitl.analysis.pairwise import PairwiseSum
from helisitl.analysis.streamed import StreamedMetrics
from helisitl.logs import logcli, logscore, logseries, logsteps, logwrite
from helisitl.logs.parts import Split
from helisitl.run import inprocess, scenario


def same(a: dict, b: dict) -> bool:
    return json.dumps(a) == json.dumps(b)  # floats by their repr: bit for bit, and the keys in order


@pytest.mark.parametrize("count", [0, 1, 7, 8, 127, 128, 129, 1000, 8193, 65_537, 300_001])
def test_the_pairwise_sum_in_pieces_is_numpy_s(count):
    rng = np.random.default_rng(count)
    values = rng.standard_normal(count) ** 2 * 10.0 ** rng.uniform(-4, 6, count)
    total = PairwiseSum(count)
    start = 0
    while start < count:
        size = int(rng.integers(1, 3000))
        total.add(values[start : start + size])
        start += size
    assert total.total == (np.add.reduce(values) if count else 0.0)
    if count:
        assert total.mean() == np.mean(values)


def test_a_pairwise_sum_refuses_more_values_than_its_count():
    total = PairwiseSum(3)
    with pytest.raises(ValueError, match="was given 4"):
        total.add(np.ones(4))


def random_series(n: int, rng, dt: float = 0.004) -> dict:
    t = np.arange(n, dtype=np.int64) * round(dt * 1e6) * 1e-6
    state = rng.standard_normal((n, 6)).astype(np.float32).astype(np.float64)
    series = {
        "t": t, "dt": dt, "lost": False, "state": state,
        "ref": state + rng.standard_normal((n, 6)) * np.linspace(2, 0.01, n)[:, None],  # converges late
        "low": np.full((n, 6), -1.5), "up": np.full((n, 6), 1.5),
        "thrust": rng.uniform(0, 30000, n), "torque": rng.uniform(-20000, 20000, (n, 3)),
        "d1_hat": rng.standard_normal((n, 3)), "d2_hat": rng.standard_normal((n, 3)),
        "d1_lumped": rng.standard_normal((n, 3)), "d2_lumped": rng.standard_normal((n, 3)),
        "pos_c": rng.standard_normal((n, 3)), "pos_d": rng.standard_normal((n, 3)),
        "z3": rng.standard_normal((n, 3)), "rates": rng.standard_normal((n, 3)), "torque_max": 20000.0,
    }  # fmt: skip
    series["torque"][n // 3, 1] = 20000.0  # at the limit once
    return series


def streamed(series: dict, blocks, settle: float = 10.0) -> dict:
    n = len(series["t"])
    after = int(np.count_nonzero(series["t"] >= settle))
    acc = StreamedMetrics(n, after, series["dt"], settle=settle, torque_max=series["torque_max"])
    edges = [0, *sorted(blocks), n]
    for lo, hi in zip(edges, edges[1:], strict=False):
        acc.add({k: (v[lo:hi] if isinstance(v, np.ndarray) else v) for k, v in series.items()})
    return acc.result()


@pytest.mark.parametrize("case", ["plain", "nan", "short", "converged"])
def test_the_metrics_of_a_series_in_blocks_are_compute_s(case):
    rng = np.random.default_rng(7)
    n = {"short": 1500, "plain": 20_000}.get(case, 12_000)  # short: 6 s, nothing after the 10 s settle
    series = random_series(n, rng)
    if case == "nan":
        series["state"][5000, 4] = np.nan
        series["d2_hat"][9000, 0] = np.nan
    if case == "converged":
        series["ref"] = series["state"].copy()
    whole = metrics.compute(series)
    for blocks in ([], [1], [n - 1], list(rng.integers(1, n, 40)), list(range(128, n, 977))):
        assert same(streamed(series, set(blocks)), whole), blocks


def paper_log(path, seconds: float = 14.0):
    sc = scenario.load("paper")
    run = inprocess.run(sc, duration=seconds, seed=1)
    meta = {"scenario": "paper", "seed": 1, "duration": seconds, "dt": run.dt, "mode": "in-process",
            "thrust_fullscale": THRUST_FS, "torque_fullscale": TORQUE_FS}  # fmt: skip
    return logwrite.write_runlog(run, path, meta, THRUST_FS, TORQUE_FS)


@pytest.fixture(scope="module")
def flown_log(tmp_path_factory):
    return paper_log(tmp_path_factory.mktemp("streamed") / "paper14.mcap")


def whole_metrics(path, **kw) -> dict:
    series, _log = logseries.load(path)
    return metrics.compute(series, **kw)


def test_a_flown_log_streamed_is_scored_as_the_whole_series(flown_log, monkeypatch):
    monkeypatch.setattr(logsteps, "BLOCK_STEPS", 1000)  # many blocks, each channel's rows cut at chunk ends
    done = logsteps.metrics(flown_log)
    assert not done.whole and done.steps > 3000
    assert same(done.metrics, whole_metrics(flown_log))
    tight = logsteps.metrics(flown_log, settle=2.0, tol_pos=0.01, tol_deg=0.1)
    assert same(tight.metrics, whole_metrics(flown_log, settle=2.0, tol_pos=0.01, tol_deg=0.1))


def test_heli_log_metrics_and_the_launcher_s_scoring_stream(flown_log, capsys):
    assert logcli.main(["metrics", str(flown_log), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == json.loads(json.dumps(whole_metrics(flown_log)))
    series = logseries.series_from_log(flown_log, THRUST_FS, TORQUE_FS, 0.004)
    series["lost"] = True
    assert same(logscore.score(flown_log, THRUST_FS, TORQUE_FS, 0.004, lost=True), metrics.compute(series))


def test_a_constructed_log_streamed_is_scored_exactly(tmp_path):
    path = write_constructed(tmp_path / "constructed.mcap")
    done = logsteps.metrics(path, settle=1.0)
    assert not done.whole and same(done.metrics, whole_metrics(path, settle=1.0))


def test_a_split_log_streams_as_one(flown_log, tmp_path):
    _stats, paths = replay(flown_log, tmp_path / "split.mcap", Split(max_ns=3 * 10**9))  # parts of 3 simulated s
    assert len(paths) >= 4
    for given in (paths[0].parent, paths[0]):
        assert same(logsteps.metrics(given).metrics, whole_metrics(flown_log))


def test_a_log_without_dt_is_scored_whole_to_the_same_metrics(tmp_path):
    sc = scenario.load("paper")
    run = inprocess.run(sc, duration=11.0, seed=1)
    path = logwrite.write_runlog(run, tmp_path / "nodt.mcap", {"scenario": "paper"}, THRUST_FS, TORQUE_FS)
    done = logsteps.metrics(path)
    assert done.whole and same(done.metrics, whole_metrics(path))
    given = logsteps.metrics(path, scales=(THRUST_FS, TORQUE_FS, run.dt))  # the launcher's scoring gives them
    assert not given.whole and same(given.metrics, done.metrics)


def test_a_log_without_step_channels_is_a_clear_error(tmp_path):
    from helisitl.logs.sink import McapSink

    empty = tmp_path / "empty.mcap"
    McapSink(empty, {"scenario": "hover", "dt": "0.004"}).finish()
    with pytest.raises(logseries.LogError, match="no ODOMETRY"):
        logsteps.metrics(empty)


def test_a_log_that_grows_between_the_two_passes_is_scored_as_counted(flown_log, tmp_path, monkeypatch):
    shorter = paper_log(tmp_path / "paper11.mcap", seconds=11.0)  # the same flight, 3 s less of it
    walk = logsteps._each_step_block
    calls = []

    def growing(path, on_block, sysid=None):  # the first pass sees the log as it was, the second as it grew
        calls.append(path)
        return walk(shorter if len(calls) == 1 else flown_log, on_block, sysid)

    monkeypatch.setattr(logsteps, "_each_step_block", growing)
    done = logsteps.metrics(flown_log)
    assert len(calls) == 2
    assert same(done.metrics, whole_metrics(shorter))
