"""Every knob of every ovsg process, in one place.

Each field is read from the environment as ``OVSG_<NAME>`` and, where a command exposes it, from the
flag ``--<name>`` (underscores as dashes); the flag wins. ``add_arguments`` builds those flags with
the field's description and its current value as help, ``from_args`` turns parsed flags back into a
``Settings``. Constructors take plain values: only composition roots (``ovsg.wiring``, the CLI)
read settings.
"""

from __future__ import annotations

import argparse
import types
import typing
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationError
from pydantic_settings import BaseSettings, SettingsConfigDict

from .errors import InvalidInput

DEFAULT_MODEL = "ViT-B-32:laion2b_s34b_b79k"
ENV_PREFIX = "OVSG_"


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix=ENV_PREFIX, extra="ignore")

    # --- where the parts are ----------------------------------------------------------------------
    redis_url: str = Field("redis://127.0.0.1:6379/0", description="Store and job bus (deployments).")
    data_dir: Path = Field(Path("./data"), description="Blob volume: uploads, scratch, embedded store.")
    encoder_addr: str = Field(
        "127.0.0.1:50051",
        description="gRPC target of the encoder: host:port, dns:///encoder:50051 or ipv4:h1:p1,h2:p2 "
        "(round robin over every address).",
    )
    selection_addr: str = Field(
        "127.0.0.1:50052",
        description="gRPC target of the selection replicas: host:port, dns:///selection:50052 or "
        "ipv4:h1:p1,h2:p2 (each scene goes to the replica it hashes to).",
    )

    # --- serving ------------------------------------------------------------------------------------
    host: str = Field("127.0.0.1", description="Address the servers bind (0.0.0.0 in containers).")
    http_port: int = Field(8000, ge=0, le=65535, description="REST port of `ovsg query` and `ovsg serve`.")
    grpc_port: int = Field(50053, ge=0, le=65535, description="gRPC Query port of `ovsg query`.")
    encoder_port: int = Field(50051, ge=0, le=65535, description="gRPC port of `ovsg encoder`.")
    selection_port: int = Field(50052, ge=0, le=65535, description="gRPC port of `ovsg selection`.")
    health_port: int = Field(
        9100, ge=0, le=65535, description="/healthz and /metrics port of `ovsg ingestion` (0: off)."
    )
    metrics_port: int | None = Field(
        None, ge=0, le=65535, description="Prometheus /metrics port of `ovsg encoder` (unset: off)."
    )
    api_keys: str = Field(
        "",
        description="API keys REST and gRPC Query accept, comma-separated entries tenant:key (a bare "
        "key belongs to the tenant 'default'); empty (and no api_keys_file): no auth.",
    )
    api_keys_file: Path | None = Field(
        None, description="More API key entries, one per line (a mounted Secret); '#' starts a comment."
    )
    internal_token: str | None = Field(
        None,
        description="Service token the internal gRPC services (encoder, selection) require and their "
        "clients send (unset: they answer anyone who reaches them, with a warning at start).",
    )
    public_metrics: bool = Field(True, description="Serve /metrics on the REST port (off: 404).")
    public_docs: bool = Field(True, description="Serve /docs, /redoc and /openapi.json (off: 404).")
    max_upload_mb: int = Field(2048, ge=1, description="Uploads larger than this are refused with 413.")
    max_unpack_ratio: int = Field(
        4, ge=1, description="An archive may unpack to at most this multiple of max_upload_mb (bombs)."
    )
    grpc_timeout_s: float = Field(60.0, gt=0, description="Deadline of every inter-service gRPC call.")
    grpc_max_connection_age_s: float | None = Field(
        20.0,
        gt=0,
        description="gRPC servers close each client connection after this long (+-10%), so clients "
        "re-resolve DNS and send to replicas added since (unset: never).",
    )
    grpc_max_connection_age_grace_s: float = Field(
        60.0, gt=0, description="Calls in flight on a connection being closed get this long to finish."
    )
    drain_grace_s: float = Field(
        30.0,
        ge=0,
        description="On SIGTERM: a gRPC server stops taking calls and lets those in flight run this long; "
        "an ingestion worker hands its scene back and exits within this long.",
    )
    scene_cache_size: int = Field(16, ge=1, description="Ready scenes a query process keeps decoded.")
    workers: int | None = Field(
        None, ge=1, description="Processes of `ovsg query`, each serving REST and gRPC (unset: one per CPU)."
    )
    access_log: bool = Field(
        False, description="Log a line per HTTP request (costs ~7 % of a cheap query's time)."
    )
    log_level: str = Field("INFO", description="Python log level of the service processes.")

    # --- encoder ------------------------------------------------------------------------------------
    model: str = Field(
        DEFAULT_MODEL,
        description="ARCH:TAG (offline, from the HF cache), ARCH:/path/to/checkpoint, random:ARCH or "
        "probe-color.",
    )
    device: str = Field("auto", description="Torch device of the encoder: auto, cpu, cuda, cuda:N.")
    precision: Literal["auto", "fp32", "bf16", "fp16"] = Field(
        "auto", description="auto: fp32 on CPU, bf16 (or fp16) on CUDA; bf16 pays off on CPUs with AMX."
    )
    torch_threads: int | None = Field(
        None, ge=1, description="torch intra-op threads of the encoder (unset: every usable CPU)."
    )
    encoder_max_batch: int = Field(64, ge=1, description="Rows per encoder forward pass.")
    # GPU speed-ups of the image tower (docs/encoder.md, "GPU options"); all off by default, and none
    # pays on a CPU.
    encoder_compile: Literal["off", "default", "reduce-overhead", "max-autotune"] = Field(
        "off",
        description="torch.compile the image tower in this mode (reduce-overhead adds CUDA graphs); "
        "batches are padded to encoder_batch_buckets, so it compiles once per bucket.",
    )
    encoder_batch_buckets: str = Field(
        "",
        description="Comma-separated batch sizes the image tower's batches are padded to, e.g. 8,16,32,64 "
        "(empty: none; a compiled tower then uses 8,16,32,64).",
    )
    encoder_channels_last: bool = Field(
        False, description="Run the image tower's patch convolution in channels-last memory format."
    )
    encoder_sdpa_backend: Literal["auto", "flash", "efficient", "cudnn", "math"] = Field(
        "auto", description="Scaled-dot-product attention kernel of the image tower (auto: torch's pick)."
    )
    encoder_max_wait_ms: float = Field(5.0, ge=0, description="How long a batch waits to fill up.")
    encoder_max_queue: int = Field(4096, ge=1, description="Rows waiting before callers are refused.")
    text_cache_size: int = Field(
        4096, ge=0, description="Text embeddings kept in each encoder and each query process."
    )
    text_cache_shared: bool = Field(
        False, description="Share text embeddings across encoder replicas through redis_url."
    )

    # --- ingestion ----------------------------------------------------------------------------------
    consumer: str | None = Field(None, description="Consumer name in the job group (unset: host-pid).")
    encode_batch: int = Field(32, ge=1, description="Crops per encoder request.")
    encode_in_flight: int = Field(
        4, ge=1, description="Encoder requests in flight per scene (spread over the replicas)."
    )
    job_heartbeat_s: float = Field(10.0, gt=0, description="How often a worker says a job is alive.")
    job_reclaim_s: float = Field(
        60.0,
        gt=0,
        description="A job whose worker has not said it is alive for this long (it died) is taken over "
        "by another worker; keep it several job_heartbeat_s.",
    )
    job_max_attempts: int = Field(
        3,
        ge=1,
        description="A scene fails after this many attempts (transient failures, workers that died on it).",
    )

    # --- live scenes (docs/live.md) -------------------------------------------------------------------
    live_update_s: float = Field(
        0.5, gt=0, description="A live scene's map is republished at most this often while frames come."
    )
    live_idle_s: float = Field(
        300.0, gt=0, description="A live scene that receives no frame for this long ends (live_idle_action)."
    )
    live_idle_action: Literal["finish", "fail"] = Field(
        "finish",
        description="What the idle timeout does: finish the scene (fail if it has no frame) or fail it.",
    )
    live_view_frames: int = Field(
        4, ge=1, description="Newest frames whose views one live map update encodes (bounds its work)."
    )
    live_sessions: int = Field(
        1, ge=1, description="Live scenes one ingestion process (or `ovsg serve`) maps at the same time."
    )
    live_max_request_mb: int = Field(64, ge=1, description="Largest POST .../frames body.")

    # --- selection ----------------------------------------------------------------------------------
    prompt_template: str = Field(
        "{}", description="Text sent to the encoder for a label, e.g. 'a photo of a {}'."
    )
    selection_idle_s: float = Field(
        3600.0, gt=0, description="A scene with no selection call for this long was abandoned."
    )

    # --- clients (ovsg upload, ask, eval) -------------------------------------------------------------
    server: str = Field("http://127.0.0.1:8000", description="Base URL of the ovsg REST API.")
    api_key: str | None = Field(None, description="X-API-Key the client sends.")

    @property
    def max_unpacked_bytes(self) -> int:
        """What an uploaded archive may unpack to."""
        return self.max_upload_mb * self.max_unpack_ratio << 20


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The environment's settings (flags not applied); for composition roots only."""
    return Settings()


# --- flags ------------------------------------------------------------------------------------------
def flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def env_name(name: str) -> str:
    return ENV_PREFIX + name.upper()


def _value_type(annotation: Any) -> Any:
    """The argparse ``type`` for a field: int / float / str / Path (Optional unwrapped)."""
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        (annotation,) = [a for a in typing.get_args(annotation) if a is not type(None)]
    if typing.get_origin(annotation) is Literal:
        return str
    return annotation if annotation in (int, float, Path) else str


_METAVARS = {int: "N", float: "X", Path: "PATH"}


def add_arguments(
    parser: argparse.ArgumentParser, names: list[str], aliases: dict[str, str] | None = None
) -> None:
    """A ``--name`` flag for each settings field in ``names``; ``aliases`` maps a field to a second
    spelling (e.g. ``encoder_port`` -> ``--port``). Help shows the env name and the current value."""
    current = get_settings()
    group = parser.add_argument_group("settings (flag or environment variable)")
    for name in names:
        field = Settings.model_fields[name]
        spellings = [flag(name)] + ([aliases[name]] if aliases and name in aliases else [])
        value = getattr(current, name)
        help_text = f"{field.description} (env {env_name(name)}; now: {'unset' if value is None else value})"
        help_text = help_text.replace("%", "%%")  # argparse formats help with %
        if field.annotation is bool:
            group.add_argument(
                *spellings,
                dest=name,
                action=argparse.BooleanOptionalAction,
                default=argparse.SUPPRESS,
                help=help_text,
            )
            continue
        choices = (
            typing.get_args(field.annotation) if typing.get_origin(field.annotation) is Literal else None
        )
        group.add_argument(
            *spellings,
            dest=name,
            type=_value_type(field.annotation),
            choices=choices,
            default=argparse.SUPPRESS,
            help=help_text,
            metavar=None if choices else _METAVARS.get(_value_type(field.annotation), "VALUE"),
        )


def from_args(args: argparse.Namespace, **overrides: Any) -> Settings:
    """The environment's settings with every settings flag given in ``args`` (and ``overrides``)."""
    given = {name: value for name, value in vars(args).items() if name in Settings.model_fields}
    try:
        # Keyword arguments take precedence over the environment and are validated like it.
        return Settings(**{**given, **overrides})
    except ValidationError as e:
        problems = "; ".join(
            f"{flag(str(err['loc'][0]))} / {env_name(str(err['loc'][0]))}: {err['msg']}" for err in e.errors()
        )
        raise InvalidInput(f"invalid setting: {problems}") from e
