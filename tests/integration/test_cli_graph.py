"""The everyday CLI against a real server: relational, image and JSON queries, exports, scenes and
prompt lists (``ovsg ask|export|scenes|prompt-lists``)."""

from __future__ import annotations

import json
import uuid
from pathlib import Path

import numpy as np
import pytest

from ovsg.cli import build_parser
from tests.integration import test_graph_api as graph_api
from tests.integration.test_graph_api import COLOUR, ID, png, room_scene
from tests.integration.test_query_api import Harness

backend, encoder, serve, api = graph_api.backend, graph_api.encoder, graph_api.serve, graph_api.api


# What these format and print does not depend on the store behind the API: test_graph_api runs both.
pytestmark = pytest.mark.parametrize("backend", ["local"], indirect=True)


def run(api: Harness, *argv: str) -> int:
    args = build_parser().parse_args([*argv, "--server", api.url])
    return args.func(args)


def test_ask_relational_image_and_json(api: Harness, tmp_path: Path, capsys) -> None:
    scene_id = room_scene(api)
    assert run(api, "ask", scene_id, "red --on green") == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split()[-1] == "relation" and len(lines) == 2
    assert lines[1].split()[:3] == ["1", str(ID["ball"]), "ball"] and f"on table #{ID['table']}" in lines[1]

    assert run(api, "ask", scene_id, "magenta", "--inside", "cyan", "--json") == 0
    answer = json.loads(capsys.readouterr().out)
    assert [r["id"] for r in answer["results"]] == [ID["cube"]] and answer["results"][0]["anchor"][
        "id"
    ] == ID["bin"]

    picture = tmp_path / "blue.png"
    picture.write_bytes(png(COLOUR["box"]))
    assert run(api, "ask", scene_id, "--image", str(picture), "--top-k", "1") == 0
    assert capsys.readouterr().out.splitlines()[1].split()[1] == str(ID["box"])


def test_export_writes_each_format(api: Harness, tmp_path: Path, capsys) -> None:
    scene_id = room_scene(api)
    out = tmp_path / "g.json"
    assert run(api, "export", scene_id, "--format", "json", "--features", "--out", str(out)) == 0
    assert capsys.readouterr().out.strip() == str(out)
    graph = json.loads(out.read_text())
    assert len(graph["nodes"]) == len(ID) and graph["features"]["shape"] == [len(ID), 8]
    assert run(api, "export", scene_id, "--format", "npz", "--out", str(tmp_path / "s.npz")) == 0
    assert np.load(tmp_path / "s.npz")["object_ids"].tolist() == sorted(ID.values())


def test_scenes_ls_show_rm(api: Harness, capsys) -> None:
    scene_id = room_scene(api)
    assert run(api, "scenes", "ls") == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split() == ["id", "name", "status", "progress", "objects", "created"]
    assert any(line.split()[:4] == [scene_id, "tabletop", "ready", "100%"] for line in table[1:])
    assert run(api, "scenes", "ls", "--json") == 0
    assert scene_id in {s["id"] for s in json.loads(capsys.readouterr().out)}
    assert run(api, "scenes", "show", scene_id) == 0
    assert json.loads(capsys.readouterr().out)["name"] == "tabletop"
    assert run(api, "scenes", "rm", scene_id) == 0
    assert capsys.readouterr().out.strip() == f"removed {scene_id}"
    assert api.store.get_scene(scene_id) is None
    assert run(api, "scenes", "show", scene_id) == 1
    assert "404 not_found" in capsys.readouterr().err


def test_prompt_lists_ls_add_show_rm(api: Harness, tmp_path: Path, capsys) -> None:
    name = f"kitchen-{uuid.uuid4().hex[:8]}"
    labels = tmp_path / "labels.txt"
    labels.write_text("mug\nkettle\n\n")
    assert run(api, "prompt-lists", "add", name, "toaster", "--file", str(labels)) == 0
    assert capsys.readouterr().out.strip() == f"@{name}: 3 labels"
    assert run(api, "prompt-lists", "ls") == 0
    listed = capsys.readouterr().out.splitlines()
    assert "@probe  (built-in)" in listed and f"@{name}" in listed
    assert run(api, "prompt-lists", "show", name) == 0
    assert capsys.readouterr().out.split() == ["toaster", "mug", "kettle"]
    assert run(api, "prompt-lists", "add", name, "again") == 1
    assert "409 conflict" in capsys.readouterr().err
    assert run(api, "prompt-lists", "rm", name) == 0
    assert run(api, "prompt-lists", "add", name) == 2  # no labels
