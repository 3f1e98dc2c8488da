"""Process-wide set-up per role: logging and thread pools, decided here and nowhere else.

On a small box numpy's BLAS, torch's intra-op pool, numba and the servers' own threads all default
to "one per core" and oversubscribe each other (measured on the 2-core development machine: a
FastAPI endpoint doing one 1000x512 product served 4,454 req/s with single-threaded BLAS, 31 req/s
with the defaults). So request-serving roles parallelise across requests with one BLAS thread, and
the compute roles get the cores for the one library that needs them:

| role       | BLAS | torch intra-op                  | numba (segmentation) |
|------------|------|---------------------------------|----------------------|
| query      | 1    | not imported                    | not used             |
| selection  | 1    | not imported                    | not used             |
| encoder    | 1    | settings.torch_threads or cores | not used             |
| ingestion  | 1    | 1 (crops: many small kernels)   | every core           |
| serve      | 1    | settings.torch_threads or cores | every core           |
| tool       | 1    | settings.torch_threads or cores | every core           |

Ingestion cuts crops with torch: a second intra-op thread slowed that down (2,614 crops/s on one
thread vs 501 on two while another process used a core). ``ovsg serve`` runs the encoder in the same
process, and the encoder's forward passes are what need the cores, so torch gets them there.
"""

from __future__ import annotations

import enum
import logging
import os
import sys

from .common.settings import Settings

log = logging.getLogger(__name__)


class Role(str, enum.Enum):
    query = "query"
    selection = "selection"
    encoder = "encoder"
    ingestion = "ingestion"
    serve = "serve"
    tool = "tool"  # ovsg study, segment, eval: one job in the foreground


_USES_TORCH = {Role.encoder, Role.ingestion, Role.serve, Role.tool}


def usable_cpus() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def setup_logging(level: str = "INFO") -> None:
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )


def torch_threads_for(role: Role, settings: Settings) -> int:
    if role is Role.ingestion:
        return 1
    return settings.torch_threads or usable_cpus()


def configure(role: Role, settings: Settings) -> None:
    """Logging and thread pools for a process of ``role``; call once, first thing in an entry point."""
    from threadpoolctl import threadpool_limits

    setup_logging(settings.log_level)
    threadpool_limits(limits=1, user_api="blas")
    if role in _USES_TORCH:
        try:
            import torch
        except ImportError:  # a role's slim install without torch (probe-color encoder)
            return
        torch.set_num_threads(torch_threads_for(role, settings))
        try:
            torch.set_num_interop_threads(1)  # parallelism across requests comes from batching
        except RuntimeError:  # only allowed before the first parallel op
            pass
    log.debug("runtime configured for %s", role.value)
