"""The live scenario both modes run: `ovsg stream` replays the synthetic room into a real server,
the scene is queried while it streams, and the finished scene must equal the upload of the folder."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from ovsg.common import artifacts
from ovsg_client import OvsgClient
from tests.e2e.scene_checks import E2E_PARAMS, majority_instance
from tests.live_frames import assert_same_scene
from tests.synthetic.scene import make_room_scene
from tests.synthetic.writers import write_7scenes


def stream_and_check(
    client: OvsgClient, server_url: str, tmp: Path, env: dict[str, str] | None = None
) -> str:
    scene = make_room_scene(n_frames=24, width=160, height=120, seed=0)
    folder = write_7scenes(scene, tmp / "room-7scenes")
    proc = subprocess.Popen(
        [sys.executable, "-m", "ovsg", "stream", str(folder), "--fps", "6", "--finish"]
        + ["--params", json.dumps(E2E_PARAMS), "--server", server_url],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, **(env or {})},
    )
    assert proc.stdout is not None
    scene_id = proc.stdout.readline().strip()  # the id comes first, before any frame is sent
    assert len(scene_id) == 32, (scene_id, proc.stderr.read() if proc.stderr else "")

    # While it streams: the map answers (status live), red is found where the truth says.
    deadline = time.monotonic() + 120
    while True:
        record = client.get_scene(scene_id)
        if record["status"] == "live" and record["stats"].get("n_objects", 0) >= 7:
            break
        assert record["status"] == "live" and time.monotonic() < deadline, record
        time.sleep(0.1)
    top = client.query(scene_id, "the red object", top_k=1)["results"][0]
    xyz, _, segment = artifacts.decode_ply(client.pointcloud(scene_id))
    assert majority_instance(scene, xyz, segment, top["id"]) == scene.object_by_color("red").id, top
    assert client.get_scene(scene_id)["stats"]["frames_received"] < 24, "the query was not while live"

    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    assert "sent 24/24 frames" in err, err
    final = client.get_scene(scene_id)
    assert final["status"] == "ready" and final["stats"]["frames_integrated"] == 24, final

    upload = client.upload(folder, params=E2E_PARAMS)
    assert client.wait(upload["id"], timeout=300)["status"] == "ready"
    assert_same_scene(client, scene_id, upload["id"])
    return scene_id
