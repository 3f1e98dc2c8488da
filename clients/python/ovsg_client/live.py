"""A live scene seen from the client: send frames as the camera moves, query meanwhile, finish."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .client import OvsgClient


@dataclass(frozen=True)
class LiveFrame:
    """One RGB-D frame: encoded images (what the camera or a file gives) and the camera's pose."""

    color: bytes  # JPEG or PNG, the scene's intrinsics' w x h
    depth: bytes  # 16-bit PNG in the scene's depth_scale units per metre
    world_T_camera: Any  # 4x4 (nested sequences or a numpy array) or 16 numbers, row-major, metres
    timestamp: float | None = None
    index: int | None = None


def _pose_text(pose: Any) -> str:
    values = pose.tolist() if hasattr(pose, "tolist") else pose
    flat: list[float] = []
    for row in values:
        flat.extend(float(v) for v in row) if isinstance(row, Sequence) else flat.append(float(row))
    return " ".join(repr(v) for v in flat)


class LiveScene:
    """Returned by :meth:`OvsgClient.live_scene`; ``id`` is the scene's id for every other call
    (``client.query(scene.id, ...)`` answers over the map built so far)."""

    def __init__(self, client: OvsgClient, scene_id: str):
        self.client = client
        self.id = scene_id
        self.frames_sent = 0

    def send_frames(self, frames: Iterable[LiveFrame]) -> dict[str, Any]:
        """Send frames in one request, in order: ``{"accepted", "frames_received"}``. A bad frame
        raises OvsgClientError (400 naming the frame and field) and none of the request is taken."""
        files: list[tuple[str, tuple[str | None, bytes | str]]] = []
        n = 0
        for k, frame in enumerate(frames):
            files.append(("color", (f"color{k}", frame.color)))
            files.append(("depth", (f"depth{k}.png", frame.depth)))
            files.append(("world_T_camera", (None, _pose_text(frame.world_T_camera))))
            if frame.timestamp is not None:
                files.append(("timestamp", (None, repr(float(frame.timestamp)))))
            if frame.index is not None:
                files.append(("index", (None, str(int(frame.index)))))
            n += 1
        answer = self.client._json("POST", f"/v1/scenes/{self.id}/frames", files=files)
        self.frames_sent += n
        return answer

    def send_frame(self, frame: LiveFrame) -> dict[str, Any]:
        return self.send_frames([frame])

    def finish(self, wait: bool = False, timeout: float | None = None) -> dict[str, Any]:
        """No more frames; with ``wait``, return the record once the scene is ready or failed."""
        answer = self.client._json("POST", f"/v1/scenes/{self.id}/finish")
        return self.client.wait(self.id, timeout=timeout) if wait else answer

    def status(self) -> dict[str, Any]:
        return self.client.get_scene(self.id)
