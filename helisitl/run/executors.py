"""Where the runs of a batch execute: this process, local worker processes, or a Dask cluster.

Each executor calls ``on_result(record)`` as runs finish (in any order) and stops every worker
on Ctrl-C before re-raising, so the caller can still summarise what finished. Results do not
depend on the executor: a run is a pure function of (spec, seed).
"""

from __future__ import annotations

import multiprocessing
import signal

from .montecarlo import MonteCarloError, Runner, Spec, run_seed


def controller_problem(name: str) -> str | None:
    """Why this process cannot fly controller ``name`` (None: it can); run on every Dask worker."""
    from autopilot import api, plugins

    try:
        plugins.resolve(name)
    except (plugins.UnknownController, api.ControllerError) as exc:
        return str(exc)
    return None


def run_here(spec: Spec, seeds: list[int], on_result) -> None:
    runner = Runner(spec)
    for seed in seeds:
        on_result(runner.run(seed))


def _ignore_sigint():
    # the parent owns Ctrl-C (and SIGTERM): it terminates the pool, so a worker must not die half-way
    # on its own, and pool.terminate()'s SIGTERM must simply end it
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _pool_run(args):
    return run_seed(*args)


def run_local(spec: Spec, seeds: list[int], jobs: int, on_result) -> None:
    """``jobs`` worker processes. Forked after the parent compiled the loop, so they start warm;
    the compiled code is also on disk (numba cache) for platforms without fork."""
    if jobs <= 1:
        run_here(spec, seeds, on_result)
        return
    Runner(Spec(spec.raw, spec.source, duration=0.002, controller=spec.controller)).run(0)  # compile here
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    pool = multiprocessing.get_context(method).Pool(jobs, initializer=_ignore_sigint)
    try:
        for rec in pool.imap_unordered(_pool_run, [(spec, s) for s in seeds], chunksize=1):
            on_result(rec)
    except BaseException:
        pool.terminate()
        raise
    else:
        pool.close()
    finally:
        pool.join()


def run_dask(spec: Spec, seeds: list[int], address: str, on_result) -> None:
    """The same runs on a Dask distributed cluster (``pip install 'heli-sitl[cluster]'``)."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise RuntimeError("--cluster needs Dask distributed: pip install 'dask[distributed]'") from None
    with Client(address, set_as_default=False) as client:
        unable = {worker: why for worker, why in client.run(controller_problem, spec.controller).items() if why}
        if unable:  # before any run starts: a batch with holes where one worker lacks the package is no result
            worker, why = sorted(unable.items())[0]
            raise MonteCarloError(f"--controller {spec.controller}: {len(unable)} of the cluster's workers cannot "
                               f"load it (install it there), e.g. {worker}: {why}")  # fmt: skip
        futures = [client.submit(run_seed, spec, s, pure=False) for s in seeds]
        try:
            for fut in as_completed(futures, loop=client.loop):
                on_result(fut.result())
        except BaseException:
            client.cancel(futures)
            raise
