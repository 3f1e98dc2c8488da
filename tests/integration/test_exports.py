"""GET /v1/scenes/{id}/export in each format, loaded by the very snippets docs/exports.md shows."""

from __future__ import annotations

import os
import re
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import REPO
from tests.integration import test_graph_api as graph_api
from tests.integration.test_graph_api import ID, room_scene
from tests.integration.test_query_api import Harness, assert_error

backend, encoder, serve, api = graph_api.backend, graph_api.encoder, graph_api.serve, graph_api.api

# What these format and print does not depend on the store behind the API: test_graph_api runs both.
pytestmark = pytest.mark.parametrize("backend", ["local"], indirect=True)

DOC = REPO / "docs" / "exports.md"


def snippet(section: str) -> str:
    """The python block under the doc's ``## <section>`` heading."""
    text = DOC.read_text()
    body = text.split(f"\n## {section}\n", 1)[1]
    return re.search(r"```python\n(.*?)```", body, re.S).group(1)  # type: ignore[union-attr]


def run_snippet(section: str, workdir: Path) -> dict:
    cwd = os.getcwd()
    os.chdir(workdir)
    try:
        namespace: dict = {}
        exec(compile(snippet(section), f"docs/exports.md ({section})", "exec"), namespace)
        return namespace
    finally:
        os.chdir(cwd)


def download(api: Harness, scene_id: str, query: str, path: Path) -> None:
    response = api.http.get(f"/v1/scenes/{scene_id}/export?{query}")
    assert response.status_code == 200, response.text
    assert scene_id in response.headers["content-disposition"]
    path.write_bytes(response.content)


def test_graph_json_loads_with_the_documented_snippet(api: Harness, tmp_path: Path, capsys) -> None:
    scene_id = room_scene(api)
    download(api, scene_id, "format=json&features=true", tmp_path / "scene.graph.json")
    ns = run_snippet("graph.json", tmp_path)
    objects = api.http.get(f"/v1/scenes/{scene_id}/objects").json()
    assert list(ns["nodes"]) == [o["id"] for o in objects]
    assert ns["graph"]["edges"] == api.http.get(f"/v1/scenes/{scene_id}/graph").json()["edges"]
    assert ns["graph"]["params"]["voxel_size"] == 0.02 and "contact_m" in ns["graph"]["relation_params"]
    stored = api.app.state.query.searcher.cache.get(scene_id, None).features
    assert ns["features"].shape == stored.shape
    assert np.allclose(ns["features"], stored, atol=1e-3)  # float16
    assert "ball on table" in capsys.readouterr().out

    without = api.http.get(f"/v1/scenes/{scene_id}/export?format=json").json()
    assert "features" not in without and without["nodes"] == ns["graph"]["nodes"]


def test_npz_loads_with_the_documented_snippet(api: Harness, tmp_path: Path, capsys) -> None:
    scene_id = room_scene(api)
    download(api, scene_id, "format=npz", tmp_path / "scene.npz")
    ns = run_snippet("npz", tmp_path)
    objects = api.http.get(f"/v1/scenes/{scene_id}/objects").json()
    assert ns["ids"].tolist() == [o["id"] for o in objects]
    assert ns["labels"].tolist() == [o["label"] for o in objects]
    assert ns["features"].shape == (len(objects), 8) and ns["features"].dtype == np.float32
    assert ns["boxes"].shape == (len(objects), 2, 3)
    assert np.allclose(ns["boxes"][:, 0], [o["aabb_min"] for o in objects])
    assert "ball on table" in capsys.readouterr().out
    on = ns["scene"]["edge_relation"] == "on"
    assert (ID["ball"], ID["table"]) in set(
        zip(ns["scene"]["edge_source"][on], ns["scene"]["edge_target"][on], strict=True)
    )


def test_rrd_loads_with_the_documented_snippet(api: Harness, tmp_path: Path) -> None:
    pytest.importorskip("rerun")
    scene_id = room_scene(api)
    download(api, scene_id, "format=rrd", tmp_path / "scene.rrd")
    ns = run_snippet("rrd (rerun)", tmp_path)
    assert {"/world", "/world/points", "/world/objects", "/world/edges"} <= set(ns["entities"])
    points = [c for c in ns["chunks"] if c.entity_path == "/world/points"]
    assert sum(c.num_rows for c in points) >= 1
    columns = {name for c in points for name in c.to_record_batch().schema.names}
    assert any("Points3D:positions" in name for name in columns), columns
    assert any("Points3D:class_ids" in name for name in columns), columns


def test_rrd_without_rerun_says_which_extra_to_install(api: Harness, monkeypatch) -> None:
    """The query role's own dependency set has no rerun-sdk (0.5 GB): json and npz still work."""
    scene_id = room_scene(api)
    monkeypatch.setitem(sys.modules, "rerun", None)  # `import rerun` now raises ImportError
    response = api.http.get(f"/v1/scenes/{scene_id}/export?format=rrd")
    assert_error(response, 503, "unavailable", "ovsg[export]")
    assert api.http.get(f"/v1/scenes/{scene_id}/export?format=npz").status_code == 200


def test_export_errors(api: Harness) -> None:
    scene_id = room_scene(api)
    assert_error(api.http.get(f"/v1/scenes/{scene_id}/export?format=ply"), 400, "invalid_input", "format")
    assert_error(api.http.get(f"/v1/scenes/{uuid.uuid4().hex}/export"), 404, "not_found")
    old = room_scene(api, with_graph=False)
    assert_error(api.http.get(f"/v1/scenes/{old}/export?format=npz"), 409, "conflict", "without a graph")
