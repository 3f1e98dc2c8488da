"""The selection gRPC server on a free port, called through SelectionClient; the probe encoder."""

from __future__ import annotations

import numpy as np
import pytest

from ovsg.common import artifacts
from ovsg.common.errors import Conflict, InvalidInput, NotFound
from ovsg.common.grpc_util import check_health, make_channel, to_matrix
from ovsg.common.interfaces import ObjectGeometry, ViewRef
from ovsg.common.schemas import SceneRecord, SceneStatus
from ovsg.common.selection_client import SERVICE_NAME, SelectionClient
from ovsg.common.store import LocalStore
from ovsg.encoder.service import EncoderService
from ovsg.selection.server import create_server
from ovsg.selection.service import SelectionService
from ovsg.v1 import selection_pb2, selection_pb2_grpc


def solid(rgb: tuple[int, int, int], n: int = 1) -> np.ndarray:
    return np.broadcast_to(np.array(rgb, np.uint8), (n, 64, 64, 3)).copy()


@pytest.fixture(scope="module")
def probe():
    with EncoderService("probe-color") as encoder:
        yield encoder


@pytest.fixture
def served(tmp_path, probe):
    store = LocalStore(tmp_path)
    for scene_id in ("grpc-scene", "s1", "dropped"):  # as their ingestion jobs leave them
        store.put_scene(SceneRecord(id=scene_id, status=SceneStatus.running))
    server = create_server(SelectionService(store, probe), "127.0.0.1:0").start()
    with SelectionClient(f"127.0.0.1:{server.port}", timeout_s=10) as client:
        yield client, store, server.port
    server.stop(0)


def geometry(object_id: int) -> ObjectGeometry:
    return ObjectGeometry(object_id, 10, (0.5, 0.5, 0.5), (0.0, 0.0, 0.0), (1.0, 1.0, 1.0))


def test_round_trip_over_grpc(served, probe):
    client, store, port = served
    assert check_health(f"127.0.0.1:{port}", SERVICE_NAME)
    client.begin_scene("grpc-scene", [], [], strategy="max_score")
    features = probe.encode_images(
        np.concatenate([solid((255, 0, 0)), solid((0, 0, 255)), solid((0, 200, 0))])
    )
    views = [
        ViewRef(7, 3, (1.5, 2.0, 30.0, 40.0), 99),
        ViewRef(7, 4, (0, 0, 8, 8)),
        ViewRef(8, 1, (0, 0, 9, 9)),
    ]
    assert client.add_views("grpc-scene", views, features) == 3
    seven, eight, empty = client.finalize_scene("grpc-scene", [geometry(7), geometry(8), geometry(9)])
    # Red and blue views of object 7 have the same peak score; frame 3 comes first.
    assert seven.view == views[0] and seven.label == "red" and seven.n_views == 2
    assert seven.extra["max_score"] == pytest.approx(1.0) and seven.label_score == pytest.approx(1.0)
    assert 0 <= seven.entropy < 1e-30  # p = [1, e^-100, ...]: as certain as float32 can say
    assert eight.label == "green" and eight.view.frame == 1
    assert (empty.view, empty.entropy, empty.label, empty.n_views) == (None, None, "", 0)
    nodes = artifacts.decode_objects(store.get_artifact("grpc-scene", artifacts.OBJECTS))
    assert [n.label for n in nodes] == ["red", "green", ""] and nodes[0].best_view.bbox == [
        1.5,
        2.0,
        30.0,
        40.0,
    ]


def test_errors_cross_the_wire_as_their_type(served, probe):
    client, _, port = served
    feature = probe.encode_images(solid((255, 0, 0)))
    with pytest.raises(Conflict, match="scene nope was not begun"):
        client.add_views("nope", [ViewRef(1, 0, (0, 0, 1, 1))], feature)
    with pytest.raises(Conflict):
        client.finalize_scene("nope", [])
    with pytest.raises(InvalidInput, match="unknown selection strategy"):
        client.begin_scene("s1", [], [], strategy="median")
    client.begin_scene("s1", ["@probe"], ["red", "blue"])
    with pytest.raises(InvalidInput, match="dimension 3"):
        client.add_views("s1", [ViewRef(1, 0, (0, 0, 1, 1))], np.ones((1, 3), np.float32))
    # A malformed bbox can only come from a hand-built request.
    with make_channel(f"127.0.0.1:{port}") as raw:
        stub = selection_pb2_grpc.SelectionStub(raw)
        request = selection_pb2.AddViewsRequest(
            scene_id="s1",
            views=[selection_pb2.ViewRef(object_id=1, bbox=[1, 2])],
            features=to_matrix(feature),
        )
        with pytest.raises(Exception, match="bbox needs 4 numbers"):
            stub.AddViews(request, timeout=5)


def test_drop_scene_over_grpc(served, probe):
    client, store, _ = served
    client.begin_scene("dropped", [], [])
    client.add_views("dropped", [ViewRef(1, 0, (0, 0, 1, 1))], probe.encode_images(solid((255, 0, 0))))
    assert client.drop_scene("dropped") is True
    assert client.drop_scene("dropped") is False
    with pytest.raises(Conflict):
        client.finalize_scene("dropped", [geometry(1)])
    assert store.list_artifacts("dropped") == []


def test_a_forged_finalize_cannot_replace_a_ready_scene(served, probe):
    """The attack of issue 10: BeginScene + FinalizeScene with one fake object for a ready scene's
    id. Refused (FAILED_PRECONDITION), the scene keeps its objects and its version."""
    client, store, _ = served
    client.begin_scene("grpc-scene", [], [])
    views = [ViewRef(7, 0, (0, 0, 8, 8)), ViewRef(8, 1, (0, 0, 8, 8))]
    client.add_views("grpc-scene", views, probe.encode_images(np.concatenate([solid((255, 0, 0), 2)])))
    client.finalize_scene("grpc-scene", [geometry(7), geometry(8)])
    store.update_scene("grpc-scene", status=SceneStatus.ready)
    before = store.get_artifact("grpc-scene", artifacts.OBJECTS), store.require_scene("grpc-scene")
    client.begin_scene("grpc-scene", [], [])
    client.add_views("grpc-scene", views[:1], probe.encode_images(solid((0, 0, 255))))
    with pytest.raises(Conflict, match="is ready, not running"):
        client.finalize_scene("grpc-scene", [geometry(1)])
    client.begin_scene("never-uploaded", [], [])
    with pytest.raises(NotFound, match="does not exist"):
        client.finalize_scene("never-uploaded", [geometry(1)])
    assert (store.get_artifact("grpc-scene", artifacts.OBJECTS), store.require_scene("grpc-scene")) == before


def test_a_scene_stays_on_one_replica_and_a_restarted_one_says_so(tmp_path, probe) -> None:
    """Two replicas behind one target: every call of a scene goes to the replica it hashes to
    (whichever client sends it), and a replica that lost the scene answers SceneNotBegun."""
    from ovsg.common.errors import SceneNotBegun
    from ovsg.common.selection_client import pick_replica, replica_addresses

    store = LocalStore(tmp_path)
    services = [SelectionService(store, probe) for _ in range(2)]
    servers = [create_server(s, "127.0.0.1:0").start() for s in services]
    target = "ipv4:" + ",".join(f"127.0.0.1:{s.port}" for s in servers)
    assert replica_addresses(target) == sorted(f"127.0.0.1:{s.port}" for s in servers)
    # Scene ids until each replica wins some (the ports, hence the hashes, differ per run).
    owners: dict[str, str] = {}
    for i in range(100):
        owners[f"scene-{i}"] = pick_replica(f"scene-{i}", replica_addresses(target))
        if len(set(owners.values())) == 2:
            break
    scenes = list(owners)
    try:
        for scene_id in scenes:
            store.put_scene(SceneRecord(id=scene_id, status=SceneStatus.running))
            with (
                SelectionClient(target, timeout_s=10) as first,
                SelectionClient(target, timeout_s=10) as other,
            ):
                first.begin_scene(scene_id, [], [])
                other.add_views(
                    scene_id, [ViewRef(1, 0, (0, 0, 1, 1))], probe.encode_images(solid((255, 0, 0)))
                )
            owner = pick_replica(scene_id, replica_addresses(target))
            holders = [
                f"127.0.0.1:{s.port}"
                for s, svc in zip(servers, services, strict=True)
                if scene_id in svc.active_scenes()
            ]
            assert holders == [owner]
        assert all(svc.active_scenes() for svc in services)  # both replicas serve scenes
        lost = scenes[0]
        next(svc for svc in services if lost in svc.active_scenes()).drop_scene(lost)  # "restarted"
        with SelectionClient(target, timeout_s=10) as client, pytest.raises(SceneNotBegun):
            client.finalize_scene(lost, [geometry(1)])
    finally:
        for server in servers:
            server.stop(0)
