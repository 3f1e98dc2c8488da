"""Which scenes a caller may search across: the one decision the tenancy work (issue 10) hooks.

Today every caller sees every scene. With tenants, ``caller_scenes`` returns the ids of the
caller's tenant's scenes; the cross-scene index takes them as a filter (a bitmap over the scenes'
id ranges, checked before any distance is computed), so the filter costs no index per tenant.
"""

from __future__ import annotations

from collections.abc import Set
from dataclasses import dataclass


@dataclass(frozen=True)
class Caller:
    """Who sends a query: the REST API key it presented (gRPC calls come from inside the deployment)."""

    api_key: str | None = None


def caller_scenes(caller: Caller) -> Set[str] | None:
    """The scene ids ``caller`` may search; None: every scene (no tenants yet)."""
    return None
