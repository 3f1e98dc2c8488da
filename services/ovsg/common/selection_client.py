"""``SelectionClient``: SelectionAPI over gRPC, and the conversions between the interface dataclasses
and ``ovsg.v1.selection`` messages (used by the client here and by the selection server)."""

from __future__ import annotations

import hashlib
import socket
import threading
from collections.abc import Sequence
from typing import Any

import grpc
import numpy as np

from ..v1 import selection_pb2, selection_pb2_grpc
from .errors import InvalidInput, from_grpc_error
from .grpc_util import MAX_MESSAGE_BYTES, grpc_address, make_channel, to_matrix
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


def replica_addresses(target: str) -> list[str]:
    """The host:port of every selection replica ``target`` names, sorted: ``ipv4:a:p,b:p`` lists
    them; ``[dns:///]host:port`` is resolved now (a headless Service or compose --scale answers
    with every replica)."""
    if target.startswith("ipv4:"):
        return sorted(target[len("ipv4:") :].split(","))
    host, _, port = target.removeprefix("dns:///").rpartition(":")
    try:
        infos = socket.getaddrinfo(host, int(port), type=socket.SOCK_STREAM)
    except (OSError, ValueError):  # unresolvable now: let gRPC try (and report) the name itself
        return [target]
    return sorted({grpc_address(str(info[4][0]), int(port)) for info in infos})


def pick_replica(scene_id: str, addresses: Sequence[str]) -> str:
    """The replica a scene's calls go to: rendezvous hashing, so every client (any worker) picks
    the same one, and a replica joining or leaving moves only the scenes it wins or held."""
    return max(addresses, key=lambda a: hashlib.sha256(f"{scene_id}|{a}".encode()).digest())


class SelectionClient:
    """Implements ``SelectionAPI``; errors come back as the OvsgError the server raised.

    A replica keeps the scenes it serves in its process, so all calls of one scene go to one
    replica (:func:`pick_replica` over :func:`replica_addresses`); several replicas share the
    scenes between them. Calls wait (up to ``timeout_s``) for a replica that is restarting; one
    that restarted answers SceneNotBegun and the pipeline sends the scene's views again.
    """

    def __init__(self, target: str, timeout_s: float = 60.0, token: str | None = None) -> None:
        """``token``: the internal service token the server requires (OVSG_INTERNAL_TOKEN)."""
        self.target = target
        self.timeout_s = timeout_s
        self._token = token
        self._lock = threading.Lock()
        self._channels: dict[str, grpc.Channel] = {}
        self._pinned: dict[str, str] = {}  # scene id -> the replica it was begun on

    def _stub(self, address: str) -> selection_pb2_grpc.SelectionStub:
        with self._lock:
            channel = self._channels.get(address)
            if channel is None:
                channel = self._channels[address] = make_channel(address, self._token, _RETRY_BUFFER_OPTIONS)
        return selection_pb2_grpc.SelectionStub(channel)

    def _replica(self, scene_id: str, begin: bool = False) -> str:
        with self._lock:
            pinned = None if begin else self._pinned.get(scene_id)
        if pinned is not None:
            return pinned
        address = pick_replica(scene_id, replica_addresses(self.target))
        with self._lock:
            self._pinned[scene_id] = address
        return address

    def _call(self, scene_id: str, method: str, request: Any, begin: bool = False) -> Any:
        address = self._replica(scene_id, begin)
        try:
            return getattr(self._stub(address), method)(request, timeout=self.timeout_s, wait_for_ready=True)
        except grpc.RpcError as e:
            error = from_grpc_error(e)
        if not error.transient:
            raise error
        # The replica did not come back within the deadline: if it left the name, the scene
        # goes to the replica that wins it now (which answers SceneNotBegun: views again).
        addresses = replica_addresses(self.target)
        if address in addresses or not addresses:
            raise error
        with self._lock:
            self._pinned[scene_id] = pick_replica(scene_id, addresses)
        try:
            return getattr(self._stub(self._pinned[scene_id]), method)(request, timeout=self.timeout_s)
        except grpc.RpcError as e:
            raise from_grpc_error(e) from e

    def _forget(self, scene_id: str) -> None:
        with self._lock:
            self._pinned.pop(scene_id, None)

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
        # A resumed scene stays where it was begun; a new one goes where it hashes now.
        return int(self._call(scene_id, "BeginScene", request, begin=not resume).views)

    def add_views(self, scene_id: str, views: Sequence[ViewRef], features: np.ndarray) -> int:
        request = selection_pb2.AddViewsRequest(
            scene_id=scene_id, views=[view_to_proto(v) for v in views], features=to_matrix(features)
        )
        return int(self._call(scene_id, "AddViews", request).accepted)

    def finalize_scene(self, scene_id: str, objects: Sequence[ObjectGeometry]) -> list[SelectedView]:
        request = selection_pb2.FinalizeSceneRequest(
            scene_id=scene_id, objects=[geometry_to_proto(o) for o in objects]
        )
        selected = [selected_from_proto(s) for s in self._call(scene_id, "FinalizeScene", request).selected]
        self._forget(scene_id)
        return selected

    def drop_scene(self, scene_id: str) -> bool:
        """Forget a scene without writing; False when it was not begun."""
        request = selection_pb2.DropSceneRequest(scene_id=scene_id)
        try:
            return bool(self._call(scene_id, "DropScene", request).existed)
        finally:
            self._forget(scene_id)

    def close(self) -> None:
        with self._lock:
            channels, self._channels = list(self._channels.values()), {}
        for channel in channels:
            channel.close()

    def __enter__(self) -> SelectionClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
