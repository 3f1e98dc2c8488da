"""`ovsg eval` against a real embedded server that ingested the synthetic room with probe-color, and
`ovsg study` on the same room, in process.

The probe model only knows colours, so the ground truth names each coloured object by its colour
(the room's yellow bed is class "yellow"); floor, walls and ceiling keep their classes, which
probe text cannot describe: they are what the protocols treat differently.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from ovsg.common.settings import Settings
from ovsg.evaluation import cli as evaluation_cli
from ovsg.wiring import build_embedded
from ovsg_client import OvsgClient
from tests.servers import http_server
from tests.synthetic import PROBE_COLORS, make_archive, make_room_scene, write_replica, write_replica_habitat

from .scene_checks import E2E_PARAMS

pytestmark = pytest.mark.slow

COLOURS = list(PROBE_COLORS)
BACKGROUND = {"floor", "wall", "ceiling"}
LABELS = ",".join([*COLOURS, "gray"])  # the probe's own list: gray is its "no colour"
PROTOCOLS = ("paper", "conceptgraphs", "hovsg")


def run_cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    evaluation_cli.register(parser.add_subparsers())
    args = parser.parse_args(argv)
    return args.func(args)


def colour_habitat(scene, out_dir: Path, background: str | None = None) -> Path:  # type: ignore[no-untyped-def]
    """The room's habitat ground truth with coloured objects' classes renamed to their colour;
    floor, walls and ceiling renamed to ``background`` when given."""
    habitat = write_replica_habitat(scene, out_dir)
    info = json.loads((habitat / "info_semantic.json").read_text())
    colour = {o.class_name: o.color_name for o in scene.objects}
    for c in info["classes"]:
        c["name"] = colour[c["name"]] or background or c["name"]
    (habitat / "info_semantic.json").write_text(json.dumps(info))
    return habitat


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("room")
    scene = make_room_scene(n_frames=24, width=160, height=120, seed=0)
    folder = write_replica(scene, tmp / "room")
    return scene, folder, make_archive(folder, tmp / "room.zip")


@pytest.fixture(scope="module")
def served_room(room, tmp_path_factory):
    """(server URL, scene id) of the room ingested by the app `ovsg serve` runs, served by uvicorn
    on a free port."""
    _, _, archive = room
    data_dir = tmp_path_factory.mktemp("serve") / "data"
    system = build_embedded(Settings(data_dir=data_dir, model="probe-color"))
    try:
        with http_server(system.app) as url, OvsgClient(url) as client:
            scene_id = client.upload(archive, params=E2E_PARAMS)["id"]
            record = client.wait(scene_id, timeout=300)
            assert record["status"] == "ready", record
            yield url, scene_id
    finally:
        system.close()


def evaluate(served_room, habitat: Path, protocol: str, out: Path) -> dict:
    url, scene_id = served_room
    argv = ["eval", scene_id, "--server", url, "--gt", str(habitat), "--labels", LABELS]
    assert run_cli([*argv, "--protocol", protocol, "--json", str(out)]) == 0
    return json.loads(out.read_text())


def test_eval_protocols_on_the_served_room(room, served_room, tmp_path) -> None:
    habitat = colour_habitat(room[0], tmp_path)
    paper, cg, hovsg = (evaluate(served_room, habitat, p, tmp_path / f"{p}.json") for p in PROTOCOLS)
    for protocol, scores in zip(PROTOCOLS, (paper, cg, hovsg), strict=True):
        assert scores["protocol"] == protocol and scores["n_labels"] == len(COLOURS) + 1
        assert all(0.0 <= scores[m] <= 1.0 for m in ("miou", "fmiou", "macc")), scores
        iou = {c["name"]: c["iou"] for c in scores["classes"]}
        # Measured 0.52-0.81: a coloured object's misses are its ground-truth vertices whose nearest
        # fused point region growing left unassigned (edges), not wrong colours.
        assert all(iou[colour] > 0.5 for colour in COLOURS), (protocol, iou)

    def names(scores: dict) -> set[str]:
        return {c["name"] for c in scores["classes"]}

    # paper: every class counts, background included; probe labels call walls "gray", so the
    # background classes and "gray" all score 0 and weigh heavily in F-mIOU.
    assert names(paper) == {*COLOURS, *BACKGROUND, "gray"}
    assert all(c["iou"] == 0.0 for c in paper["classes"] if c["name"] in {*BACKGROUND, "gray"})
    # conceptgraphs: background ignored and only ground-truth classes averaged: the six colours,
    # each predicted with no false positive from another colour.
    assert names(cg) == set(COLOURS)
    assert cg["macc"] == pytest.approx(1.0) and cg["miou"] > paper["miou"]
    assert cg["miou"] == pytest.approx(sum(c["iou"] for c in cg["classes"]) / len(COLOURS))
    # hovsg: background ignored too, but a predicted class that is not in the ground truth counts.
    assert set(COLOURS) <= names(hovsg) <= {*COLOURS, "gray"}
    assert cg["n_points"] == hovsg["n_points"] < paper["n_points"]


def coloured_accuracy(run: dict, strategy: str) -> float:
    coloured = [o for o in run["objects"] if o["gt_class"] in COLOURS]
    assert coloured, run
    return sum(o["labels"][strategy] == o["gt_class"] for o in coloured) / len(coloured)


def test_study_on_the_room(room, tmp_path, capsys) -> None:
    scene, folder, archive = room
    habitat = colour_habitat(scene, tmp_path, background="gray")
    out = tmp_path / "study.json"
    argv = ["study", str(archive), "--gt", str(habitat), "--model", "probe-color"]
    params = json.dumps(E2E_PARAMS)
    assert run_cli([*argv, "--params", params, "--crop-scales", "1.0,1.5", "--json", str(out)]) == 0
    table = capsys.readouterr().out
    assert "per-view accuracy (Study 1)" in table and "crop 1.5" in table
    study = json.loads(out.read_text())
    assert study["segments"] == "region-growing" and study["labels"] == [*COLOURS, "gray"]
    assert [r["crop_scale"] for r in study["runs"]] == [1.0, 1.5]
    # On the mesh, a point is at most half a 4 cm cell's diagonal (2.8 cm) from a vertex.
    assert study["stats"]["median_gt_distance_m"] < 0.03
    for run in study["runs"]:
        # Measured: per-view 99.1-99.6 %, upper bound 100 %, min entropy 99.2-100 % of ~130 objects.
        assert run["n_objects"] > 100 and run["n_views"] > 1000
        assert run["upper_bound"] == 1.0 and run["strategies"]["min_entropy"] > 0.95
        assert run["view_accuracy"] > 0.95
        assert coloured_accuracy(run, "min_entropy") > 0.95
        assert {o["gt_class"] for o in run["objects"]} >= set(COLOURS)

    # The paper's setting: the ground-truth objects themselves; every coloured object is right.
    argv = ["study", str(folder), "--gt", str(habitat), "--model", "probe-color", "--segments", "gt"]
    assert run_cli([*argv, "--params", params, "--json", str(out)]) == 0
    (run,) = json.loads(out.read_text())["runs"]
    coloured = {o["gt_class"]: o for o in run["objects"] if o["gt_class"] in COLOURS}
    assert set(coloured) == set(COLOURS)
    assert all(
        o["labels"]["min_entropy"] == colour and o["any_view_correct"] for colour, o in coloured.items()
    )
    assert run["upper_bound"] == 1.0
