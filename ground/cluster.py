"""Flights as tasks: on this host's cores (``multiprocessing``, spawn) or on a Dask cluster
(issue 30). The one place ``rhc-sim --sweep`` and ``rhc-optimum --sweep`` hand their flights out.

Why Dask (``dask.distributed``) and not Ray: both run Python functions as tasks on many hosts and
retry a lost worker's; Dask is one ``pip install`` of pure Python whose scheduler and workers are
two console scripts (``dask scheduler``, ``dask worker ADDRESS``) that need nothing else on the
hosts, while Ray brings a ~100 MB binary wheel with its own object store, dashboard and head node
process group, for features (actors, GPUs, autoscaling) a sweep of independent flights does not
use.

A flight is a pure function of its job (its spec and index), so where it runs changes nothing:
the per-flight results on a cluster are those of ``--jobs`` (``tests/test_cluster.py``). A worker
lost mid-sweep (its host down, its process killed) has its flights run again elsewhere by the
scheduler (Dask's ``allowed-failures``, 3 by default); a flight that raises is retried
:data:`RETRIES` times, then its error ends the sweep naming it.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Iterable, Iterator

from rhcflight.common.options import limit_blas_threads

__all__ = ["LOCAL", "RETRIES", "check_cluster", "map_unordered"]

#: ``--cluster local``: a Dask ``LocalCluster`` on this host (``--jobs`` processes, one thread each).
LOCAL = "local"
#: A task that raised is run again this many times before the sweep stops with its error.
RETRIES = 2


def check_cluster(address: str | None, jobs: int | None) -> None:
    """ValueError naming the option: an address Dask can dial (``local``, ``tcp://HOST:PORT`` or
    ``HOST:PORT``), and ``--jobs`` only with ``local`` (a cluster's workers are its own)."""
    if address is None:
        return
    if address != LOCAL:
        rest = address.removeprefix("tcp://")
        host, sep, port = rest.rpartition(":")
        if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
            raise ValueError(f"--cluster {address!r}: expected 'local' or a scheduler's tcp://HOST:PORT "
                             "(port 1..65535; the scheduler prints it: dask scheduler --port 8786)")
        if jobs is not None:
            raise ValueError(f"--jobs {jobs} with --cluster {address}: the cluster's workers are its own "
                             "(--jobs sizes a --cluster local)")
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise ValueError("--cluster needs dask.distributed: pip install 'rhcflight[cluster]'") from None


def _run(fn: Callable, job):
    """A task on a Dask worker: one BLAS thread, as in the local pool's initializer."""
    limit_blas_threads()
    return fn(job)


def map_unordered(fn: Callable, jobs: list, *, workers: int, cluster: str | None = None, progress: bool = False,
                  desc: str = "sweep") -> Iterator:
    """``fn(job)`` for every job, in the order they finish: over ``workers`` local processes
    (``cluster`` None) or as tasks on the Dask cluster at ``cluster`` (:data:`LOCAL`: started here
    with ``workers`` processes, ended after). ``fn`` is a module-level function (it pickles)."""
    it: Iterable
    if cluster is None:
        # spawn, not fork: a clean interpreter per worker (no inherited solver or thread state)
        with mp.get_context("spawn").Pool(workers, initializer=limit_blas_threads) as pool:
            yield from _progress(pool.imap_unordered(fn, jobs), len(jobs), progress, desc)
        return
    from distributed import Client, LocalCluster, as_completed

    local = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None) \
        if cluster == LOCAL else None
    try:
        with Client(local if local is not None else cluster, timeout="30s") as client:
            # one key per flight: the scheduler knows each (a lost worker's are rescheduled by key)
            futures = client.map(_run, [fn] * len(jobs), jobs, key=[f"{desc}-{i}" for i in range(len(jobs))],
                                 pure=False, retries=RETRIES)
            for fut in _progress(as_completed(futures), len(jobs), progress, desc):
                yield fut.result()
    finally:
        if local is not None:
            local.close()


def _progress(it: Iterable, n: int, progress: bool, desc: str) -> Iterable:
    if not progress:
        return it
    from tqdm import tqdm

    return tqdm(it, total=n, desc=desc, unit="flight")
