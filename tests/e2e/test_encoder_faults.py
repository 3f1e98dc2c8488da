"""Kill an encoder replica mid-scene: the scene still completes with the same object features as
a fault-free run, no crop lost and none counted twice."""

from __future__ import annotations

import time

import numpy as np
import pytest

from .cluster import running_cluster
from .scene_checks import E2E_PARAMS, build_archive

pytestmark = [pytest.mark.slow, pytest.mark.redis]
# A real CLIP architecture so that encoding lasts long enough to kill a replica in the middle.
MODEL = "random:ViT-B-32"
PARAMS = {**E2E_PARAMS, "max_views": 3}


def _objects(cluster, scene_id: str) -> dict[int, dict]:
    return {o["id"]: o for o in cluster.client.objects(scene_id)}


def test_killing_a_replica_mid_scene_loses_and_duplicates_nothing(tmp_path) -> None:
    _, archive = build_archive(tmp_path, "replica", "zip")
    with running_cluster(tmp_path, MODEL, n_encoders=3) as cluster:
        clean_id = cluster.client.upload(archive, params=PARAMS)["id"]
        clean = cluster.client.wait(clean_id, timeout=600)
        assert clean["status"] == "ready", clean

        before = cluster.images_encoded()
        faulty_id = cluster.client.upload(archive, params=PARAMS)["id"]
        deadline = time.monotonic() + 600
        while True:  # wait until crops are flowing, then kill one replica
            rec = cluster.client.get_scene(faulty_id)
            assert rec["status"] in ("queued", "running"), rec
            if rec["stage"] == "encoding" and rec["progress"] >= 0.6:
                break
            assert time.monotonic() < deadline
            time.sleep(0.05)
        # Kill the replica that has served the most of this scene so far, read from the replicas'
        # own counters: which one round robin picked first is up to the channel.
        at_kill = cluster.images_encoded()
        served = [now - then for now, then in zip(at_kill, before, strict=True)]
        victim = int(np.argmax(served))
        assert served[victim] > 0, f"no replica has encoded a crop of this scene yet: {served}"
        cluster.encoders[victim].kill()
        faulty = cluster.client.wait(faulty_id, timeout=600)
        assert faulty["status"] == "ready", faulty

        assert faulty["stats"]["n_views"] == clean["stats"]["n_views"]
        a, b = _objects(cluster, clean_id), _objects(cluster, faulty_id)
        assert a.keys() == b.keys()
        # Every view counted exactly once: the same views per object as the fault-free run.
        assert {k: o["n_views"] for k, o in a.items()} == {k: o["n_views"] for k, o in b.items()}
        assert sum(o["n_views"] for o in b.values()) == faulty["stats"]["n_views"]
        # The same selected view and label per object, and the same ranking for a query.
        assert {k: (o["best_view"], o["label"]) for k, o in a.items()} == {
            k: (o["best_view"], o["label"]) for k, o in b.items()
        }
        for text in ["a red chair", "a lamp"]:
            ra = cluster.client.query(clean_id, text, top_k=len(a))["results"]
            rb = cluster.client.query(faulty_id, text, top_k=len(b))["results"]
            np.testing.assert_allclose([r["score"] for r in ra], [r["score"] for r in rb], atol=1e-5)
        # The store is the suite's shared test Redis: later tests rank every ready scene in it.
        for scene_id in (clean_id, faulty_id):
            cluster.client.delete_scene(scene_id)
