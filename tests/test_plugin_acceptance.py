"""Issue 22's acceptance: the example controller package, installed with pip outside the repository, flies
everywhere a controller name goes: in process and as separate processes (the same metrics, byte for byte),
in ``heli-sitl compare`` (its row), in ``heli-sitl montecarlo --seeds 50`` (local and on a local Dask
cluster of two workers: the same runs), and in its own pytest file through the ``heli`` fixture."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(work dir, env) with the example pip-installed into a directory of its own on PYTHONPATH."""
    root = tmp_path_factory.mktemp("plugin")
    package = root / "heli-lqr"
    shutil.copytree(REPO / "examples" / "controllers", package, ignore=shutil.ignore_patterns("__pycache__"))
    site = root / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(site),
                    str(package)], check=True, cwd=root, timeout=600)  # fmt: skip
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), str(site)]))
    return root, env, package


def heli_sitl(env, cwd, *args, timeout=1200) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "helisitl.run.cli", *args], env=env, cwd=cwd, capture_output=True,
                          text=True, timeout=timeout)  # fmt: skip


def test_the_installed_controller_is_listed_with_its_parameters(installed):
    root, env, _ = installed
    out = heli_sitl(env, root, "controllers")
    assert out.returncode == 0, out.stderr
    assert "lqr_compiled (compiled): LQR (hover, compiled)" in out.stdout
    assert "q_att = 100000 [0.01, 1e+07]" in out.stdout


def test_in_process_and_separate_processes_give_the_same_metrics(installed):
    root, env, _ = installed
    common = ("run", "--scenario", "paper", "--duration", "10", "--controller", "lqr_compiled")
    here = heli_sitl(env, root, *common, "--in-process", "--metrics-json", str(root / "in.json"))
    apart = heli_sitl(env, root, *common, "--metrics-json", str(root / "sep.json"), "--log", str(root / "sep.mcap"))
    assert here.returncode == 0, here.stderr[-2000:]
    assert apart.returncode == 0, apart.stderr[-2000:]
    assert (root / "in.json").read_bytes() == (root / "sep.json").read_bytes()
    assert not json.loads((root / "in.json").read_text())["lost"]


def test_compare_puts_its_row_beside_the_shipped_ones(installed):
    root, env, _ = installed
    out = heli_sitl(env, root, "compare", "--controllers", "proposed,lqr_compiled", "--duration", "5",
                    "--log", str(root / "cmp"))  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    report = (root / "cmp" / "report.md").read_text()
    assert "| LQR (hover, compiled) |" in report and "| proposed |" in report


def _runs(out_dir: Path) -> list:
    return sorted(json.loads((out_dir / "runs.json").read_text()), key=lambda r: r["seed"])


def test_montecarlo_local_and_on_a_dask_cluster_agree(installed):
    distributed = pytest.importorskip("distributed")
    root, env, _ = installed
    batch = ("montecarlo", "--controller", "lqr_compiled", "--seeds", "50", "--duration", "2", "--no-log")
    local = heli_sitl(env, root, *batch, "--jobs", "2", "--out", str(root / "mc-local"))
    assert local.returncode == 0, local.stderr[-2000:]
    saved = list(sys.path)
    sys.path.extend(env["PYTHONPATH"].split(os.pathsep))  # the workers start with this process's path
    try:
        with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                      dashboard_address=None) as cluster:  # fmt: skip
            dask = heli_sitl(env, root, *batch, "--cluster", cluster.scheduler_address, "--out", str(root / "mc-dask"))
    finally:
        sys.path[:] = saved
    assert dask.returncode == 0, dask.stderr[-2000:]
    local_runs, dask_runs = _runs(root / "mc-local"), _runs(root / "mc-dask")
    assert len(local_runs) == 50 and all("metrics" in r for r in local_runs)
    assert local_runs == dask_runs


def test_a_cluster_whose_workers_cannot_load_it_is_refused_before_any_run(installed, tmp_path):
    distributed = pytest.importorskip("distributed")
    root, env, package = installed
    # a controller only this client can import: its module appears after the workers started
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:  # fmt: skip
        (tmp_path / "only_here.py").write_text("from heli_lqr import LQR_COMPILED as LAW\n")
        client_env = dict(env, PYTHONPATH=os.pathsep.join([env["PYTHONPATH"], str(tmp_path)]))
        out = heli_sitl(client_env, root, "montecarlo", "--controller", "only_here:LAW", "--seeds", "4",
                        "--duration", "2", "--no-log", "--cluster", cluster.scheduler_address,
                        "--out", str(root / "mc-refused"))  # fmt: skip
    assert out.returncode == 2
    assert "2 of the cluster's workers cannot load it" in out.stderr and "only_here" in out.stderr
    assert not (root / "mc-refused" / "runs.json").exists()


def test_its_own_pytest_file_flies_it_with_the_heli_fixture(installed):
    root, env, package = installed
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:rerunfailures",
                          str(package / "tests")], env=env, cwd=root, capture_output=True, text=True,
                         timeout=1200)  # fmt: skip
    assert out.returncode == 0, out.stdout[-3000:]
    assert "6 passed" in out.stdout
