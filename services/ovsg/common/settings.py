"""Process-wide configuration, read once from ``OVSG_*`` environment variables."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

DEFAULT_MODEL = "ViT-B-32:laion2b_s34b_b79k"


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="OVSG_", extra="ignore")

    redis_url: str = Field("redis://127.0.0.1:6379/0", description="Store and job bus in deployments.")
    data_dir: Path = Field(Path("./data"), description="Blob volume: uploads and scratch space.")
    encoder_addr: str = Field(
        "127.0.0.1:50051",
        description="gRPC target of the encoder: dns:///encoder:50051 or ipv4:h1:p1,h2:p2 (round robin).",
    )
    selection_addr: str = Field("127.0.0.1:50052", description="gRPC target of the selection service.")
    model: str = Field(DEFAULT_MODEL, description="Encoder model name (see `ovsg encoder --help`).")
    device: str = Field("auto", description="Torch device for the encoder: auto, cpu, cuda, cuda:N.")
    api_keys: str = Field("", description="Comma-separated API keys; empty disables authentication.")
    max_upload_mb: int = Field(2048, description="Uploads larger than this are refused with 413.")
    # An archive may unpack to at most this multiple of max_upload_mb (zip bombs).
    max_unpack_ratio: int = Field(4)
    grpc_timeout_s: float = Field(60.0, description="Deadline of every inter-service gRPC call.")
    log_level: str = Field("INFO")

    @property
    def max_unpacked_bytes(self) -> int:
        """What an uploaded archive may unpack to."""
        return self.max_upload_mb * self.max_unpack_ratio << 20

    @property
    def api_key_set(self) -> frozenset[str]:
        return frozenset(k.strip() for k in self.api_keys.split(",") if k.strip())


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    return Settings()
