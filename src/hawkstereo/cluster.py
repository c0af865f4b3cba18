"""Where frames are computed: this process, a Dask LocalCluster of worker processes, or a Dask cluster.

`hawkstereo batch` and `hawkstereo map` both take ``--scheduler local | processes | dask://HOST:PORT``;
this module turns that into a Dask client (or None for in-process) and closes what it opened. Dask is an
extra (`pip install 'hawkstereo[dask]'`), imported only when a cluster is asked for.
"""

from __future__ import annotations

import os

from hawkstereo.errors import HawkStereoError

SCHEDULERS = "local | processes | dask://HOST:PORT"


def open_client(scheduler: str, workers: int | None = None):
    """(a Dask Client or None for in-process, a description for the summary)."""
    if scheduler == "local":
        return None, "local (this process)"
    if scheduler != "processes" and not scheduler.startswith("dask://"):
        raise HawkStereoError(f"--scheduler '{scheduler}': expected {SCHEDULERS}")
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise HawkStereoError(f"--scheduler {scheduler} needs Dask: pip install 'hawkstereo[dask]'") from None
    if scheduler == "processes":
        import logging

        import dask

        n = workers or os.cpu_count() or 1
        threads = max(1, (os.cpu_count() or 1) // n)
        # Dask's sampling profiler walks the worker's stack every 10 ms: CPU the frames need, so off.
        # Its nanny also sets MALLOC_TRIM_THRESHOLD_, which turns off glibc's adaptive mmap threshold:
        # every image-sized array becomes a fresh mmap, page faults and all. Keep only the thread caps.
        environ = {k: threads for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
        with dask.config.set(
            {"distributed.worker.profile.enabled": False, "distributed.nanny.pre-spawn-environ": environ}
        ):
            # one thread per worker: the stages hold the GIL for much of their time, processes scale
            cluster = LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=logging.ERROR
            )
        return Client(cluster), f"dask LocalCluster, {n} worker processes"
    address = "tcp://" + scheduler[len("dask://") :]
    try:
        client = Client(address, timeout=10)
    except (OSError, TimeoutError) as exc:
        raise HawkStereoError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
    return client, f"dask cluster at {address}, {len(client.scheduler_info().get('workers', {}))} workers"


def worker_threads(client, scheduler: str) -> int | None:
    """OpenCV threads for each worker of a LocalCluster (the cores shared out); None on a remote cluster,
    whose machines are not this one."""
    if scheduler != "processes":
        return None
    n = len(client.scheduler_info().get("workers", {}))
    return max(1, (os.cpu_count() or 1) // n) if n else None


def close_client(client, scheduler: str) -> None:
    """Close the client, and the LocalCluster when this run started it (a remote cluster lives on)."""
    if client is None:
        return
    cluster = getattr(client, "cluster", None)
    client.close()
    if cluster is not None and scheduler == "processes":
        cluster.close()
