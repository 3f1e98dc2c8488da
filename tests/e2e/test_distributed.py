"""The distributed mode as separate processes: query, ingestion, selection and two encoder
replicas behind one round-robin target, on real Redis."""

from __future__ import annotations

import grpc
import pytest

from ovsg.v1 import query_pb2, query_pb2_grpc

from .cluster import running_cluster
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

    # gRPC Query.Search ranks exactly like REST.
    with grpc.insecure_channel(cluster.grpc_address) as ch:
        reply = query_pb2_grpc.QueryStub(ch).Search(
            query_pb2.SearchRequest(scene_id=scene_id, text="blue", top_k=3), timeout=30
        )
    rest = cluster.client.query(scene_id, "blue", top_k=3)["results"]
    assert [h.object_id for h in reply.results] == [r["id"] for r in rest]
    cluster.client.delete_scene(scene_id)
