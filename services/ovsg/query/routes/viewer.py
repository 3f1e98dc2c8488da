"""/viewer: the scene viewer, a static page (three.js, bundled into ``viewer_static``) that talks to
this same API. No CDN: everything it loads comes from here. Built from ``viewer/`` (``make viewer``)."""

from __future__ import annotations

from importlib import resources

from fastapi import APIRouter
from fastapi.responses import FileResponse, RedirectResponse, Response

from ...common.errors import NotFound

router = APIRouter(tags=["viewer"], include_in_schema=False)

STATIC = resources.files("ovsg.query") / "viewer_static"
_MEDIA_TYPES = {".js": "text/javascript", ".css": "text/css", ".html": "text/html"}


def _file(name: str) -> Response:
    path = STATIC / name
    suffix = "." + name.rsplit(".", 1)[-1]
    if "/" in name or suffix not in _MEDIA_TYPES or not path.is_file():
        raise NotFound(f"no viewer file {name!r}")
    return FileResponse(str(path), media_type=_MEDIA_TYPES[suffix], headers={"Cache-Control": "no-cache"})


@router.get("/viewer")
def viewer_page() -> Response:
    """The page; ``?scene=ID`` opens that scene."""
    return _file("index.html")


@router.get("/viewer/")
def viewer_slash() -> Response:
    return RedirectResponse("/viewer")


@router.get("/viewer/{name}")
def viewer_asset(name: str) -> Response:
    return _file(name)
