"""Python thread pools for kernels that run without the GIL (the clean-up's tiles,
the level figures), kept for the life of the process rather than started by each run."""
from __future__ import annotations

import concurrent.futures
import os
import threading


_pools: dict[tuple[str, int, int], concurrent.futures.ThreadPoolExecutor] = {}
_pools_lock = threading.Lock()


def thread_pool(n: int, purpose: str) -> concurrent.futures.ThreadPoolExecutor:
    """A pool of ``n`` (> 0) threads for kernels that run without the GIL, kept for
    the process: one per purpose and thread count (callers on several threads may
    ask for different counts, and none may shut down a pool another is using),
    made again in a forked child (which has the pool's object but not its threads)."""
    key = (purpose, n, os.getpid())
    with _pools_lock:
        pool = _pools.get(key)
        if pool is None:
            pool = _pools[key] = concurrent.futures.ThreadPoolExecutor(
                max_workers=n, thread_name_prefix=f"heightmesh-{purpose}")
    return pool
