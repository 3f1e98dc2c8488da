"""``OvsgClient``: one method per REST endpoint, plus ``wait`` (polling) and ``watch`` (the event
stream) for a scene to finish ingesting."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import httpx

from .errors import OvsgClientError
from .live import LiveScene
from .packing import upload_file

DEFAULT_BASE_URL = "http://127.0.0.1:8000"
FINAL_STATUSES = ("ready", "failed")  # "live" is not final: a live scene waits for its finish


class OvsgClient:
    """A session with one ovsg server; thread-safe (it is one ``httpx.Client``). Close it, or use
    it as a context manager."""

    def __init__(self, base_url: str = DEFAULT_BASE_URL, api_key: str | None = None, timeout: float = 60.0):
        headers = {"X-API-Key": api_key} if api_key else {}
        self._http = httpx.Client(base_url=base_url.rstrip("/"), headers=headers, timeout=timeout)

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> OvsgClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- scenes ----------------------------------------------------------------------------------
    def upload(
        self,
        path_or_dir: str | os.PathLike[str],
        name: str | None = None,
        format: str | None = None,
        params: dict[str, Any] | None = None,
    ) -> dict[str, Any]:
        """Send an archive (.zip, .tar, .tar.gz) or a dataset folder (packed to .tar.gz first).

        Returns ``{"id", "status"}``; the scene is then ingested in the background (see :meth:`wait`).
        """
        fields = {
            "name": name,
            "format": format,
            "params": json.dumps(params) if params is not None else None,
        }
        data = {key: value for key, value in fields.items() if value is not None}
        with upload_file(path_or_dir) as path, path.open("rb") as fh:
            # httpx streams the open file in chunks; the archive is never held in memory.
            return self._json("POST", "/v1/scenes", data=data, files={"file": (path.name, fh)})

    def live_scene(
        self,
        intrinsics: dict[str, float],
        depth_scale: float = 1000.0,
        name: str | None = None,
        params: dict[str, Any] | None = None,
    ) -> LiveScene:
        """Open a live scene (``intrinsics``: w, h, fx, fy, cx, cy of colour and depth, which must be
        registered; ``depth_scale``: depth PNG units per metre). Send frames with
        :meth:`LiveScene.send_frames`, end with :meth:`LiveScene.finish`."""
        body: dict[str, Any] = {"intrinsics": intrinsics, "depth_scale": depth_scale}
        if name is not None:
            body["name"] = name
        if params is not None:
            body["params"] = params
        return LiveScene(self, self._json("POST", "/v1/scenes/live", json=body)["id"])

    def get_scene(self, scene_id: str) -> dict[str, Any]:
        return self._json("GET", f"/v1/scenes/{scene_id}")

    def list_scenes(self) -> list[dict[str, Any]]:
        return self._json("GET", "/v1/scenes")

    def delete_scene(self, scene_id: str) -> None:
        self._request("DELETE", f"/v1/scenes/{scene_id}")

    def wait(
        self,
        scene_id: str,
        on_progress: Callable[[dict[str, Any]], None] | None = None,
        timeout: float | None = None,
        poll: float = 0.5,
    ) -> dict[str, Any]:
        """Poll until the scene is ``ready`` or ``failed`` and return its record (check ``status``).

        ``on_progress`` gets the record whenever status, stage or progress changed. Raises
        ``TimeoutError`` after ``timeout`` seconds (None waits as long as it takes).
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        last = None
        while True:
            scene = self.get_scene(scene_id)
            state = (scene["status"], scene.get("stage"), scene.get("progress"))
            if on_progress is not None and state != last:
                on_progress(scene)
            last = state
            if scene["status"] in FINAL_STATUSES:
                return scene
            if deadline is not None and time.monotonic() + poll > deadline:
                raise TimeoutError(f"scene {scene_id} still {scene['status']} after {timeout} s")
            time.sleep(poll)

    def watch(self, scene_id: str, timeout: float | None = None) -> Iterator[dict[str, Any]]:
        """The scene's record each time it changes, as the server streams it (Server-Sent Events
        from ``/v1/scenes/{id}/events``), ending with the ``ready`` or ``failed`` one.

        A dropped stream is opened again; ``TimeoutError`` after ``timeout`` seconds (None: as long as
        it takes); ``OvsgClientError`` 404 if the scene is deleted meanwhile.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0:
                raise TimeoutError(f"scene {scene_id} not finished after {timeout} s")
            # The server sends a keep-alive comment every 15 s, so a quiet minute means a dead stream.
            read = 60.0 if remaining is None else min(remaining, 60.0)
            try:
                for event, data in self._events(f"/v1/scenes/{scene_id}/events", read):
                    if event == "deleted":
                        raise OvsgClientError(404, "not_found", f"scene {scene_id!r} was deleted")
                    if event == "scene":
                        yield data
                        if data["status"] in FINAL_STATUSES:
                            return
            except (httpx.ReadTimeout, httpx.RemoteProtocolError, httpx.ReadError):
                continue  # reconnect (or time out above)

    def _events(self, path: str, read_timeout: float) -> Iterator[tuple[str, Any]]:
        timeout = httpx.Timeout(self._http.timeout.connect, read=read_timeout)
        try:
            with self._http.stream("GET", path, timeout=timeout) as response:
                if response.is_error:
                    response.read()
                    raise OvsgClientError.from_response(response)
                event, data = "message", []
                for line in response.iter_lines():
                    if line.startswith("event:"):
                        event = line[6:].strip()
                    elif line.startswith("data:"):
                        data.append(line[5:].strip())
                    elif not line and data:
                        yield event, json.loads("".join(data))
                        event, data = "message", []
        except httpx.ConnectError as e:
            raise OvsgClientError(0, "connection_error", f"{self._http.base_url}: {e}") from e

    # --- objects and search ----------------------------------------------------------------------
    def objects(self, scene_id: str) -> list[dict[str, Any]]:
        return self._json("GET", f"/v1/scenes/{scene_id}/objects")

    def query(
        self,
        scene_id: str,
        text: str,
        top_k: int = 5,
        relation: str | None = None,
        anchor: str | None = None,
    ) -> dict[str, Any]:
        """``{"results": [...]}``: the best ``top_k`` objects for ``text`` (object fields plus
        ``score``), best first. With ``relation`` ("on", "under", "inside", "next_to", "near") and
        ``anchor`` text: only objects in that relation to a good match of ``anchor``; each result
        then has ``relation`` and ``anchor`` (the object it relates to, with its score)."""
        body: dict[str, Any] = {"text": text, "top_k": top_k}
        if relation is not None:
            body["relation"] = {"type": relation, "text": anchor or ""}
        return self._json("POST", f"/v1/scenes/{scene_id}/query", json=body)

    def query_image(
        self, scene_id: str, image: str | os.PathLike[str] | bytes, top_k: int = 5
    ) -> dict[str, Any]:
        """Like :meth:`query` with a picture (a path or encoded bytes: JPEG, PNG, ...) instead of text."""
        data = image if isinstance(image, bytes) else Path(image).read_bytes()
        files = {"image": ("query", data, "application/octet-stream")}
        return self._json("POST", f"/v1/scenes/{scene_id}/query", files=files, data={"top_k": str(top_k)})

    def graph(self, scene_id: str) -> dict[str, Any]:
        """``{"nodes", "edges", "up", "up_source"}``: objects and their relations."""
        return self._json("GET", f"/v1/scenes/{scene_id}/graph")

    def export(self, scene_id: str, format: str = "json", features: bool = False) -> bytes:
        """The scene as graph.json (``json``), ``npz`` or a rerun recording (``rrd``) bytes."""
        params = {"format": format, "features": str(features).lower()}
        return self._request("GET", f"/v1/scenes/{scene_id}/export", params=params).content

    def query_scenes(
        self,
        text: str,
        top_k: int = 5,
        scenes: Sequence[str] | None = None,
        min_score: float | None = None,
    ) -> dict[str, Any]:
        """``{"results": [...]}``: the best ``top_k`` objects across every ready scene (only
        ``scenes`` when given), each with its ``scene_id``; ``min_score`` drops weaker ones."""
        body: dict[str, Any] = {"text": text, "top_k": top_k}
        if scenes is not None:
            body["scenes"] = list(scenes)
        if min_score is not None:
            body["filters"] = {"min_score": min_score}
        return self._json("POST", "/v1/query", json=body)

    def label(self, scene_id: str, labels: Sequence[str]) -> dict[str, dict[str, Any]]:
        """``{object_id: {"label", "score"}}``: each object's best label among ``labels``."""
        return self._json("POST", f"/v1/scenes/{scene_id}/label", json={"labels": list(labels)})

    def thumbnail(self, scene_id: str, object_id: int) -> bytes:
        """JPEG bytes of the object's selected view."""
        return self._request("GET", f"/v1/scenes/{scene_id}/objects/{int(object_id)}/thumbnail.jpg").content

    def pointcloud(self, scene_id: str) -> bytes:
        """Binary PLY bytes: x y z red green blue segment."""
        return self._request("GET", f"/v1/scenes/{scene_id}/pointcloud.ply").content

    # --- prompt lists ---------------------------------------------------------------------------
    def prompt_lists(self) -> dict[str, list[str]]:
        """``{"builtin": [...], "registered": [...]}``: list names without the '@'."""
        return self._json("GET", "/v1/prompt-lists")

    def prompt_list(self, name: str) -> dict[str, Any]:
        return self._json("GET", f"/v1/prompt-lists/{name}")

    def create_prompt_list(self, name: str, labels: Sequence[str]) -> dict[str, Any]:
        return self._json("POST", "/v1/prompt-lists", json={"name": name, "labels": list(labels)})

    def delete_prompt_list(self, name: str) -> None:
        self._request("DELETE", f"/v1/prompt-lists/{name}")

    # --- service -----------------------------------------------------------------------------------
    def health(self) -> dict[str, Any]:
        """Liveness (/healthz)."""
        return self._json("GET", "/healthz")

    def ready(self) -> dict[str, Any]:
        """Readiness (/readyz): raises OvsgClientError (503) while the store or encoder is down."""
        return self._json("GET", "/readyz")

    def _json(self, method: str, path: str, **kwargs: Any) -> Any:
        return self._request(method, path, **kwargs).json()

    def _request(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        try:
            response = self._http.request(method, path, **kwargs)
        except httpx.TransportError as e:
            raise OvsgClientError(0, "connection_error", f"{self._http.base_url}: {e}") from e
        if response.is_error:
            raise OvsgClientError.from_response(response)
        return response
