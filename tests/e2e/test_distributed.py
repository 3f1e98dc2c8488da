"""The distributed mode as separate processes: query, ingestion, selection and two encoder
replicas behind one round-robin target, on real Redis."""

from __future__ import annotations

import grpc
import pytest
import redis

from ovsg.common import artifacts, keys
from ovsg.common.encoder_client import EncoderClient
from ovsg.common.errors import Conflict, Unauthorized
from ovsg.common.interfaces import ObjectGeometry
from ovsg.common.selection_client import SelectionClient
from ovsg.v1 import query_pb2, query_pb2_grpc

from .cluster import API_KEY, INTERNAL_TOKEN, running_cluster
from .scene_checks import build_archive, upload_and_check_colours

pytestmark = [pytest.mark.slow, pytest.mark.redis]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    with running_cluster(tmp_path_factory.mktemp("distributed"), "probe-color", n_encoders=2) as c:
        yield c


def test_scene_through_all_services_with_two_encoder_replicas(cluster, tmp_path) -> None:
    before = cluster.images_encoded()
    scene, archive = build_archive(tmp_path, "replica", "tar")
    scene_id = upload_and_check_colours(cluster.client, scene, archive)
    per_replica = [a - b for a, b in zip(cluster.images_encoded(), before, strict=True)]
    # Round robin: both replicas did a real share of the crops.
    assert all(n > 0.2 * sum(per_replica) for n in per_replica), per_replica

    # Point cloud, features and thumbnails are files on the data volume, not Redis memory.
    blobs = cluster.tmp / "data" / "blobs" / "scenes" / scene_id
    assert (blobs / artifacts.FEATURES).is_file() and (blobs / artifacts.POINTCLOUD).is_file()
    assert list((blobs / "thumbnails").glob("*.jpg"))
    with redis.Redis.from_url(cluster.env["OVSG_REDIS_URL"]) as r:
        assert r.exists(keys.scene_artifact(scene_id, artifacts.FEATURES)) == 0
        assert r.exists(keys.scene_artifact(scene_id, artifacts.OBJECTS)) == 1

    # gRPC Query.Search ranks exactly like REST, with the same key.
    search = query_pb2.SearchRequest(scene_id=scene_id, text="blue", top_k=3)
    with grpc.insecure_channel(cluster.grpc_address) as ch:
        stub = query_pb2_grpc.QueryStub(ch)
        reply = stub.Search(search, metadata=[("x-api-key", API_KEY)], timeout=30)
        with pytest.raises(grpc.RpcError) as err:
            stub.Search(search, timeout=30)
        assert err.value.code() == grpc.StatusCode.UNAUTHENTICATED
    rest = cluster.client.query(scene_id, "blue", top_k=3)["results"]
    assert [h.object_id for h in reply.results] == [r["id"] for r in rest]
    cluster.client.delete_scene(scene_id)
    assert not blobs.exists()


def test_internal_ports_refuse_callers_without_the_service_token(cluster, tmp_path) -> None:
    """Issue 10's attack, on the real processes: a forged BeginScene + FinalizeScene for a ready
    scene is refused without the token, and refused with it too (the scene is not running); the
    scene keeps its objects."""
    scene, archive = build_archive(tmp_path, "replica", "tar")
    scene_id = upload_and_check_colours(cluster.client, scene, archive)
    objects = cluster.client.objects(scene_id)
    fake = ObjectGeometry(1, 10, (0, 0, 0), (0, 0, 0), (1, 1, 1))
    with SelectionClient(cluster.selection_address, timeout_s=30) as anonymous:
        with pytest.raises(Unauthorized, match="internal service token"):
            anonymous.begin_scene(scene_id, [], [])
        with pytest.raises(Unauthorized):
            anonymous.finalize_scene(scene_id, [fake])
    with EncoderClient(cluster.encoder_addresses[0], timeout_s=30) as anonymous:
        with pytest.raises(Unauthorized):
            anonymous.encode_texts(["red"])
    with SelectionClient(cluster.selection_address, timeout_s=30, token=INTERNAL_TOKEN) as insider:
        insider.begin_scene(scene_id, [], [])
        with pytest.raises(Conflict, match="is ready, not running"):
            insider.finalize_scene(scene_id, [fake])
    assert cluster.client.objects(scene_id) == objects
    cluster.client.delete_scene(scene_id)
