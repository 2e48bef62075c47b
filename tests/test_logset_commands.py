"""Every ``heli-log`` command takes a split log, given as its folder or its first part, as one log: the same
answers as the unsplit log's (metrics, CSV files, a JSON rewrite's messages), the same files written."""

import json

import pytest
from test_logsplit import replay, source_log  # noqa: F401 - the fixture

from helisitl.logs import logcli
from helisitl.logs.logread import read_messages
from helisitl.logs.parts import Split, parts_of, set_folder


@pytest.fixture(scope="module")
def logs(source_log, tmp_path_factory):  # noqa: F811
    out = tmp_path_factory.mktemp("set")
    _stats, (whole,) = replay(source_log, out / "whole.mcap")
    _stats, paths = replay(source_log, out / "split.mcap", Split(max_ns=2 * 10**9))
    assert len(paths) >= 3
    return whole, paths


def run(capsys, *argv) -> str:
    assert logcli.main([str(a) for a in argv]) == 0, capsys.readouterr().err
    return capsys.readouterr().out


@pytest.mark.parametrize("given", ["folder", "first part"])
def test_every_command_takes_the_set(logs, given, tmp_path, capsys):
    whole, paths = logs
    log = paths[0].parent if given == "folder" else paths[0]
    assert f"in {len(paths)} parts" in run(capsys, "info", log)
    assert json.loads(run(capsys, "metrics", log, "--json")) == json.loads(run(capsys, "metrics", whole, "--json"))
    run(capsys, "export", log, "--csv", tmp_path / "csv")
    run(capsys, "export", whole, "--csv", tmp_path / "csv-whole")
    files = sorted(p.name for p in (tmp_path / "csv").iterdir())
    assert files and files == sorted(p.name for p in (tmp_path / "csv-whole").iterdir())
    assert all((tmp_path / "csv" / f).read_text() == (tmp_path / "csv-whole" / f).read_text() for f in files)
    run(capsys, "plot", log, "--out", tmp_path / "plots")
    assert any(p.suffix == ".png" for p in (tmp_path / "plots").iterdir())
    run(capsys, "report", log, whole, "--out", tmp_path / "report")
    assert any((tmp_path / "report").iterdir())
    assert "parts" in run(capsys, "recover", log, "--out", tmp_path / "recovered")
    assert list(read_messages(tmp_path / "recovered", order="file")) == list(read_messages(log, order="file"))


def test_heli_log_json_rewrites_every_part_into_a_set(logs, tmp_path, capsys):
    whole, paths = logs
    out = run(capsys, "json", paths[0].parent, "--out", tmp_path / "twins.mcap", "--json-rate", "all")
    assert f"{set_folder(tmp_path / 'twins.mcap')}: {len(paths)} parts" in out
    copied = parts_of(set_folder(tmp_path / "twins.mcap"))
    assert len(copied) == len(paths) and not any(read_messages(p).truncated for p in copied)
    run(capsys, "json", whole, "--out", tmp_path / "whole-twins.mcap", "--json-rate", "all")
    # a twin of every frame: the set's copy holds the unsplit copy's messages, part after part
    assert list(read_messages(copied[0], order="file")) == list(read_messages(tmp_path / "whole-twins.mcap",
                                                                              order="file"))  # fmt: skip
