"""Model registry: a model name -> a loaded encoder backend.

Names: ``ARCH:TAG`` (open_clip pretrained tag, read offline from the Hugging Face cache),
``ARCH:/path/to/checkpoint`` (open_clip state dict file), ``random:ARCH`` (real architecture, random
weights from a fixed seed: every replica computes the same embeddings) and ``probe-color``.
torch and open_clip are imported only for CLIP names, so ``probe-color`` runs without them.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np

from ..common.errors import ModelUnavailable
from ..common.interfaces import ModelInfo

PROBE_MODEL = "probe-color"
RANDOM_PREFIX = "random:"
# Seed of random:ARCH weights. Fixed so that replicas (and tests) agree on every embedding.
RANDOM_WEIGHTS_SEED = 0
_CHECKPOINT_SUFFIXES = (".pt", ".pth", ".bin", ".safetensors", ".ckpt", ".npz")
_HOW_TO_FIX = (
    "This service never downloads weights at run time. Either pre-download them into the cache "
    "(`HF_HOME=/path/to/cache python -m ovsg.encoder --fetch-weights --model {name}` at image build "
    "time) and set HF_HOME (or HF_HUB_CACHE) to that cache / mount it as a volume; or set "
    "OVSG_MODEL=ARCH:/path/to/checkpoint.pt; or, for tests and benchmarks, OVSG_MODEL=random:ARCH "
    "or OVSG_MODEL=probe-color."
)


class EncoderModel(Protocol):
    """What a backend offers the service: unbatched, synchronous encoding."""

    def info(self) -> ModelInfo: ...

    def encode_images(self, crops: np.ndarray) -> np.ndarray: ...

    def encode_texts(self, texts: Sequence[str]) -> np.ndarray: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class ModelSpec:
    kind: Literal["probe", "random", "tag", "checkpoint"]
    arch: str = ""
    source: str = ""  # pretrained tag or checkpoint path


COMPILE_MODES = ("off", "default", "reduce-overhead", "max-autotune")
SDPA_BACKENDS = ("auto", "flash", "efficient", "cudnn", "math")
COMPILE_BUCKETS = (8, 16, 32, 64)


@dataclass(frozen=True)
class ClipOptions:
    """GPU options of a CLIP image tower (``clip_model.ClipModel``); see docs/encoder.md."""

    compile: str = "off"  # a torch.compile mode, or "off"
    # Batches are padded to the smallest of these sizes (ascending) that holds them: fixed shapes for
    # a compiled tower. Empty: no padding, except that a compiled tower uses COMPILE_BUCKETS.
    batch_buckets: tuple[int, ...] = ()
    channels_last: bool = False
    sdpa_backend: str = "auto"

    def __post_init__(self) -> None:
        if self.compile not in COMPILE_MODES:
            raise ModelUnavailable(
                f"unknown compile mode {self.compile!r}; use one of {', '.join(COMPILE_MODES)}"
            )
        if self.sdpa_backend not in SDPA_BACKENDS:
            raise ModelUnavailable(
                f"unknown attention backend {self.sdpa_backend!r}; use one of {', '.join(SDPA_BACKENDS)}"
            )
        if any(b < 1 for b in self.batch_buckets) or list(self.batch_buckets) != sorted(
            set(self.batch_buckets)
        ):
            raise ModelUnavailable(f"batch buckets must be ascending counts >= 1, got {self.batch_buckets}")

    @property
    def buckets(self) -> tuple[int, ...]:
        """The batch sizes encode_images pads to (empty: none)."""
        return self.batch_buckets or (COMPILE_BUCKETS if self.compile != "off" else ())


def parse_buckets(text: str) -> tuple[int, ...]:
    """ "8,16,32" -> (8, 16, 32), sorted and without repeats."""
    try:
        return tuple(sorted({int(b) for b in text.split(",") if b.strip()}))
    except ValueError as e:
        raise ModelUnavailable(f"batch buckets must be comma-separated counts, got {text!r}") from e


def parse_model_name(name: str) -> ModelSpec:
    if name == PROBE_MODEL:
        return ModelSpec("probe")
    if name.startswith(RANDOM_PREFIX):
        return ModelSpec("random", name[len(RANDOM_PREFIX) :])
    arch, sep, source = name.partition(":")
    if not sep or not arch or not source:
        raise ModelUnavailable(
            f"model name {name!r} is not one of ARCH:TAG, ARCH:/path/to/checkpoint, random:ARCH, "
            f"{PROBE_MODEL} (e.g. ViT-B-32:laion2b_s34b_b79k)"
        )
    looks_like_path = (
        os.sep in source or source.startswith(("~", ".")) or source.endswith(_CHECKPOINT_SUFFIXES)
    )
    return ModelSpec("checkpoint" if looks_like_path else "tag", arch, source)


def hf_cache_dir() -> str:
    """The hub cache huggingface_hub would use, read from the environment now (not at its import)."""
    if os.environ.get("HF_HUB_CACHE"):
        return os.path.expanduser(os.environ["HF_HUB_CACHE"])
    cache_home = os.environ.get("XDG_CACHE_HOME", os.path.join("~", ".cache"))
    hf_home = os.environ.get("HF_HOME", os.path.join(cache_home, "huggingface"))
    return os.path.join(os.path.expanduser(hf_home), "hub")


def _pretrained_cfg(name: str, arch: str, tag: str) -> dict[str, Any]:
    import open_clip

    cfg = open_clip.get_pretrained_cfg(arch, tag)
    if not cfg:
        tags = open_clip.list_pretrained_tags_by_model(arch)
        raise ModelUnavailable(f"{name}: unknown pretrained tag {tag!r} for {arch}; known tags: {tags}")
    if not cfg.get("hf_hub"):
        raise ModelUnavailable(
            f"{name}: tag {tag!r} has no Hugging Face Hub location. " + _HOW_TO_FIX.format(name=name)
        )
    return cfg


def _weight_candidates(hf_hub: str) -> tuple[str, list[str]]:
    # open_clip's layout: "org/repo/" (default file names) or "org/repo/filename"; safetensors first.
    repo_id, filename = os.path.split(hf_hub)
    if not filename:
        return repo_id, ["open_clip_model.safetensors", "open_clip_pytorch_model.bin"]
    stem, ext = os.path.splitext(filename)
    return repo_id, ([f"{stem}.safetensors"] if ext in (".bin", ".pth") else []) + [filename]


def cached_weights(name: str, arch: str, tag: str) -> tuple[str, dict[str, Any]]:
    """Path of the tag's weights in the local HF cache (no network), and the tag's config."""
    from huggingface_hub import hf_hub_download
    from huggingface_hub.errors import LocalEntryNotFoundError

    cfg = _pretrained_cfg(name, arch, tag)
    repo_id, filenames = _weight_candidates(cfg["hf_hub"])
    cache_dir = hf_cache_dir()
    for filename in filenames:
        try:
            return hf_hub_download(repo_id, filename, cache_dir=cache_dir, local_files_only=True), cfg
        except LocalEntryNotFoundError:
            continue
    raise ModelUnavailable(
        f"weights for {name} ({repo_id}: {' or '.join(filenames)}) are not in the Hugging Face cache "
        f"at {cache_dir}. " + _HOW_TO_FIX.format(name=name)
    )


def fetch_weights(name: str) -> str:
    """Download a tag's weights into the HF cache (image build time, ``make demo``; needs the Hub or
    the mirror named by HF_ENDPOINT). A file name the Hub does not have makes it try the next one;
    any other failure (no network) ends the attempt at once with the reason."""
    from huggingface_hub import hf_hub_download
    from huggingface_hub.errors import RemoteEntryNotFoundError

    spec = parse_model_name(name)
    if spec.kind != "tag":
        raise ModelUnavailable(f"{name}: only ARCH:TAG names have weights to fetch")
    repo_id, filenames = _weight_candidates(_pretrained_cfg(name, spec.arch, spec.source)["hf_hub"])
    missing = []
    for filename in filenames:
        try:
            return hf_hub_download(repo_id, filename, cache_dir=hf_cache_dir())
        except RemoteEntryNotFoundError:
            missing.append(filename)
        except Exception as e:  # network, permissions, disk: the next file name would fail alike
            raise ModelUnavailable(f"could not download {name} ({repo_id}/{filename}): {e}") from e
    raise ModelUnavailable(f"could not download {name}: {repo_id} has none of {', '.join(missing)}")


def _build_clip(
    name: str, spec: ModelSpec, device: str, precision: str, options: ClipOptions | None
) -> EncoderModel:
    import open_clip
    import torch

    from .clip_model import ClipModel, resolve_device, resolve_precision

    config = open_clip.get_model_config(spec.arch)
    if config is None:
        raise ModelUnavailable(
            f"{name}: unknown open_clip architecture {spec.arch!r}; see open_clip.list_models()"
        )
    kwargs: dict[str, Any] = {"pretrained_text": False}  # never fetch tower weights from the Hub
    if spec.kind == "tag":
        path, cfg = cached_weights(name, spec.arch, spec.source)
        kwargs.update(
            pretrained=path,
            force_quick_gelu=bool(cfg.get("quick_gelu", False)),
            force_preprocess_cfg={k: cfg[k] for k in ("mean", "std") if k in cfg},
        )
    elif spec.kind == "checkpoint":
        path = os.path.expanduser(spec.source)
        if not os.path.isfile(path):
            raise ModelUnavailable(f"{name}: checkpoint file {path} does not exist")
        kwargs["pretrained"] = path
    torch_device = resolve_device(device)
    resolved_precision = resolve_precision(precision, torch_device)
    try:
        # Built on the CPU in fp32 first: random init is then identical on every machine.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(RANDOM_WEIGHTS_SEED)
            model = open_clip.create_model(spec.arch, device="cpu", **kwargs)
        tokenizer = open_clip.get_tokenizer(spec.arch)
    except (RuntimeError, OSError, ValueError, KeyError) as e:
        raise ModelUnavailable(f"{name}: could not load the model: {e}") from e
    return ClipModel(
        name, model, tokenizer, int(config["embed_dim"]), torch_device, resolved_precision, options
    )


def load_model(
    name: str, device: str = "auto", precision: str = "auto", options: ClipOptions | None = None
) -> EncoderModel:
    """Load ``name``; raises ModelUnavailable with what to set when it cannot.

    torch's thread pool is the process's (``ovsg.runtime``).
    """
    spec = parse_model_name(name)
    if spec.kind == "probe":
        from .probe import ProbeColorModel

        return ProbeColorModel()
    return _build_clip(name, spec, device, precision, options)
