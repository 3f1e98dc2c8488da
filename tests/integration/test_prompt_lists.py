"""Registered prompt lists: the store contract (LocalStore and RedisStore), selection and /label
resolving '@name' through the store, the REST API over real HTTP, and a scene ingested by the
embedded server with a registered label list."""

from __future__ import annotations

import uuid

import httpx
import numpy as np
import pytest

from ovsg.common import artifacts, keys
from ovsg.common.errors import InvalidInput
from ovsg.common.interfaces import ObjectGeometry, ViewRef
from ovsg.common.jobs import LocalJobQueue
from ovsg.common.prompts import PROBE_ENTROPY_PROMPTS, prompt_list_names
from ovsg.common.schemas import SceneRecord, SceneStatus
from ovsg.common.settings import Settings
from ovsg.common.store import LocalStore, RedisStore, Store
from ovsg.encoder.service import EncoderService
from ovsg.query.app import create_app
from ovsg.selection.service import SelectionService
from ovsg.wiring import build_embedded
from ovsg_client import OvsgClient, OvsgClientError
from tests.e2e.scene_checks import build_archive, majority_instance
from tests.servers import http_server

FURNITURE = ["red chair", "blue sofa", "yellow bed"]  # the probe reads the colour words
RED, BLUE = (230, 20, 20), (20, 20, 230)


@pytest.fixture(scope="module")
def probe():
    with EncoderService("probe-color") as encoder:
        yield encoder


@pytest.fixture(params=["local", pytest.param("redis", marks=pytest.mark.redis)])
def store(request, tmp_path, monkeypatch):
    """Both store kinds; the Redis one on a hash of its own, removed afterwards."""
    if request.param == "local":
        yield LocalStore(tmp_path / "store")
        return
    monkeypatch.setattr(keys, "PROMPT_LISTS", f"ovsg:test-prompt-lists:{uuid.uuid4().hex}")
    s = RedisStore(request.getfixturevalue("redis_url"))
    yield s
    s.r.delete(keys.PROMPT_LISTS)
    s.close()


class CountingEncoder:
    """The real encoder, counting the texts it is asked to encode."""

    def __init__(self, encoder: EncoderService):
        self.encoder, self.texts = encoder, 0

    def info(self):
        return self.encoder.info()

    def encode_images(self, crops):
        return self.encoder.encode_images(crops)

    def encode_texts(self, texts):
        self.texts += len(texts)
        return self.encoder.encode_texts(texts)


def write_ready_scene(store: Store, encoder, scene_id: str) -> None:  # type: ignore[no-untyped-def]
    """Object 1 seen as a red crop, object 2 as a blue one, labelled with the probe's defaults."""
    selection = SelectionService(store, encoder)
    store.put_scene(SceneRecord(id=scene_id, status=SceneStatus.running))
    selection.begin_scene(scene_id, [], [])
    crops = np.zeros((2, 64, 64, 3), np.uint8)
    crops[0], crops[1] = RED, BLUE
    views = [ViewRef(oid, 0, (0.0, 0.0, 10.0, 10.0)) for oid in (1, 2)]
    selection.add_views(scene_id, views, encoder.encode_images(crops))
    selection.finalize_scene(
        scene_id, [ObjectGeometry(oid, 4, (0, 0, 0), (0, 0, 0), (1, 1, 1)) for oid in (1, 2)]
    )
    store.put_scene(SceneRecord(id=scene_id, status=SceneStatus.ready))


def test_store_keeps_registered_lists(store: Store) -> None:
    assert store.list_prompt_lists() == []
    assert store.create_prompt_list("furniture", FURNITURE) is True
    assert store.create_prompt_list("furniture", ["blue"]) is False  # taken: nothing replaced
    assert store.get_prompt_list("furniture") == FURNITURE
    assert store.create_prompt_list("v1.2_b-c", ["x"]) is True
    assert store.list_prompt_lists() == ["furniture", "v1.2_b-c"]
    assert store.get_prompt_list("cold") is None
    for bad in ("", "Warm", "../furniture", ".furniture", "-furniture", "a/b", "a..b", "x" * 65):
        with pytest.raises(InvalidInput, match="prompt list name"):
            store.create_prompt_list(bad, ["x"])
        with pytest.raises(InvalidInput):
            store.get_prompt_list(bad)
    assert store.delete_prompt_list("furniture") is True
    assert store.delete_prompt_list("furniture") is False
    assert store.get_prompt_list("furniture") is None and store.list_prompt_lists() == ["v1.2_b-c"]
    if isinstance(store, LocalStore):  # no temporary file left behind
        assert sorted(p.name for p in (store.root / "prompt-lists").iterdir()) == ["v1.2_b-c.json"]


def test_selection_resolves_registered_lists_and_embeds_them_once(store, probe, scene_id) -> None:
    store.create_prompt_list("furniture", FURNITURE)
    encoder = CountingEncoder(probe)
    selection = SelectionService(store, encoder)
    store.put_scene(SceneRecord(id=scene_id, status=SceneStatus.running))
    selection.begin_scene(scene_id, ["@furniture", "gray"], ["@furniture"])
    assert encoder.texts == 4 + 3
    selection.begin_scene(scene_id, ["@furniture", "gray"], ["@furniture"])  # the same texts: cached
    assert encoder.texts == 7
    crops = np.zeros((2, 64, 64, 3), np.uint8)
    crops[0], crops[1] = RED, BLUE
    views = [ViewRef(oid, 0, (0.0, 0.0, 10.0, 10.0)) for oid in (1, 2)]
    selection.add_views(scene_id, views, probe.encode_images(crops))
    geometry = [ObjectGeometry(oid, 4, (0, 0, 0), (0, 0, 0), (1, 1, 1)) for oid in (1, 2)]
    red, blue = selection.finalize_scene(scene_id, geometry)
    assert (red.label, blue.label) == ("red chair", "blue sofa")
    with pytest.raises(InvalidInput, match="unknown prompt list @cold"):
        selection.begin_scene(scene_id, ["@cold"], [])
    store.delete_scene(scene_id)


def test_rest_api_registers_lists_and_label_uses_them(store, probe, scene_id, tmp_path) -> None:
    write_ready_scene(store, probe, scene_id)
    app = create_app(store, LocalJobQueue(), probe, Settings(data_dir=tmp_path / "data", api_keys=""))
    with http_server(app) as url, httpx.Client(base_url=url) as http:
        created = http.post("/v1/prompt-lists", json={"name": "furniture", "labels": FURNITURE})
        assert created.status_code == 201, created.text
        assert created.json() == {"name": "furniture", "builtin": False, "labels": FURNITURE}
        assert created.headers["location"] == "/v1/prompt-lists/furniture"
        # '@' entries are expanded once, at registration, registered lists included.
        plus = http.post(
            "/v1/prompt-lists",
            json={"name": "furniture-plus", "labels": ["@furniture", " gray ", "blue sofa"]},
        )
        assert plus.status_code == 201 and plus.json()["labels"] == [*FURNITURE, "gray"]

        for body, status, code in (
            ({"name": "furniture", "labels": ["blue"]}, 409, "conflict"),
            ({"name": "probe", "labels": ["blue"]}, 409, "conflict"),
            ({"name": "Warm", "labels": ["blue"]}, 400, "invalid_input"),
            ({"name": "cool", "labels": []}, 400, "invalid_input"),
            ({"name": "cool", "labels": [" "]}, 400, "invalid_input"),
            ({"name": "cool", "labels": ["@cold"]}, 400, "invalid_input"),
            ({"name": "cool", "labels": ["x" * 2001]}, 400, "invalid_input"),
        ):
            answer = http.post("/v1/prompt-lists", json=body)
            assert (answer.status_code, answer.json()["error"]["code"]) == (status, code), (body, answer.text)
        assert (
            http.get("/v1/prompt-lists/furniture").json()["labels"] == FURNITURE
        )  # the conflict replaced nothing

        assert http.get("/v1/prompt-lists").json() == {
            "builtin": prompt_list_names(),
            "registered": ["furniture", "furniture-plus"],
        }
        probe_list = http.get("/v1/prompt-lists/probe").json()
        assert probe_list == {"name": "probe", "builtin": True, "labels": PROBE_ENTROPY_PROMPTS}
        assert http.get("/v1/prompt-lists/cold").status_code == 404

        labelled = http.post(f"/v1/scenes/{scene_id}/label", json={"labels": ["@furniture"]})
        assert labelled.status_code == 200, labelled.text
        assert {oid: item["label"] for oid, item in labelled.json().items()} == {
            "1": "red chair",
            "2": "blue sofa",
        }

        assert http.delete("/v1/prompt-lists/furniture").status_code == 204
        assert http.delete("/v1/prompt-lists/furniture").status_code == 404
        assert http.delete("/v1/prompt-lists/probe").status_code == 409
        gone = http.post(f"/v1/scenes/{scene_id}/label", json={"labels": ["@furniture"]})
        assert gone.status_code == 400 and "@furniture" in gone.json()["error"]["message"]
    store.delete_scene(scene_id)


def test_prompt_lists_need_the_api_key(tmp_path, probe) -> None:
    settings = Settings(data_dir=tmp_path / "data", api_keys="k1")
    app = create_app(LocalStore(tmp_path / "store"), LocalJobQueue(), probe, settings)
    with http_server(app) as url, httpx.Client(base_url=url) as http:
        body = {"name": "furniture", "labels": FURNITURE}
        assert http.post("/v1/prompt-lists", json=body).status_code == 401
        assert http.get("/v1/prompt-lists").status_code == 401
        assert http.post("/v1/prompt-lists", json=body, headers={"X-API-Key": "k1"}).status_code == 201


@pytest.mark.slow
def test_scene_params_name_a_registered_list(tmp_path) -> None:
    scene, archive = build_archive(tmp_path)
    system = build_embedded(Settings(data_dir=tmp_path / "data", model="probe-color"))
    try:
        with http_server(system.app) as url, OvsgClient(url) as client:
            assert (
                httpx.post(
                    f"{url}/v1/prompt-lists", json={"name": "furniture", "labels": FURNITURE}
                ).status_code
                == 201
            )
            params = {"voxel_size": 0.02, "min_segment_points": 20, "label_prompts": ["@furniture"]}
            scene_id = client.upload(archive, params=params)["id"]
            record = client.wait(scene_id, timeout=300)
            assert record["status"] == "ready", record
            objects = {o["id"]: o for o in client.objects(scene_id) if o["best_view"] is not None}
            assert {o["label"] for o in objects.values()} <= set(FURNITURE)
            xyz, _, segment = artifacts.decode_ply(client.pointcloud(scene_id))
            truth = {oid: majority_instance(scene, xyz, segment, oid) for oid in objects}
            red_chair, blue_sofa = scene.object_by_color("red").id, scene.object_by_color("blue").id
            assert {objects[o]["label"] for o, t in truth.items() if t == red_chair} == {"red chair"}
            assert {objects[o]["label"] for o, t in truth.items() if t == blue_sofa} == {"blue sofa"}

            # An unknown list is refused at upload, naming the field, and leaves no scene behind.
            before = {s["id"] for s in client.list_scenes()}
            with pytest.raises(OvsgClientError) as err:
                client.upload(archive, params={**params, "label_prompts": ["@cold"]})
            assert err.value.status == 400 and "params.label_prompts" in err.value.message
            assert "@cold" in err.value.message
            assert {s["id"] for s in client.list_scenes()} == before
    finally:
        system.close()
