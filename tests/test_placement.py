"""CPU placement of a run's processes (helisitl/run/placement.py): the lockstep pair on one
CPU, the rest on the others; runs side by side never share a pair's CPU; nothing pinned on one CPU."""

import dataclasses
import os
import subprocess
import sys

import pytest

from helisitl.run import placement


@pytest.fixture(autouse=True)
def private_locks(tmp_path, monkeypatch):
    monkeypatch.setattr(placement, "LOCK_DIR", tmp_path / "cpus")


def test_the_pair_gets_the_highest_cpu_and_the_others_the_rest():
    p = placement.reserve({0, 1, 2, 3})
    try:
        assert p.pair == 3 and p.others == {0, 1, 2}
        assert p.env(False) == {placement.CPUS_ENV: "0,1,2"}
        # split (the default): the pair's main threads on its CPU, the threads they start (zenoh's) with the others
        assert p.env(True) == {placement.CPUS_ENV: "3", placement.THREADS_ENV: "0,1,2"}
        assert dataclasses.replace(p, split=False).env(True) == {placement.CPUS_ENV: "3"}  # every thread there
    finally:
        p.release()


def test_heli_pin_split_0_keeps_every_thread_of_the_pair_on_its_cpu(monkeypatch):
    monkeypatch.setenv(placement.SPLIT_ENV, "0")
    p = placement.reserve({0, 1})
    try:
        assert not p.split and p.env(True) == {placement.CPUS_ENV: "1"}
        assert "zenoh threads" not in p.describe()
    finally:
        p.release()


def test_runs_side_by_side_take_different_cpus_and_give_them_back():
    first = placement.reserve({0, 1})
    second = placement.reserve({0, 1})
    assert (first.pair, second.pair) == (1, 0)
    assert placement.reserve({0, 1}) is None  # none left: the third run pins nothing
    first.release()
    again = placement.reserve({0, 1})
    assert again.pair == 1
    again.release()
    second.release()


def test_a_held_cpu_is_freed_when_its_holder_dies(tmp_path):
    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time; from pathlib import Path; from helisitl.run import placement; "
        f"placement.LOCK_DIR = Path({str(tmp_path / 'cpus')!r}); p = placement.reserve({{0, 1}}); "
        "print(p.pair, flush=True); time.sleep(60)")], stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "1"
        taken = placement.reserve({0, 1})
        assert taken.pair == 0
        taken.release()
    finally:
        holder.kill()
        holder.wait()
    freed = placement.reserve({0, 1})
    assert freed.pair == 1  # the kernel dropped the dead launcher's lock
    freed.release()


def test_one_cpu_pins_nothing():
    assert placement.reserve({0}) is None


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_a_child_confines_itself_to_the_cpus_in_its_environment_and_ignores_bad_ones():
    code = ("from helisitl.run import placement; import os; placement.apply_from_env(); "
            "print(sorted(os.sched_getaffinity(0)))")  # fmt: skip
    cpu = max(os.sched_getaffinity(0))
    out = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, **{placement.CPUS_ENV: str(cpu)}),
                         capture_output=True, text=True, check=True).stdout  # fmt: skip
    assert out.strip() == f"[{cpu}]"
    for bad in ("x", "-1", "9999"):  # malformed, or not a CPU of ours: runs anywhere, no traceback
        r = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, **{placement.CPUS_ENV: bad}),
                           capture_output=True, text=True)  # fmt: skip
        assert r.returncode == 0 and r.stdout.strip() == str(sorted(os.sched_getaffinity(0))), (bad, r.stderr)


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2, reason="2 CPUs")
def test_a_lockstep_process_starts_on_the_others_and_moves_its_main_thread_to_the_pair():
    pair, other = sorted(os.sched_getaffinity(0))[-1], sorted(os.sched_getaffinity(0))[0]
    code = (
        "import os, threading; from helisitl.run import placement; from helisitl.transport import local_line; "
        "placement.apply_from_env(); "
        "seen = []; t = threading.Thread(target=lambda: seen.append(os.sched_getaffinity(0))); t.start(); "
        "t.join(); local_line.pin_main_thread(); print(sorted(seen[0])); print(sorted(os.sched_getaffinity(0)))"
    )
    env = dict(os.environ, **{placement.CPUS_ENV: str(pair), placement.THREADS_ENV: str(other)})
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert out.stdout.split() == [f"[{other}]", f"[{pair}]"], out.stderr  # a thread started first: the others'
