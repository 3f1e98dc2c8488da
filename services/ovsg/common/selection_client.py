"""``SelectionClient``: SelectionAPI over gRPC, and the conversions between the interface dataclasses
and ``ovsg.v1.selection`` messages (used by the client here and by the selection server)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import grpc
import numpy as np

from ..v1 import selection_pb2, selection_pb2_grpc
from .errors import InvalidInput, from_grpc_error
from .grpc_util import MAX_MESSAGE_BYTES, make_channel, to_matrix
from .interfaces import ObjectGeometry, SelectedView, ViewRef

SERVICE_NAME = selection_pb2.DESCRIPTOR.services_by_name["Selection"].full_name
# gRPC keeps a copy of a request to retry it, 256 KiB by default: an AddViews of 256 ViT-H views is
# 1 MiB, and without room for it the call would not be retried on UNAVAILABLE at all.
_RETRY_BUFFER_OPTIONS = [("grpc.per_rpc_retry_buffer_size", MAX_MESSAGE_BYTES)]


def _floats(values: Sequence[float], n: int, what: str) -> tuple[float, ...]:
    if len(values) != n:
        raise InvalidInput(f"{what} needs {n} numbers, got {len(values)}")
    return tuple(float(v) for v in values)


def view_to_proto(view: ViewRef) -> selection_pb2.ViewRef:
    return selection_pb2.ViewRef(
        object_id=view.object_id, frame=view.frame, bbox=list(view.bbox), visible_pixels=view.visible_pixels
    )


def view_from_proto(msg: selection_pb2.ViewRef) -> ViewRef:
    x0, y0, x1, y1 = _floats(msg.bbox, 4, "bbox")
    return ViewRef(msg.object_id, msg.frame, (x0, y0, x1, y1), msg.visible_pixels)


def geometry_to_proto(obj: ObjectGeometry) -> selection_pb2.ObjectGeometry:
    return selection_pb2.ObjectGeometry(
        object_id=obj.object_id,
        n_points=obj.n_points,
        centroid=list(obj.centroid),
        aabb_min=list(obj.aabb_min),
        aabb_max=list(obj.aabb_max),
    )


def geometry_from_proto(msg: selection_pb2.ObjectGeometry) -> ObjectGeometry:
    def xyz(values: Sequence[float], what: str) -> tuple[float, float, float]:
        x, y, z = _floats(values, 3, what)
        return (x, y, z)

    return ObjectGeometry(
        object_id=msg.object_id,
        n_points=msg.n_points,
        centroid=xyz(msg.centroid, "centroid"),
        aabb_min=xyz(msg.aabb_min, "aabb_min"),
        aabb_max=xyz(msg.aabb_max, "aabb_max"),
    )


def selected_to_proto(sel: SelectedView) -> selection_pb2.SelectedView:
    return selection_pb2.SelectedView(
        object_id=sel.object_id,
        view=None if sel.view is None else view_to_proto(sel.view),
        entropy=sel.entropy,
        label=sel.label,
        label_score=sel.label_score,
        n_views=sel.n_views,
        extra=sel.extra,
    )


def selected_from_proto(msg: selection_pb2.SelectedView) -> SelectedView:
    return SelectedView(
        object_id=msg.object_id,
        view=view_from_proto(msg.view) if msg.HasField("view") else None,
        entropy=msg.entropy if msg.HasField("entropy") else None,
        label=msg.label,
        label_score=msg.label_score,
        n_views=msg.n_views,
        extra=dict(msg.extra),
    )


class SelectionClient:
    """Implements ``SelectionAPI``; errors come back as the OvsgError the server raised.

    The service keeps each scene's state in its process, so ``target`` must be one replica (a
    scene's calls spread over several replicas would find the scene "not begun").
    """

    def __init__(self, target: str, timeout_s: float = 60.0, token: str | None = None) -> None:
        """``token``: the internal service token the server requires (OVSG_INTERNAL_TOKEN)."""
        self.target = target
        self.timeout_s = timeout_s
        self._channel = make_channel(target, token, _RETRY_BUFFER_OPTIONS)
        self._stub = selection_pb2_grpc.SelectionStub(self._channel)

    def _call(self, method: Callable[..., Any], request: Any) -> Any:
        try:
            return method(request, timeout=self.timeout_s)
        except grpc.RpcError as e:
            raise from_grpc_error(e) from e

    def begin_scene(
        self,
        scene_id: str,
        entropy_prompts: Sequence[str],
        label_prompts: Sequence[str],
        strategy: str = "min_entropy",
        resume: bool = False,
    ) -> int:
        request = selection_pb2.BeginSceneRequest(
            scene_id=scene_id,
            entropy_prompts=list(entropy_prompts),
            label_prompts=list(label_prompts),
            strategy=strategy,
            resume=resume,
        )
        return int(self._call(self._stub.BeginScene, request).views)

    def add_views(self, scene_id: str, views: Sequence[ViewRef], features: np.ndarray) -> int:
        request = selection_pb2.AddViewsRequest(
            scene_id=scene_id, views=[view_to_proto(v) for v in views], features=to_matrix(features)
        )
        return int(self._call(self._stub.AddViews, request).accepted)

    def finalize_scene(self, scene_id: str, objects: Sequence[ObjectGeometry]) -> list[SelectedView]:
        request = selection_pb2.FinalizeSceneRequest(
            scene_id=scene_id, objects=[geometry_to_proto(o) for o in objects]
        )
        return [selected_from_proto(s) for s in self._call(self._stub.FinalizeScene, request).selected]

    def drop_scene(self, scene_id: str) -> bool:
        """Forget a scene without writing; False when it was not begun."""
        request = selection_pb2.DropSceneRequest(scene_id=scene_id)
        return bool(self._call(self._stub.DropScene, request).existed)

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> SelectionClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
