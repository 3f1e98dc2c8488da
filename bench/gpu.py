"""The encoder on a GPU: crops/s of ViT-B-32 and ViT-H-14 (random weights), per precision, batch
size and encoder option, the peak VRAM of each, and one synthetic scene end to end.

    python bench/gpu.py [--archs ViT-B-32 ViT-H-14] [--batches 32 64 128 256] [--seconds 2]
                        [--skip-compile] [--skip-scene]

Run it through ``bench/gpu.sh`` (installs what it needs). Every figure is one line
``arch precision options batch crops/s peak_vram_gib``; the target is >= 1,500 crops/s for
ViT-H-14 on one H100 with <= 5 GB of VRAM (docs/encoder.md, "GPU"). crops/s is the service's
path: uint8 crops from host memory in, normalised float32 rows back in host memory
(``ClipModel.encode_images``), after warm-up, over at least ``--seconds``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "services"))
sys.path.insert(0, str(REPO / "clients" / "python"))
sys.path.insert(0, str(REPO / "bench"))

import torch  # noqa: E402

from ovsg.encoder.models import ClipOptions, load_model  # noqa: E402

# (title, options) per batch size; compiled runs pad to the one bucket they are measured at.
EAGER = {
    "eager": lambda batch: ClipOptions(),
    "channels_last+flash": lambda batch: ClipOptions(channels_last=True, sdpa_backend="flash"),
}
COMPILED = {
    "compile(max-autotune)": lambda batch: ClipOptions(compile="max-autotune", batch_buckets=(batch,)),
    "compile(reduce-overhead: CUDA graphs)": lambda batch: ClipOptions(
        compile="reduce-overhead", batch_buckets=(batch,)
    ),
}


def rate(model, batch: int, seconds: float) -> float:
    crops = np.random.default_rng(0).integers(0, 256, (batch, 224, 224, 3), dtype=np.uint8)
    for _ in range(3):  # warm-up (and compilation)
        model.encode_images(crops)
    n, t = 0, time.perf_counter()
    while time.perf_counter() - t < seconds or n < 5:
        model.encode_images(crops)  # returns host numpy: synchronised
        n += 1
    return n * batch / (time.perf_counter() - t)


def sweep(arch: str, precision: str, options: dict, batches: list[int], seconds: float) -> None:
    for title, make in options.items():
        shared = title in EAGER  # eager options do not depend on the batch: one model for all
        model = (
            load_model(f"random:{arch}", device="cuda", precision=precision, options=make(0))
            if shared
            else None
        )
        for batch in batches:
            if not shared:
                torch._dynamo.reset()
                model = load_model(f"random:{arch}", device="cuda", precision=precision, options=make(batch))
            torch.cuda.reset_peak_memory_stats()
            t = time.perf_counter()
            try:
                crops_s = rate(model, batch, seconds)
            except Exception as e:  # one option failing (an unsupported kernel) must not end the run
                print(f"{arch} {precision} {title} batch={batch} failed: {type(e).__name__}: {e}", flush=True)
                continue
            peak = torch.cuda.max_memory_allocated() / 2**30
            print(
                f"{arch} {precision} {title} batch={batch} crops/s={crops_s:.0f} "
                f"peak_vram_gib={peak:.2f} wall_s={time.perf_counter() - t:.0f}",
                flush=True,
            )
            if not shared:
                model.close()
        if shared:
            model.close()


def scene_end_to_end(models: list[str]) -> None:
    """The e2e synthetic room through ``ovsg serve --device cuda`` per model: seconds to ready."""
    from time_to_ready import serve, upload

    from tests.e2e.scene_checks import E2E_PARAMS
    from tests.synthetic import make_archive, make_room_scene, write_replica

    with tempfile.TemporaryDirectory(prefix="ovsg-gpu-") as tmp:
        root = write_replica(make_room_scene(n_frames=24, seed=0), Path(tmp) / "room")
        archive = make_archive(root, Path(tmp) / "room.zip")
        for model in models:
            proc, client = serve(model, Path(tmp))
            try:
                upload(client, archive, E2E_PARAMS, f"synthetic room, {model}, cuda")
            finally:
                proc.stop()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--archs", nargs="+", default=["ViT-B-32", "ViT-H-14"])
    ap.add_argument("--batches", type=int, nargs="+", default=[32, 64, 128, 256])
    ap.add_argument("--compile-batches", type=int, nargs="+", default=[128])
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--skip-compile", action="store_true")
    ap.add_argument("--skip-scene", action="store_true")
    args = ap.parse_args()
    if not torch.cuda.is_available():
        print("no CUDA device: nothing to measure")
        return 1
    props = torch.cuda.get_device_properties(0)
    print(
        f"gpu={torch.cuda.get_device_name(0)} vram_gib={props.total_memory / 2**30:.0f} "
        f"torch={torch.__version__} cuda={torch.version.cuda}",
        flush=True,
    )
    torch.backends.cuda.matmul.allow_tf32 = True
    for arch in args.archs:
        for precision in ("bf16", "fp16"):
            sweep(arch, precision, EAGER, args.batches, args.seconds)
        if not args.skip_compile:
            sweep(arch, "bf16", COMPILED, args.compile_batches, args.seconds)
    if not args.skip_scene:
        scene_end_to_end([f"random:{arch}" for arch in args.archs])
    return 0


if __name__ == "__main__":
    sys.exit(main())
