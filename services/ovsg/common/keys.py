"""The one place Redis keys are built.

Every per-scene key carries the scene id in a hash tag (``{scene_id}``) so that a Redis Cluster
puts all keys of one scene in one slot and shards scenes across nodes.
"""

from __future__ import annotations

import re

from .errors import InvalidInput

PREFIX = "ovsg"
SCENES_INDEX = f"{PREFIX}:scenes"  # sorted set: scene id -> created_at
JOBS_STREAM = f"{PREFIX}:jobs"
JOBS_GROUP = "ingestion"
PROMPT_LISTS = f"{PREFIX}:prompt-lists"  # hash: the default tenant's prompt list name -> JSON labels
SCENE_CHANGES = f"{PREFIX}:scene-changes"  # pub/sub channel: the id of every scene written or deleted

DEFAULT_TENANT = "default"  # the tenant of bare API keys, and of every caller when no keys are set

_TENANT = re.compile(r"^[a-z0-9][a-z0-9_-]{0,63}$")
_SCENE_ID = re.compile(r"^[a-z0-9][a-z0-9_-]{0,63}$")
_ARTIFACT = re.compile(r"^[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)?$")
_PROMPT_LIST_NAME = re.compile(r"^[a-z0-9][a-z0-9_.-]{0,63}$")


def check_scene_id(scene_id: str) -> str:
    if not _SCENE_ID.match(scene_id):
        raise InvalidInput(f"invalid scene id {scene_id!r}: lower-case letters, digits, '-' and '_' only")
    return scene_id


def check_tenant(tenant: str) -> str:
    """A tenant name (the part of an OVSG_API_KEYS entry before ':'); also a folder name."""
    if not _TENANT.match(tenant):
        raise InvalidInput(f"invalid tenant {tenant!r}: up to 64 lower-case letters, digits, '-' and '_'")
    return tenant


def check_artifact_name(name: str) -> str:
    if not _ARTIFACT.match(name) or ".." in name:
        raise InvalidInput(f"invalid artifact name {name!r}")
    return name


def check_prompt_list_name(name: str) -> str:
    """A registered prompt list's name (what follows '@'); also a file name in a LocalStore."""
    if not _PROMPT_LIST_NAME.match(name) or ".." in name:
        raise InvalidInput(
            f"invalid prompt list name {name!r}: up to 64 lower-case letters, digits, '_', '-' and '.'"
        )
    return name


def scene_record(scene_id: str) -> str:
    return f"{PREFIX}:scene:{{{check_scene_id(scene_id)}}}:record"


def scene_artifact(scene_id: str, name: str) -> str:
    return f"{PREFIX}:scene:{{{check_scene_id(scene_id)}}}:artifact:{check_artifact_name(name)}"


def scene_artifact_index(scene_id: str) -> str:
    return f"{PREFIX}:scene:{{{check_scene_id(scene_id)}}}:artifacts"


def prompt_lists(tenant: str) -> str:
    """Hash: a tenant's registered prompt list name -> JSON array of labels (the default tenant
    keeps the key lists had before tenants existed)."""
    return PROMPT_LISTS if tenant == DEFAULT_TENANT else f"{PROMPT_LISTS}:{check_tenant(tenant)}"


def text_embedding_cache(model: str) -> str:
    """Hash text -> float32 bytes, one per model (the model name is the hash tag)."""
    return f"{PREFIX}:textcache:{{{model}}}"


# --- live scenes (ovsg.common.frames) ----------------------------------------------------------------
LIVE_JOBS_STREAM = f"{PREFIX}:live-jobs"  # one job per live scene, held by the worker mapping it
LIVE_JOBS_GROUP = "live"


def live_meta(scene_id: str) -> str:
    """Hash: ``setup`` (camera JSON), ``received`` (frames accepted), ``finished`` ("1" once asked)."""
    return f"{PREFIX}:scene:{{{check_scene_id(scene_id)}}}:live"


def live_frames(scene_id: str) -> str:
    """Stream of the scene's frames in arrival order, then one end marker."""
    return f"{PREFIX}:scene:{{{check_scene_id(scene_id)}}}:frames"
