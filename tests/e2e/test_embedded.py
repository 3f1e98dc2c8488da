"""`ovsg serve` as a real process: upload over REST, wait for ready, ask for each colour."""

from __future__ import annotations

import subprocess
import sys
import zipfile

import pytest

from ovsg.common import artifacts
from ovsg_client import OvsgClient, OvsgClientError
from tests.conftest import free_port
from tests.procs import ServiceProcess
from tests.synthetic.clutter import make_cluttered_room
from tests.synthetic.scene import with_sensor
from tests.synthetic.sensor import SensorModel
from tests.synthetic.writers import make_archive, write_7scenes

from .live_checks import stream_and_check
from .scene_checks import build_archive, majority_instance, upload_and_check_colours

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("serve")
    port = free_port()
    proc = ServiceProcess(
        "serve", ["serve", "--port", str(port), "--data", str(tmp / "data"), "--model", "probe-color"], tmp
    ).start()
    try:
        proc.wait_http(f"http://127.0.0.1:{port}/healthz")
        yield OvsgClient(f"http://127.0.0.1:{port}"), tmp / "data", proc, f"http://127.0.0.1:{port}"
    finally:
        proc.stop()


def test_synthetic_room_replica_layout(server, tmp_path) -> None:
    client, _, _, _ = server
    scene, archive = build_archive(tmp_path, "replica", "zip")
    upload_and_check_colours(client, scene, archive)


def test_every_coloured_object_of_a_noisy_cluttered_room_is_found_by_its_colour(server, tmp_path) -> None:
    """Default params (the convex segmenter): balls, a bowl, a vase on a table, a chair with back and
    legs, a stool and a cushion, seen through the Kinect-like sensor model with pose error."""
    client, _, _, _ = server
    scene = with_sensor(make_cluttered_room(seed=1, n_frames=36), SensorModel(), seed=1)
    root = write_7scenes(scene, tmp_path / "cluttered")
    archive = make_archive(root, tmp_path / "cluttered.zip", "zip")
    upload_and_check_colours(client, scene, archive, params={})


def test_synthetic_room_7scenes_layout_as_tar_gz(server, tmp_path) -> None:
    client, _, _, _ = server
    scene, archive = build_archive(tmp_path, "7scenes", "tar.gz")
    scene_id = upload_and_check_colours(client, scene, archive)
    objects = client.objects(scene_id)
    assert all(o["best_view"] is None or len(o["best_view"]["bbox"]) == 4 for o in objects)
    with_view = next(o for o in objects if o["best_view"] is not None)
    assert client.thumbnail(scene_id, with_view["id"])[:2] == b"\xff\xd8"  # a JPEG
    check_graph(client, scene, scene_id)

    # Across scenes (the embedded index over the directory store): the same ranking and scores.
    per_scene = client.query(scene_id, "the red object", top_k=3)["results"]
    across = client.query_scenes("the red object", top_k=3, scenes=[scene_id])["results"]
    assert across == [{**hit, "scene_id": scene_id} for hit in per_scene]
    cli = subprocess.run(
        [sys.executable, "-m", "ovsg", "ask", "--all", "the red object", "--server", server[3]],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert cli.returncode == 0 and cli.stdout.split("\n")[0].split()[:3] == ["rank", "scene", "id"], cli

    client.delete_scene(scene_id)
    with pytest.raises(OvsgClientError) as err:
        client.get_scene(scene_id)
    assert err.value.status == 404
    everything = client.query_scenes("the red object", top_k=1000)["results"]
    assert scene_id not in {hit["scene_id"] for hit in everything}


def check_graph(client, scene, scene_id: str) -> None:
    """The graph ingestion wrote: up is the room's z, and every coloured object (some segment of it:
    region growing splits boxes into faces) stands on the floor."""
    graph = client.graph(scene_id)
    assert graph["up_source"] == "planes" and graph["up"][2] > 0.999, graph["up"]
    xyz, _, segment = artifacts.decode_ply(client.pointcloud(scene_id))
    instance = {n["id"]: majority_instance(scene, xyz, segment, n["id"]) for n in graph["nodes"]}
    floor = next(o.id for o in scene.objects if o.name == "floor")
    on_floor = {
        instance[e["source"]]
        for e in graph["edges"]
        if e["relation"] == "on" and instance[e["target"]] == floor
    }
    coloured = {o.id for o in scene.objects if o.color_name is not None}
    assert coloured <= on_floor, f"not on the floor: {coloured - on_floor}"


def test_bad_inputs_fail_cleanly_and_the_server_keeps_running(server, tmp_path) -> None:
    client, data_dir, proc, _ = server
    not_archive = tmp_path / "notes.zip"
    not_archive.write_text("this is not an archive")
    with pytest.raises(OvsgClientError) as err:
        client.upload(not_archive)
    assert err.value.status == 400 and "archive" in err.value.message

    unknown = tmp_path / "unknown.zip"
    with zipfile.ZipFile(unknown, "w") as z:
        z.writestr("scene/readme.txt", "no frames here")
    created = client.upload(unknown)
    record = client.wait(created["id"], timeout=60)
    assert record["status"] == "failed" and "layout" in record["error"].lower(), record

    # Nothing of the failed scene is left but its status record: no artifacts, no upload, no scratch.
    scene_dir = data_dir / "store" / "scenes" / created["id"]
    assert sorted(p.name for p in scene_dir.iterdir()) == ["record.json"]
    assert not list((data_dir / "uploads").glob(f"{created['id']}*"))
    assert not list((data_dir / "scratch").iterdir())
    assert proc.proc.poll() is None
    assert client.health()


def test_ovsg_stream_replays_a_folder_live_and_ends_as_its_upload(server, tmp_path) -> None:
    client, _, _, url = server
    stream_and_check(client, url, tmp_path)
