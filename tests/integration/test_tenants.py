"""Authentication and tenants through real HTTP and gRPC servers (both store kinds): every /v1
route and every Query RPC needs a key once keys are set, a tenant sees, queries, exports and
deletes only its own scenes and prompt lists (another tenant's scene answers as an unknown one),
and the internal services refuse calls without the service token."""

from __future__ import annotations

import uuid

import grpc
import httpx
import numpy as np
import pytest

from ovsg.common import auth, grpc_util
from ovsg.common.encoder_client import EncoderClient
from ovsg.common.errors import Unauthorized
from ovsg.common.schemas import SceneRecord, SceneStatus
from ovsg.common.selection_client import SelectionClient
from ovsg.common.store import LocalStore
from ovsg.encoder.server import create_server as create_encoder_server
from ovsg.query.grpc_server import create_server as create_query_server
from ovsg.selection.server import create_server as create_selection_server
from ovsg.selection.service import SelectionService
from ovsg.v1 import query_pb2, query_pb2_grpc
from tests.integration import test_query_api
from tests.integration.test_query_api import SMALL_ARCHIVE, Harness, assert_error

# The query API harness of test_query_api (both store kinds, the probe encoder).
backend, encoder, serve = test_query_api.backend, test_query_api.encoder, test_query_api.serve

KEYS = "acme:k-acme,globex:k-globex, k-plain"
ACME, GLOBEX, PLAIN = ({"X-API-Key": k} for k in ("k-acme", "k-globex", "k-plain"))


def tenant_scene(api: Harness, tenant: str) -> str:
    """A ready scene of ``tenant`` with the harness's five colour objects."""
    scene_id = uuid.uuid4().hex
    api.created.append(scene_id)
    api.store.put_scene(SceneRecord(id=scene_id, tenant=tenant, status=SceneStatus.running))
    return api.ready_scene(scene_id)


RELATION = {"type": "on", "text": "x"}


def per_scene_requests(scene_id: str) -> list[tuple[str, str, dict]]:
    """(method, path, request kwargs) of every per-scene route."""
    return [
        ("GET", f"/v1/scenes/{scene_id}", {}),
        ("GET", f"/v1/scenes/{scene_id}/objects", {}),
        ("GET", f"/v1/scenes/{scene_id}/objects/3/thumbnail.jpg", {}),
        ("GET", f"/v1/scenes/{scene_id}/pointcloud.ply", {}),
        ("GET", f"/v1/scenes/{scene_id}/graph", {}),
        ("GET", f"/v1/scenes/{scene_id}/export", {}),
        ("GET", f"/v1/scenes/{scene_id}/events", {}),
        ("POST", f"/v1/scenes/{scene_id}/query", {"json": {"text": "red"}}),
        ("POST", f"/v1/scenes/{scene_id}/query", {"json": {"text": "red", "relation": RELATION}}),
        ("POST", f"/v1/scenes/{scene_id}/label", {"json": {"labels": ["red"]}}),
        ("DELETE", f"/v1/scenes/{scene_id}", {}),
    ]


def test_every_v1_route_needs_a_key(serve) -> None:
    api = serve(api_keys=KEYS)
    spec = api.http.get("/openapi.json").json()
    paths = {path: ops for path, ops in spec["paths"].items() if path.startswith("/v1")}
    assert sum(len(ops) for ops in paths.values()) >= 15
    for template, ops in paths.items():
        path = template.replace("{scene_id}", "abc").replace("{object_id}", "1").replace("{name}", "x")
        for method in ops:
            for headers in ({}, {"X-API-Key": "wrong"}):
                response = api.http.request(method, path, headers=headers)
                assert_error(response, 401, "unauthorized", "X-API-Key")
    assert api.http.get("/v1/scenes", headers=PLAIN).status_code == 200


def test_a_tenant_sees_only_its_own_scenes(serve) -> None:
    api = serve(api_keys=KEYS)
    acme, globex = tenant_scene(api, "acme"), tenant_scene(api, "globex")
    plain = tenant_scene(api, "default")
    upload = api.http.post("/v1/scenes", files={"file": ("a.tar.gz", SMALL_ARCHIVE)}, headers=ACME)
    assert upload.status_code == 202
    uploaded = upload.json()["id"]
    api.created.append(uploaded)
    assert api.store.require_scene(uploaded).tenant == "acme"

    # Of this test's scenes (the shared test database may hold other tests' default-tenant scenes).
    mine = {acme, globex, plain, uploaded}
    listed = {name: {s["id"] for s in api.http.get("/v1/scenes", headers=h).json()} & mine for name, h in
              [("acme", ACME), ("globex", GLOBEX), ("plain", PLAIN)]}  # fmt: skip
    assert listed == {"acme": {acme, uploaded}, "globex": {globex}, "plain": {plain}}

    unknown = uuid.uuid4().hex
    for method, path, kwargs in per_scene_requests(acme):
        theirs = api.http.request(method, path, headers=GLOBEX, **kwargs)
        missing = api.http.request(method, path.replace(acme, unknown), headers=GLOBEX, **kwargs)
        assert_error(theirs, 404, "not_found", acme)
        # Word for word what an unknown id answers: ids of other tenants cannot be probed.
        assert theirs.json()["error"]["message"] == missing.json()["error"]["message"].replace(unknown, acme)
    assert api.store.get_scene(acme) is not None  # globex's DELETE removed nothing
    owner = api.http.post(f"/v1/scenes/{acme}/query", json={"text": "red"}, headers=ACME)
    assert owner.status_code == 200 and owner.json()["results"][0]["id"] == 3

    everywhere = api.http.post("/v1/query", json={"text": "red", "top_k": 100}, headers=GLOBEX).json()
    assert {hit["scene_id"] for hit in everywhere["results"]} == {globex}
    named = api.http.post("/v1/query", json={"text": "red", "scenes": [acme]}, headers=GLOBEX)
    assert_error(named, 404, "not_found", acme)
    mine = api.http.post("/v1/query", json={"text": "red", "top_k": 100}, headers=ACME).json()
    assert {hit["scene_id"] for hit in mine["results"]} == {acme}

    assert api.http.delete(f"/v1/scenes/{acme}", headers=ACME).status_code == 204
    assert api.store.get_scene(acme) is None


def test_prompt_lists_are_per_tenant(serve) -> None:
    api = serve(api_keys=KEYS)
    made = api.http.post("/v1/prompt-lists", json={"name": "tools", "labels": ["red"]}, headers=ACME)
    assert made.status_code == 201
    assert api.http.get("/v1/prompt-lists", headers=GLOBEX).json()["registered"] == []
    assert_error(api.http.get("/v1/prompt-lists/tools", headers=GLOBEX), 404, "not_found")
    assert_error(api.http.delete("/v1/prompt-lists/tools", headers=GLOBEX), 404, "not_found")
    # The same name is free for another tenant, and each resolves '@tools' to its own list.
    theirs = api.http.post("/v1/prompt-lists", json={"name": "tools", "labels": ["blue"]}, headers=GLOBEX)
    assert theirs.status_code == 201
    scene = tenant_scene(api, "globex")
    labels = api.http.post(f"/v1/scenes/{scene}/label", json={"labels": ["@tools"]}, headers=GLOBEX)
    assert labels.json()["11"]["label"] == "blue"
    params = {"params": '{"label_prompts": ["@tools"]}'}
    upload = api.http.post(
        "/v1/scenes", files={"file": ("a.tar.gz", SMALL_ARCHIVE)}, data=params, headers=PLAIN
    )
    assert_error(upload, 400, "invalid_input", "@tools")  # the default tenant has no @tools
    assert api.http.get("/v1/prompt-lists/tools", headers=ACME).json()["labels"] == ["red"]
    for headers in (ACME, GLOBEX):
        assert api.http.delete("/v1/prompt-lists/tools", headers=headers).status_code == 204


def test_grpc_query_needs_the_key_and_keeps_tenants_apart(serve) -> None:
    api = serve(api_keys=KEYS)
    acme, globex = tenant_scene(api, "acme"), tenant_scene(api, "globex")
    keys = api.app.state.query.keys
    server = create_query_server(api.app.state.query.searcher, "127.0.0.1:0", keys=keys).start()
    try:
        target = f"127.0.0.1:{server.port}"
        assert grpc_util.check_health(target, "ovsg.v1.Query")  # probes carry no key
        with grpc.insecure_channel(target) as channel:
            stub = query_pb2_grpc.QueryStub(channel)
            search = query_pb2.SearchRequest(scene_id=acme, text="red")
            for metadata in (None, [("x-api-key", "wrong")]):
                with pytest.raises(grpc.RpcError) as err:
                    stub.Search(search, metadata=metadata, timeout=10)
                assert err.value.code() == grpc.StatusCode.UNAUTHENTICATED
                assert err.value.details() == auth.WRONG_API_KEY
                assert isinstance(grpc_util_error(err.value), Unauthorized)
            acme_md, globex_md = [("x-api-key", "k-acme")], [("x-api-key", "k-globex")]
            assert stub.Search(search, metadata=acme_md, timeout=10).results[0].object_id == 3
            for call, request in [
                (stub.Search, search),
                (stub.Graph, query_pb2.GraphRequest(scene_id=acme)),
                (stub.SearchAll, query_pb2.SearchAllRequest(text="red", scene_ids=[acme])),
            ]:
                with pytest.raises(grpc.RpcError) as err:
                    call(request, metadata=globex_md, timeout=10)
                assert err.value.code() == grpc.StatusCode.NOT_FOUND and acme in err.value.details()
            everywhere = stub.SearchAll(query_pb2.SearchAllRequest(text="red", top_k=100), metadata=globex_md)
            assert {hit.scene_id for hit in everywhere.results} == {globex}
    finally:
        server.stop(0)


def grpc_util_error(err: grpc.RpcError):  # type: ignore[no-untyped-def]
    from ovsg.common.errors import from_grpc_error

    return from_grpc_error(err)


def test_internal_services_require_the_service_token(tmp_path, encoder) -> None:
    """Encoder and selection with OVSG_INTERNAL_TOKEN: calls without it (or with another) are
    UNAUTHENTICATED before any handler runs; the clients built with it work; health stays open."""
    enc = create_encoder_server(encoder, "127.0.0.1:0", token="s3cret").start()
    store = LocalStore(tmp_path)
    store.put_scene(SceneRecord(id="scene", status=SceneStatus.running))
    selection = SelectionService(store, encoder)
    sel = create_selection_server(selection, "127.0.0.1:0", token="s3cret").start()
    try:
        for port in (enc.port, sel.port):
            assert grpc_util.check_health(f"127.0.0.1:{port}")
        for token in (None, "guess"):
            with EncoderClient(f"127.0.0.1:{enc.port}", timeout_s=10, token=token) as bad:
                with pytest.raises(Unauthorized, match="internal service token"):
                    bad.encode_texts(["red"])
            with SelectionClient(f"127.0.0.1:{sel.port}", timeout_s=10, token=token) as bad:
                with pytest.raises(Unauthorized, match="internal service token"):
                    bad.begin_scene("scene", [], [])
        assert selection.active_scenes() == []  # the refused BeginScene never reached the service
        with EncoderClient(f"127.0.0.1:{enc.port}", timeout_s=10, token="s3cret") as good:
            assert good.encode_texts(["red"]).shape == (1, 8)
        with SelectionClient(f"127.0.0.1:{sel.port}", timeout_s=10, token="s3cret") as good:
            good.begin_scene("scene", [], [])
            assert good.drop_scene("scene") is True
    finally:
        enc.stop(0)
        sel.stop(0)


def test_metrics_and_docs_can_be_closed_and_openapi_declares_the_key(serve) -> None:
    open_api = serve(api_keys=KEYS)
    spec = open_api.http.get("/openapi.json").json()
    assert spec["components"]["securitySchemes"]["APIKeyHeader"] == {
        "type": "apiKey",
        "in": "header",
        "name": "X-API-Key",
        "description": spec["components"]["securitySchemes"]["APIKeyHeader"]["description"],
    }
    v1 = [(path, op) for path, ops in spec["paths"].items() if path.startswith("/v1") for op in ops.values()]
    assert v1 and all({"APIKeyHeader": []} in op.get("security", []) for _, op in v1)
    closed = serve(api_keys=KEYS, public_metrics=False, public_docs=False)
    for path in ("/metrics", "/docs", "/redoc", "/openapi.json"):
        assert closed.http.get(path).status_code == 404
        assert open_api.http.get(path).status_code == 200
    assert closed.http.get("/healthz").status_code == 200


def test_encoder_client_sends_token_on_every_call(tmp_path, encoder) -> None:
    """Image batches too (the many-request path), not only the first call."""
    enc = create_encoder_server(encoder, "127.0.0.1:0", token="t").start()
    try:
        with EncoderClient(f"127.0.0.1:{enc.port}", timeout_s=10, token="t", crops_per_request=1) as client:
            crops = np.zeros((3, encoder.info().input_size, encoder.info().input_size, 3), np.uint8)
            assert client.encode_images(crops).shape == (3, 8)
            assert client.info().name == "probe-color"
    finally:
        enc.stop(0)


def test_keys_over_http_client_error_message(serve) -> None:
    api = serve(api_keys=KEYS)
    response = httpx.get(f"{api.url}/v1/scenes")
    assert response.json()["error"]["message"] == auth.WRONG_API_KEY


@pytest.mark.parametrize("token", [None, "s3cret"])
def test_internal_services_warn_loudly_without_a_token(tmp_path, caplog, token) -> None:
    from ovsg import wiring
    from ovsg.common.settings import Settings

    settings = Settings(
        data_dir=tmp_path, model="probe-color", internal_token=token, encoder_port=0, selection_port=0
    )
    with caplog.at_level("WARNING", logger="ovsg.wiring"):
        for build in (wiring.build_selection, wiring.build_encoder):
            build(settings).close()
    warned = [r.getMessage() for r in caplog.records if "OVSG_INTERNAL_TOKEN is not set" in r.getMessage()]
    assert len(warned) == (2 if token is None else 0), warned
