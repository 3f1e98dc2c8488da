"""/v1/scenes: upload intake, status, listing, deletion, objects and exports."""

from __future__ import annotations

import uuid
from typing import Annotated

from fastapi import APIRouter, Path, Query, Request, Response
from starlette.concurrency import run_in_threadpool

from ...common import artifacts
from ...common.errors import NotFound
from ...common.schemas import ObjectNode, SceneRecord
from ...common.uploads import upload_path
from ..deps import CallerDep, Context
from ..intake import FILE_FIELD, receive_upload
from ..metrics import UPLOAD_BYTES
from ..models import UploadAccepted
from ..scene_cache import require_ready
from ..scope import require_scene
from ..uploads import register_upload

router = APIRouter(prefix="/v1/scenes", tags=["scenes"])

PLY_MEDIA_TYPE = "application/x-ply"

# The upload body is parsed by ovsg.query.intake, not by FastAPI, so its schema is declared here.
_UPLOAD_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": [FILE_FIELD],
                    "properties": {
                        FILE_FIELD: {
                            "type": "string",
                            "format": "binary",
                            "description": ".zip, .tar or .tar.gz",
                        },
                        "name": {"type": "string"},
                        "format": {"type": "string", "description": "Input layout; auto-detected if absent."},
                        "params": {"type": "string", "description": "SceneParams as JSON."},
                    },
                }
            }
        },
    }
}

ObjectId = Annotated[int, Path(ge=0, description="Object id as listed by /objects")]


@router.post("", status_code=202, response_model=UploadAccepted, openapi_extra=_UPLOAD_BODY)
async def upload_scene(
    request: Request, response: Response, ctx: Context, caller: CallerDep
) -> UploadAccepted:
    """Stream an archive of a dataset folder to the uploads volume and queue its ingestion."""
    scene_id = uuid.uuid4().hex
    path = upload_path(ctx.settings.data_dir, scene_id).absolute()  # the worker may have another cwd
    form = await receive_upload(request, path, ctx.settings.max_upload_mb * 2**20)
    record = await run_in_threadpool(
        register_upload, ctx.store, ctx.jobs, scene_id, path, form, caller.tenant
    )
    UPLOAD_BYTES.inc(form.size)
    response.headers["Location"] = f"/v1/scenes/{scene_id}"
    return UploadAccepted(id=record.id, status=record.status)


@router.get("", response_model=list[SceneRecord])
def list_scenes(ctx: Context, caller: CallerDep) -> list[SceneRecord]:
    """The caller's tenant's scenes, oldest first."""
    return [r for r in ctx.store.list_scenes() if r.tenant == caller.tenant]


@router.get("/{scene_id}", response_model=SceneRecord)
def get_scene(scene_id: str, ctx: Context, caller: CallerDep) -> SceneRecord:
    """Status, stage and progress (0..1) while ingesting; stats when ready; error when failed."""
    return require_scene(ctx.store, caller, scene_id)


@router.delete("/{scene_id}", status_code=204)
def delete_scene(scene_id: str, ctx: Context, caller: CallerDep) -> Response:
    """Remove the scene's record, artifacts and upload."""
    require_scene(ctx.store, caller, scene_id)  # another tenant's scene: 404, nothing removed
    existed = ctx.store.delete_scene(scene_id)
    upload = upload_path(ctx.settings.data_dir, scene_id)
    upload_existed = upload.exists()
    upload.unlink(missing_ok=True)
    ctx.searcher.forget(scene_id)  # this process at once; others through the store's change feed
    if not (existed or upload_existed):
        raise NotFound(f"scene {scene_id!r} does not exist")
    return Response(status_code=204)


@router.get("/{scene_id}/objects", response_model=list[ObjectNode])
def list_objects(scene_id: str, ctx: Context, caller: CallerDep) -> list[ObjectNode]:
    """The object nodes of a ready scene (409 while it is not ready)."""
    return ctx.searcher.cache.get(scene_id, caller.tenant).objects


@router.get(
    "/{scene_id}/objects/{object_id}/thumbnail.jpg",
    response_class=Response,
    responses={200: {"content": {"image/jpeg": {}}}},
)
def get_thumbnail(scene_id: str, object_id: ObjectId, ctx: Context, caller: CallerDep) -> Response:
    """The crop of the object's selected (minimum-entropy) view."""
    require_ready(ctx.store, scene_id, caller.tenant)
    data = ctx.store.get_artifact(scene_id, artifacts.thumbnail(object_id))
    if data is None:
        raise NotFound(f"scene {scene_id!r} has no thumbnail for object {object_id}")
    return Response(data, media_type="image/jpeg")


@router.get(
    "/{scene_id}/pointcloud.ply",
    response_class=Response,
    responses={200: {"content": {PLY_MEDIA_TYPE: {}}}},
)
def get_pointcloud(
    scene_id: str,
    ctx: Context,
    caller: CallerDep,
    max_points: Annotated[
        int | None, Query(ge=1000, description="Keep every k-th point so that at most this many remain.")
    ] = None,
) -> Response:
    """Binary PLY with x y z red green blue segment (the object id, -1 for unassigned points)."""
    require_ready(ctx.store, scene_id, caller.tenant)
    data = ctx.store.get_artifact(scene_id, artifacts.POINTCLOUD)
    if data is None:
        raise NotFound(f"scene {scene_id!r} has no point cloud")
    if max_points is not None:
        data = artifacts.decimate_ply(data, max_points)
    headers = {"Content-Disposition": f'attachment; filename="{scene_id}.ply"'}
    return Response(data, media_type=PLY_MEDIA_TYPE, headers=headers)
