"""Encoder throughput: naive one-crop-at-a-time open_clip vs the batched service over gRPC (issue 4).

Runs with no arguments (random:ViT-B-32 weights, so no download is needed):
  (a) naive: one crop at a time, PIL preprocessing, fp32, open_clip directly;
  (b) service: `python -m ovsg.encoder` in its own process, N concurrent EncoderClient callers,
      dynamic batching, bf16 when the CPU has AMX (else fp32).
Rounds of (a) and (b) alternate and the best round of each counts (as timeit does): on a shared
2-core machine any other process stalls torch's OpenMP threads; the best round is the least disturbed.
Prints crops/s for both; the last line is `speedup=X`. `--text-cache` also times repeated prompts.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ovsg.common.encoder_client import EncoderClient

ARCH = "ViT-B-32"
MODEL = f"random:{ARCH}"


def cpu_has_amx() -> bool:
    cpuinfo = Path("/proc/cpuinfo")
    return cpuinfo.exists() and "amx_bf16" in cpuinfo.read_text()


def random_crops(n: int, size: int = 224, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, size, size, 3), dtype=np.uint8)


def ms_per_crop(run_round: Callable[[], int]) -> float:
    start = time.perf_counter()
    crops = run_round()
    return 1000 * (time.perf_counter() - start) / crops


def naive_round(n: int) -> Callable[[], int]:
    """What a first implementation does: one PIL image and one fp32 forward pass per crop."""
    import open_clip
    import torch
    from PIL import Image

    from ovsg.encoder.models import RANDOM_WEIGHTS_SEED

    torch.set_num_threads(len(os.sched_getaffinity(0)))
    torch.manual_seed(RANDOM_WEIGHTS_SEED)
    model, _, preprocess = open_clip.create_model_and_transforms(ARCH, pretrained=None)
    model.eval()
    crops = random_crops(n)

    def run_round() -> int:
        for crop in crops:
            with torch.no_grad():
                model.encode_image(preprocess(Image.fromarray(crop)).unsqueeze(0), normalize=True)
        return n

    run_round()  # warm-up
    return run_round


def start_server(precision: str, max_batch: int, max_wait_ms: float) -> tuple[subprocess.Popen, int]:
    command = [sys.executable, "-m", "ovsg.encoder", "--model", MODEL, "--host", "127.0.0.1", "--port", "0"]
    command += ["--precision", precision, "--max-batch", str(max_batch), "--max-wait-ms", str(max_wait_ms)]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    assert process.stdout is not None
    line = process.stdout.readline()  # "ovsg-encoder listening port=P ..."
    if not line.startswith("ovsg-encoder listening"):
        raise SystemExit(f"encoder did not start (rc={process.wait()}): {' '.join(command)}")
    return process, int(line.split("port=")[1].split()[0])


def service_round(client: EncoderClient, n: int, clients: int, crops_per_call: int) -> Callable[[], int]:
    """``clients`` threads, each sending calls of ``crops_per_call`` crops, ``n`` crops in all."""
    crops = random_crops(crops_per_call, seed=1)
    calls_per_client = max(1, n // (clients * crops_per_call))

    def caller() -> None:
        for _ in range(calls_per_client):
            client.encode_images(crops)

    def run_round() -> int:
        threads = [threading.Thread(target=caller) for _ in range(clients)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        return calls_per_client * clients * crops_per_call

    client.encode_images(crops)  # warm-up: connection, first forward pass
    return run_round


def bench_text_cache(port: int) -> None:
    prompts = [f"a photo of object number {i}" for i in range(64)]
    with EncoderClient(f"127.0.0.1:{port}", timeout_s=600) as client:
        for label in ("cold", "cached"):
            start = time.perf_counter()
            client.encode_texts(prompts)
            print(f"text {label}: {1000 * (time.perf_counter() - start) / len(prompts):.2f} ms/prompt")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--naive-crops", type=int, default=16, help="crops per naive round")
    parser.add_argument("--crops", type=int, default=256, help="crops per service round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--clients", type=int, default=4, help="concurrent callers")
    parser.add_argument("--crops-per-call", type=int, default=32)
    parser.add_argument("--precision", default="auto", help="auto (bf16 with AMX, else fp32), fp32, bf16")
    parser.add_argument("--max-batch", type=int, default=64)
    parser.add_argument("--max-wait-ms", type=float, default=5.0)
    parser.add_argument("--text-cache", action="store_true", help="also time cold vs cached prompts")
    args = parser.parse_args()
    precision = ("bf16" if cpu_has_amx() else "fp32") if args.precision == "auto" else args.precision

    process, port = start_server(precision, args.max_batch, args.max_wait_ms)
    try:
        with EncoderClient(f"127.0.0.1:{port}", timeout_s=600) as client:
            rounds = {
                "naive fp32, 1 crop per forward": naive_round(args.naive_crops),
                f"service {precision}, {args.clients} clients over gRPC, max_batch {args.max_batch}": (
                    service_round(client, args.crops, args.clients, args.crops_per_call)
                ),
            }
            # Interleaved, so that both see the same share of a busy machine.
            times: dict[str, list[float]] = {label: [] for label in rounds}
            for _ in range(args.rounds):
                for label, run_round in rounds.items():
                    times[label].append(ms_per_crop(run_round))
            for label, ms in times.items():
                print(f"{label}: rounds {', '.join(f'{t:.1f}' for t in ms)} ms/crop", flush=True)
            naive_ms, batched_ms = (min(ms) for ms in times.values())
        if args.text_cache:
            bench_text_cache(port)
    finally:
        process.send_signal(signal.SIGTERM)
        process.wait(timeout=60)
    print(f"naive: {naive_ms:.1f} ms/crop = {1000 / naive_ms:.1f} crops/s")
    print(f"service: {batched_ms:.1f} ms/crop = {1000 / batched_ms:.1f} crops/s")
    print(f"speedup={naive_ms / batched_ms:.2f}")


if __name__ == "__main__":
    main()
