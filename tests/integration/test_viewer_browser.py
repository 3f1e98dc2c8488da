"""The viewer in a real headless Chromium (Debian's, driven by Playwright): open a ready synthetic
scene, type a colour, and the first result is the REST API's top hit; screenshots go to tmp_path.

Also with API keys on: the page asks for the key once and sends it on every call (fetch, and the
Server-Sent Events read through fetch streaming).
"""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest

from ovsg.common import artifacts
from tests.integration import test_graph_api as graph_api
from tests.integration.test_graph_api import ID, room_scene
from tests.integration.test_query_api import Harness

backend, encoder, serve = graph_api.backend, graph_api.encoder, graph_api.serve

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    playwright = pytest.importorskip("playwright.sync_api")
    if shutil.which(CHROMIUM) is None:
        pytest.fail(f"{CHROMIUM} not found: apt-get install -y chromium (make system-deps does)")
    with playwright.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield browser
        browser.close()


# The page does not care which store is behind the API: test_graph_api runs both.
pytestmark = pytest.mark.parametrize("backend", ["local"], indirect=True)


def open_page(browser, url: str, console: list[str]):
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    page.on("console", lambda m: console.append(f"{m.type}: {m.text}"))
    page.on("pageerror", lambda e: console.append(f"pageerror: {e}"))
    page.goto(url)
    return page


def search(page, text: str) -> list[int]:
    page.fill("#query", text)
    page.press("#query", "Enter")
    page.wait_for_selector(f"#results[data-query='{text}'] li[data-object-id]", timeout=15_000)
    return [
        int(v)
        for v in page.eval_on_selector_all(
            "#results li[data-object-id]", "els => els.map(e => e.dataset.objectId)"
        )
    ]


def test_viewer_search_shows_the_rest_top_hit_first(serve, browser, tmp_path: Path) -> None:
    api: Harness = serve()
    scene_id = room_scene(api)
    console: list[str] = []
    page = open_page(browser, f"{api.url}/viewer?scene={scene_id}", console)
    page.wait_for_selector("body[data-state='ready']", timeout=30_000)
    assert (
        page.locator(f"#scene-list li[data-scene-id='{scene_id}']").get_attribute("class").startswith("ready")
    )
    assert "objects" in page.inner_text("#status"), console

    for colour, name in (("red", "ball"), ("blue", "box")):
        ranked = search(page, colour)
        rest = api.http.post(f"/v1/scenes/{scene_id}/query", json={"text": colour, "top_k": 10}).json()[
            "results"
        ]
        assert ranked == [r["id"] for r in rest], console
        assert ranked[0] == ID[name]
    page.check("#show-edges")
    page.wait_for_selector("#legend span", timeout=10_000)
    assert "on" in page.inner_text("#legend")
    page.screenshot(path=str(tmp_path / "viewer.png"))
    assert (tmp_path / "viewer.png").stat().st_size > 10_000
    assert not [line for line in console if line.startswith(("error", "pageerror"))], console
    page.close()


def test_viewer_with_api_keys_asks_once_and_sends_the_key(serve, browser, tmp_path: Path) -> None:
    api: Harness = serve(api_keys="secret-1")
    api.http.headers["X-API-Key"] = "secret-1"
    scene_id = room_scene(api)
    console: list[str] = []
    page = open_page(browser, f"{api.url}/viewer?scene={scene_id}", console)
    page.wait_for_selector("#key-dialog[open]", timeout=15_000)
    page.fill("#key-input", "secret-1")
    page.click("#key-save")
    page.wait_for_selector("body[data-state='ready']", timeout=30_000)
    assert search(page, "magenta")[0] == ID["cube"]
    assert page.evaluate("localStorage.getItem('ovsg.apiKey')") == "secret-1"
    page.screenshot(path=str(tmp_path / "viewer-key.png"))
    page.close()


def test_viewer_shows_labels_as_text_not_html(serve, browser) -> None:
    """Labels come from users' prompt lists: one that looks like HTML stays text."""
    api: Harness = serve()
    scene_id = room_scene(api)
    objects = artifacts.decode_objects(api.store.get_artifact(scene_id, artifacts.OBJECTS))
    hostile = '<img src=x onerror="window.pwned=1">ball'
    objects = [o.model_copy(update={"label": hostile}) if o.id == ID["ball"] else o for o in objects]
    api.store.put_artifacts(scene_id, {artifacts.OBJECTS: artifacts.encode_objects(objects)})
    api.store.update_scene(scene_id, progress=1.0)  # a new updated_at: the cache reloads
    console: list[str] = []
    page = open_page(browser, f"{api.url}/viewer?scene={scene_id}", console)
    page.wait_for_selector("body[data-state='ready']", timeout=30_000)
    assert search(page, "red")[0] == ID["ball"]
    first = page.locator("#results li[data-object-id]").first
    assert hostile in first.inner_text()
    assert first.locator("img").count() == 0 and page.evaluate("window.pwned") is None
    page.close()
