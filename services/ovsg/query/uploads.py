"""Turning a received upload into a queued scene: form fields checked, record written, job queued."""

from __future__ import annotations

import json
import re
from pathlib import Path

from pydantic import ValidationError

from ..common.errors import InvalidInput
from ..common.jobs import JobQueue
from ..common.prompts import resolve_prompts
from ..common.schemas import IngestJob, SceneParams, SceneRecord
from ..common.store import Store
from .http_errors import describe_validation_errors
from .intake import UploadForm

_FORMAT = re.compile(r"^[a-z0-9][a-z0-9_-]{0,31}$")
_ARCHIVE_SUFFIXES = (".tar.gz", ".tgz", ".tar", ".zip")


def parse_params(text: str | None) -> SceneParams:
    """The ``params`` form field; a 400 names the JSON problem or the offending field."""
    if text is None or not text.strip():
        return SceneParams()
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise InvalidInput(f"params is not valid JSON: {e}") from e
    if not isinstance(data, dict):
        raise InvalidInput("params must be a JSON object")
    try:
        return SceneParams.model_validate(data)
    except ValidationError as e:
        raise InvalidInput(f"invalid params: {describe_validation_errors(e.errors(), 'params')}") from e


def parse_format(text: str | None) -> str | None:
    if text is None or not text.strip():
        return None
    fmt = text.strip().lower()
    if not _FORMAT.match(fmt):
        raise InvalidInput(f"invalid format {text!r}: a short name such as 'replica' or '7scenes'")
    return fmt


def default_name(filename: str) -> str:
    """The archive's file name without directories and archive suffix."""
    name = Path(filename.replace("\\", "/")).name
    for suffix in _ARCHIVE_SUFFIXES:
        if name.lower().endswith(suffix):
            return name[: -len(suffix)]
    return name


def check_prompt_lists_exist(store: Store, params: SceneParams, tenant: str) -> None:
    """Refuse at upload, not minutes later at encoding, a scene that names an unknown '@list' (of
    the uploader's tenant: selection resolves the names against the scene's tenant's lists)."""
    for field in ("entropy_prompts", "label_prompts"):
        value = getattr(params, field)
        if value:
            try:
                resolve_prompts(value, store.prompt_lookup(tenant))
            except InvalidInput as e:
                raise InvalidInput(f"params.{field}: {e.message}") from e


def register_upload(
    store: Store, jobs: JobQueue, scene_id: str, path: Path, form: UploadForm, tenant: str
) -> SceneRecord:
    """Record the scene as queued (``tenant``'s) and put its job on the bus; nothing is left behind
    on failure."""
    try:
        record = SceneRecord(
            id=scene_id,
            tenant=tenant,
            name=(form.fields.get("name") or "").strip() or default_name(form.filename),
            format=parse_format(form.fields.get("format")),
            params=parse_params(form.fields.get("params")),
            stats={"upload_bytes": form.size},
        )
        check_prompt_lists_exist(store, record.params, tenant)
        store.put_scene(record)
        try:
            jobs.submit(IngestJob(scene_id=scene_id, upload_path=str(path)))
        except BaseException:
            store.delete_scene(scene_id)
            raise
    except BaseException:
        path.unlink(missing_ok=True)
        raise
    return record
