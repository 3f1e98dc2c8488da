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

import open_clip  # noqa: E402
import torch  # noqa: E402

from ovsg.encoder.clip_model import ClipModel  # noqa: E402
from ovsg.encoder.models import ClipOptions  # noqa: E402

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


_TOWERS: dict[str, torch.nn.Module] = {}


DEVICE = torch.device("cuda")  # --device cpu: a smoke test of this script without a GPU


def load(arch: str, precision: str, options: ClipOptions) -> ClipModel:
    """``random:ARCH`` as the service builds it, but the random weights made once per arch and on
    the GPU (ViT-H-14's take a minute on a CPU); ClipModel casts them to ``precision``."""
    if arch not in _TOWERS:
        _TOWERS[arch] = open_clip.create_model(arch, device=DEVICE)
    model = _TOWERS[arch]
    model.visual.to(memory_format=torch.contiguous_format)  # undo an earlier run's channels-last
    torch._dynamo.reset()  # an earlier run's compiled graphs
    dim = int(open_clip.get_model_config(arch)["embed_dim"])
    tokenizer = open_clip.get_tokenizer(arch)
    return ClipModel(f"random:{arch}", model, tokenizer, dim, DEVICE, precision, options)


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
        model = load(arch, precision, make(0)) if shared else None
        for batch in batches:
            if not shared:
                model = load(arch, precision, make(batch))
            if DEVICE.type == "cuda":
                torch.cuda.reset_peak_memory_stats()
            t = time.perf_counter()
            try:
                crops_s = rate(model, batch, seconds)
            except Exception as e:  # one option failing (an unsupported kernel) must not end the run
                print(f"{arch} {precision} {title} batch={batch} failed: {type(e).__name__}: {e}", flush=True)
                continue
            peak = torch.cuda.max_memory_allocated() / 2**30 if DEVICE.type == "cuda" else float("nan")
            print(
                f"{arch} {precision} {title} batch={batch} crops/s={crops_s:.0f} "
                f"peak_vram_gib={peak:.2f} wall_s={time.perf_counter() - t:.0f}",
                flush=True,
            )
    if DEVICE.type == "cuda":
        torch.cuda.empty_cache()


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
    ap.add_argument("--precisions", nargs="+", default=["bf16", "fp16"])
    ap.add_argument("--device", default="cuda", help="cpu: a smoke test of the script, no figures")
    args = ap.parse_args()
    global DEVICE
    DEVICE = torch.device(args.device)
    if DEVICE.type == "cpu":
        for arch in args.archs:
            for precision in args.precisions:
                sweep(arch, precision, EAGER, args.batches, args.seconds)
        return 0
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
        for precision in args.precisions:
            sweep(arch, precision, EAGER, args.batches, args.seconds)
        if not args.skip_compile:
            sweep(arch, "bf16", COMPILED, args.compile_batches, args.seconds)
    if not args.skip_scene:
        scene_end_to_end([f"random:{arch}" for arch in args.archs])
    return 0


if __name__ == "__main__":
    sys.exit(main())
