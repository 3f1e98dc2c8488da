"""Live-scene test material: the synthetic room as encoded frames, the same frames as an uploadable
Replica folder, and the comparison of a finished live scene with the upload of its frames."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
from PIL import Image

from ovsg_client import LiveFrame, OvsgClient
from tests.synthetic.scene import PROBE_COLORS, SyntheticScene

DEPTH_SCALE = 1000.0


def png(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG")
    return buf.getvalue()


def intrinsics(scene: SyntheticScene) -> dict[str, float]:
    K = scene.K
    return {"w": scene.width, "h": scene.height, "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}


def synthetic_frames(scene: SyntheticScene) -> list[LiveFrame]:
    frames = []
    for i, pose in enumerate(scene.poses):
        color, depth, _ = scene.render(i)
        raw = np.clip(np.rint(depth * DEPTH_SCALE), 0, 65535).astype(np.uint16)
        frames.append(LiveFrame(png(color), png(raw), pose, timestamp=i / 15, index=i))
    return frames


def write_replica_folder(frames: list[LiveFrame], camera: dict[str, float], out: Path) -> Path:
    """The very bytes the live scene received, in the Replica layout (what an upload of them is)."""
    (out / "results").mkdir(parents=True)
    rows = []
    for i, f in enumerate(frames):
        (out / "results" / f"frame{i:06d}.png").write_bytes(f.color)
        (out / "results" / f"depth{i:06d}.png").write_bytes(f.depth)
        rows.append(" ".join(repr(float(v)) for v in np.asarray(f.world_T_camera).reshape(16)))
    (out / "traj.txt").write_text("\n".join(rows) + "\n")
    (out / "cam_params.json").write_text(json.dumps({"camera": {**camera, "scale": DEPTH_SCALE}}))
    return out


def assert_same_scene(client: OvsgClient, live_id: str, upload_id: str) -> None:
    """Same objects (geometry within 1 mm, same labels) and the same top hit for every colour."""
    live = {o["id"]: o for o in client.objects(live_id)}
    upload = {o["id"]: o for o in client.objects(upload_id)}
    assert live.keys() == upload.keys(), (sorted(live), sorted(upload))
    for oid, a in live.items():
        b = upload[oid]
        assert a["n_points"] == b["n_points"] and a["label"] == b["label"], (a, b)
        assert np.allclose(a["centroid"], b["centroid"], atol=1e-3), (a, b)
    for colour in PROBE_COLORS:
        top_live = client.query(live_id, f"the {colour} object", top_k=1)["results"][0]
        top_upload = client.query(upload_id, f"the {colour} object", top_k=1)["results"][0]
        assert top_live["id"] == top_upload["id"], (colour, top_live, top_upload)
        assert abs(top_live["score"] - top_upload["score"]) < 1e-4, (colour, top_live, top_upload)
