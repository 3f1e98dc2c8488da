"""Prometheus metrics of the encoder (one set per process; ``kind`` is ``image`` or ``text``)."""

from __future__ import annotations

import sys

from prometheus_client import Counter, Gauge, Histogram

BATCH_SIZE = Histogram(
    "ovsg_encoder_batch_size",
    "Rows (crops or texts) per forward pass.",
    ["kind"],
    buckets=(1, 2, 4, 8, 16, 32, 64, 128, 256),
)
QUEUE_DEPTH = Gauge("ovsg_encoder_queue_depth", "Rows waiting for a batch.", ["kind"])
LATENCY = Histogram(
    "ovsg_encoder_request_latency_seconds",
    "From a request entering the queue to its result.",
    ["kind"],
    buckets=(0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30),
)
ENCODED = Counter("ovsg_encoder_encoded_total", "Rows encoded by the model (rate() gives crops/s).", ["kind"])
REJECTED = Counter("ovsg_encoder_rejected_total", "Requests refused because the queue was full.", ["kind"])
TEXT_CACHE = Counter("ovsg_encoder_text_cache_total", "Text embedding cache lookups.", ["result"])
DEVICE_MEMORY = Gauge(
    "ovsg_encoder_device_memory_bytes", "Memory allocated by torch on the device.", ["device"]
)


def watch_device_memory(device: str) -> None:
    """Report torch's allocated memory for a CUDA device (process RSS covers the CPU case)."""
    if not device.startswith("cuda") or "torch" not in sys.modules:
        return
    import torch

    DEVICE_MEMORY.labels(device).set_function(lambda: float(torch.cuda.memory_allocated(device)))
