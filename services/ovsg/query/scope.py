"""Which scenes and prompt lists a caller may see: its tenant's, and no others.

The tenant comes from the caller's API key (``ovsg.common.auth.KeyRing``; without keys every caller
is the default tenant). Another tenant's scene answers exactly what an unknown scene answers (404
naming the id), so ids of other tenants cannot be probed. Cross-scene search takes the caller's
scenes as a filter of the shared index (``caller_scenes``), so tenants cost no index each.
"""

from __future__ import annotations

from collections.abc import Set
from dataclasses import dataclass
from typing import TYPE_CHECKING

from ..common.errors import NotFound
from ..common.keys import DEFAULT_TENANT
from ..common.schemas import SceneRecord
from ..common.store import Store

if TYPE_CHECKING:
    from .scene_index import SceneIndex


@dataclass(frozen=True)
class Caller:
    """Who sends a request: the tenant of the API key it presented."""

    tenant: str = DEFAULT_TENANT


def not_found(scene_id: str) -> NotFound:
    """The one answer for an unknown scene and for another tenant's."""
    return NotFound(f"scene {scene_id!r} does not exist")


def check_visible(record: SceneRecord | None, scene_id: str, tenant: str | None) -> SceneRecord:
    """``record`` if it exists and belongs to ``tenant`` (None: any tenant, for internal reads)."""
    if record is None or (tenant is not None and record.tenant != tenant):
        raise not_found(scene_id)
    return record


def require_scene(store: Store, caller: Caller, scene_id: str) -> SceneRecord:
    """The caller's scene's record; NotFound for an unknown or another tenant's scene."""
    return check_visible(store.get_scene(scene_id), scene_id, caller.tenant)


def caller_scenes(caller: Caller, index: SceneIndex) -> Set[str] | None:
    """The indexed scene ids ``caller`` may search; None: every indexed scene (all are its own)."""
    return index.scenes_of(caller.tenant)
