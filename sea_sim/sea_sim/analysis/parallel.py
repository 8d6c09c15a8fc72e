"""Map a function over work items on the local cores, a Ray or a Dask cluster.

``local`` (the default) is ``concurrent.futures.ProcessPoolExecutor``; ``ray``
and ``dask`` are optional (``pip install ray`` / ``pip install
"dask[distributed]"``, pins in the analysis README section): without an
``address`` they start a local instance with ``jobs`` worker processes, with
one they join that cluster. Workers must be able to import ``sea_control`` and
``sea_sim`` (the same checkout or installed packages; local instances inherit
this process's environment, PYTHONPATH included).

Results come back in the order of ``items`` whatever order they finish in; a
tqdm bar on stderr counts them as they finish.
"""
from __future__ import annotations

import os
import resource
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Callable, Sequence

__all__ = ["BACKENDS", "BackendUnavailable", "parallel_map", "cpu_seconds"]

BACKENDS = ("local", "ray", "dask")


def cpu_seconds() -> float:
    """User + system CPU time of this process and its finished children [s] (the
    local pool's workers are reaped when the pool closes)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(
        resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


class BackendUnavailable(RuntimeError):
    """The requested backend's package is not installed (the message says how)."""


def _bar(total: int, enabled: bool, desc: str):
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit="run", file=sys.stderr, disable=not enabled)


def _local(fn, items, jobs, progress, desc):
    out = [None] * len(items)
    with _bar(len(items), progress, desc) as bar:
        if jobs <= 1:
            for i, item in enumerate(items):
                out[i] = fn(item)
                bar.update()
            return out
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = {pool.submit(fn, item): i for i, item in enumerate(items)}
            for fut in as_completed(futures):
                out[futures[fut]] = fut.result()
                bar.update()
    return out


def _ray(fn, items, jobs, address, progress, desc):
    try:
        import ray
    except ImportError:
        raise BackendUnavailable("--backend ray needs Ray: pip install 'ray==2.60.1' "
                                 "(see the analysis section of the README)") from None
    started = not ray.is_initialized()
    if started:
        kwargs = dict(include_dashboard=False, log_to_driver=False, logging_level="ERROR")
        if address:
            ray.init(address=address, **kwargs)
        else:
            # a local instance: workers get this environment (PYTHONPATH) explicitly
            env = {k: os.environ[k] for k in ("PYTHONPATH", "SEA_CONFIG_DIR") if k in os.environ}
            ray.init(num_cpus=jobs, runtime_env={"env_vars": env}, **kwargs)
    try:
        remote = ray.remote(num_cpus=1)(fn)
        refs = [remote.remote(item) for item in items]
        index = {ref: i for i, ref in enumerate(refs)}
        out = [None] * len(items)
        pending = list(refs)
        with _bar(len(items), progress, desc) as bar:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    out[index[ref]] = ray.get(ref)
                    bar.update()
        return out
    finally:
        if started:
            ray.shutdown()


def _dask(fn, items, jobs, address, progress, desc):
    try:
        from dask.distributed import Client, LocalCluster, as_completed as dask_completed
    except ImportError:
        raise BackendUnavailable("--backend dask needs Dask: pip install "
                                 "'dask[distributed]==2026.11.0' (see the analysis section "
                                 "of the README)") from None
    cluster = None
    if address:
        client = Client(address)
    else:
        cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    try:
        futures = client.map(fn, list(items), pure=False)
        index = {fut.key: i for i, fut in enumerate(futures)}
        out = [None] * len(items)
        with _bar(len(items), progress, desc) as bar:
            for fut in dask_completed(futures):
                out[index[fut.key]] = fut.result()
                bar.update()
        return out
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def parallel_map(fn: Callable, items: Sequence, backend: str = "local", jobs: int | None = None,
                 address: str | None = None, progress: bool = True, desc: str = "") -> list:
    """``[fn(item) for item in items]``, spread over workers.

    Parameters
    ----------
    fn : callable
        A module-level function (it is pickled by reference).
    items : sequence
        Picklable work items.
    backend : {'local', 'ray', 'dask'}
    jobs : int, optional
        Worker processes for local pools and local Ray/Dask instances
        (default: all cores; 1 runs in this process for ``local``).
    address : str, optional
        An existing Ray (``ray://host:10001`` or ``auto``) or Dask
        (``tcp://host:8786``) cluster to join instead of starting one.
    progress : bool
        Show the tqdm bar.
    """
    jobs = max(1, jobs or os.cpu_count() or 1)
    items = list(items)
    if backend == "local":
        if address:
            raise ValueError("--address needs --backend ray or dask")
        return _local(fn, items, jobs, progress, desc)
    if backend == "ray":
        return _ray(fn, items, jobs, address, progress, desc)
    if backend == "dask":
        return _dask(fn, items, jobs, address, progress, desc)
    raise ValueError(f"unknown backend {backend!r}; one of {', '.join(BACKENDS)}")
