"""Where an upload waits on the blob volume between the query API and the ingestion worker."""

from __future__ import annotations

from pathlib import Path

from .keys import check_scene_id


def upload_path(data_dir: Path, scene_id: str) -> Path:
    return Path(data_dir) / "uploads" / f"{check_scene_id(scene_id)}.upload"
