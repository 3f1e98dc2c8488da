"""Thread pools, set on purpose.

On a small box, numpy's BLAS, torch's intra-op pool and the servers' own worker threads all default
to "one per core" and oversubscribe each other (measured here: a FastAPI endpoint doing one
1000x512 product served 4,454 req/s with single-threaded BLAS vs 31 req/s with the defaults).
Request-serving processes use single-threaded BLAS and parallelise across requests; compute
stages (encoder forward passes, segmentation) get the cores explicitly.
"""

from __future__ import annotations

import os
import sys


def configure_threads(blas_threads: int = 1, torch_threads: int | None = None) -> None:
    """Limit numpy's BLAS pool; size torch's pool if this process uses torch (never imports it)."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=blas_threads, user_api="blas")
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(torch_threads or max(1, os.cpu_count() or 1))
