"""The same contract for both stores: LocalStore on a directory and RedisStore on real Redis."""

from __future__ import annotations

import numpy as np
import pytest
import redis

from ovsg.common import artifacts, keys
from ovsg.common.errors import Conflict, InvalidInput, NotFound
from ovsg.common.schemas import ObjectNode, SceneRecord, SceneStatus, Stage
from ovsg.common.store import LocalStore, RedisStore, Store


@pytest.fixture(params=["local", "redis", "redis+blobs"])
def store(request, tmp_path) -> Store:
    if request.param == "local":
        yield LocalStore(tmp_path / "store")
    else:
        blobs = tmp_path / "blobs" if request.param == "redis+blobs" else None
        s = RedisStore(request.getfixturevalue("redis_url"), blob_dir=blobs)
        yield s
        s.close()


def test_record_roundtrip_and_update(store: Store, scene_id: str) -> None:
    store.put_scene(SceneRecord(id=scene_id, name="kitchen"))
    rec = store.update_scene(scene_id, status=SceneStatus.running, stage=Stage.mapping, progress=0.25)
    again = store.get_scene(scene_id)
    assert again == rec
    assert (again.status, again.stage, again.progress, again.name) == ("running", "mapping", 0.25, "kitchen")
    assert scene_id in [r.id for r in store.list_scenes()]
    store.delete_scene(scene_id)


def test_artifacts_and_delete(store: Store, scene_id: str) -> None:
    store.put_scene(SceneRecord(id=scene_id))
    feats = np.random.default_rng(0).normal(size=(3, 8)).astype(np.float32)
    objs = [
        ObjectNode(
            id=i,
            label="x",
            label_score=0.5,
            n_points=10,
            centroid=[0, 0, 0],
            aabb_min=[0, 0, 0],
            aabb_max=[1, 1, 1],
            best_view=None,
            entropy=None,
        )
        for i in range(3)
    ]
    store.put_artifacts(
        scene_id,
        {
            artifacts.FEATURES: artifacts.encode_matrix(feats),
            artifacts.OBJECTS: artifacts.encode_objects(objs),
            artifacts.thumbnail(2): b"\xff\xd8jpeg",
        },
    )
    assert store.list_artifacts(scene_id) == sorted(
        [artifacts.FEATURES, artifacts.OBJECTS, "thumbnails/2.jpg"]
    )
    np.testing.assert_array_equal(
        artifacts.decode_matrix(store.get_artifact(scene_id, artifacts.FEATURES)), feats
    )
    assert artifacts.decode_objects(store.get_artifact(scene_id, artifacts.OBJECTS)) == objs

    store.delete_artifacts(scene_id)  # what a failed scene keeps: its record only
    assert store.list_artifacts(scene_id) == []
    assert store.get_artifact(scene_id, artifacts.FEATURES) is None
    assert store.get_scene(scene_id) is not None

    assert store.delete_scene(scene_id) is True
    assert store.get_scene(scene_id) is None
    assert scene_id not in [r.id for r in store.list_scenes()]
    assert store.delete_scene(scene_id) is False
    with pytest.raises(NotFound):
        store.require_scene(scene_id)


def test_redis_keys_are_scoped_per_scene_with_a_hash_tag(redis_url: str, scene_id: str) -> None:
    store = RedisStore(redis_url)
    store.put_scene(SceneRecord(id=scene_id))
    store.put_artifacts(scene_id, {artifacts.OBJECTS: b"[]"})
    r = redis.Redis.from_url(redis_url)
    scene_keys = {k.decode() for k in r.scan_iter(match=f"*{scene_id}*")}
    assert scene_keys == {
        keys.scene_record(scene_id),
        keys.scene_artifact(scene_id, artifacts.OBJECTS),
        keys.scene_artifact_index(scene_id),
    }
    assert all(f"{{{scene_id}}}" in k for k in scene_keys)  # one cluster slot per scene
    store.delete_scene(scene_id)
    assert not list(r.scan_iter(match=f"*{scene_id}*"))


def test_names_that_could_escape_are_refused(tmp_path) -> None:
    store = LocalStore(tmp_path)
    for bad in ["../x", "a/../../b", "/abs"]:
        with pytest.raises(InvalidInput):
            store.put_artifacts("abc", {bad: b"x"})
    with pytest.raises(InvalidInput):
        store.get_scene("../../etc")


def test_ply_roundtrip() -> None:
    rng = np.random.default_rng(1)
    xyz = rng.normal(size=(100, 3)).astype(np.float32)
    rgb = rng.integers(0, 255, size=(100, 3), dtype=np.uint8)
    seg = rng.integers(-1, 5, size=100).astype(np.int32)
    x2, c2, s2 = artifacts.decode_ply(artifacts.encode_ply(xyz, rgb, seg))
    np.testing.assert_array_equal(x2, xyz)
    np.testing.assert_array_equal(c2, rgb)
    np.testing.assert_array_equal(s2, seg)


def test_bulky_artifacts_live_on_the_data_volume(redis_url: str, tmp_path, scene_id: str) -> None:
    """Point cloud, features and thumbnails as files under blob_dir; Redis holds the record, the
    object rows and the names; deleting the scene removes the files."""
    store = RedisStore(redis_url, blob_dir=tmp_path / "blobs")
    store.put_scene(SceneRecord(id=scene_id, status=SceneStatus.running))
    blobs = {
        artifacts.FEATURES: b"features",
        artifacts.POINTCLOUD: b"ply",
        artifacts.thumbnail(4): b"jpeg",
    }
    store.put_artifacts(scene_id, {**blobs, artifacts.OBJECTS: b"[]"})
    folder = tmp_path / "blobs" / "scenes" / scene_id
    assert {
        p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*") if p.is_file()
    } == blobs
    for name in blobs:
        assert store.r.exists(keys.scene_artifact(scene_id, name)) == 0
        assert store.get_artifact(scene_id, name) == blobs[name]
    assert store.r.get(keys.scene_artifact(scene_id, artifacts.OBJECTS)) == b"[]"
    assert store.list_artifacts(scene_id) == sorted([*blobs, artifacts.OBJECTS])
    # A scene written before blobs moved to files is still read from Redis.
    store.r.set(keys.scene_artifact(scene_id, artifacts.thumbnail(9)), b"old")
    assert store.get_artifact(scene_id, artifacts.thumbnail(9)) == b"old"
    # A write the state check refuses replaces no file.
    store.update_scene(scene_id, status=SceneStatus.ready)
    with pytest.raises(Conflict):
        store.put_artifacts(scene_id, {artifacts.FEATURES: b"forged"}, expect=SceneStatus.running)
    assert store.get_artifact(scene_id, artifacts.FEATURES) == b"features"
    assert store.delete_scene(scene_id) and not folder.exists()
    store.r.delete(keys.scene_artifact(scene_id, artifacts.thumbnail(9)))
    store.close()
