"""Who may call: API keys with their tenants (public REST and gRPC Query) and the service token the
internal gRPC services (encoder, selection) require.

``OVSG_API_KEYS`` and the lines of ``OVSG_API_KEYS_FILE`` hold entries ``tenant:key`` (a bare
``key`` belongs to the default tenant), separated by commas or newlines; ``#`` starts a comment
line in the file. A key is looked up by its SHA-256 digest, so neither the lookup's time nor a
dict comparison depends on how much of a key a caller guessed right.
"""

from __future__ import annotations

import hashlib
import hmac
from collections.abc import Iterable, Mapping
from pathlib import Path

from .errors import InvalidInput, Unauthorized
from .keys import DEFAULT_TENANT, check_tenant

API_KEY_HEADER = "X-API-Key"
API_KEY_METADATA = API_KEY_HEADER.lower()  # gRPC metadata keys are lower case
INTERNAL_TOKEN_METADATA = "x-ovsg-internal-token"
# One message for REST (401) and gRPC (UNAUTHENTICATED).
WRONG_API_KEY = f"missing or wrong {API_KEY_HEADER} header (gRPC: {API_KEY_METADATA} metadata)"
WRONG_INTERNAL_TOKEN = (
    f"missing or wrong internal service token ({INTERNAL_TOKEN_METADATA} metadata, OVSG_INTERNAL_TOKEN)"
)


def _digest(key: str) -> bytes:
    return hashlib.sha256(key.encode("utf-8", "surrogateescape")).digest()


def parse_key_entries(text: str, source: str) -> dict[str, str]:
    """key -> tenant of every entry in ``text`` (``source`` names it in errors)."""
    entries: dict[str, str] = {}
    for raw in text.replace(",", "\n").splitlines():
        entry = raw.strip()
        if not entry or entry.startswith("#"):
            continue
        tenant, sep, key = entry.partition(":")
        if not sep:
            tenant, key = DEFAULT_TENANT, entry
        tenant, key = tenant.strip(), key.strip()
        if not key:
            raise InvalidInput(f"{source}: entry {entry!r} has no key after the tenant")
        try:
            check_tenant(tenant)
        except InvalidInput as e:
            raise InvalidInput(f"{source}: {e.message}") from e
        if entries.get(key, tenant) != tenant:
            raise InvalidInput(f"{source}: one key is given to two tenants ({entries[key]}, {tenant})")
        entries[key] = tenant
    return entries


class KeyRing:
    """The API keys a server accepts and the tenant of each; empty: no authentication, every
    caller is the default tenant."""

    def __init__(self, entries: Mapping[str, str]):
        self._tenants = {_digest(key): tenant for key, tenant in entries.items()}

    @classmethod
    def load(cls, api_keys: str, api_keys_file: Path | None) -> KeyRing:
        entries = parse_key_entries(api_keys, "OVSG_API_KEYS")
        if api_keys_file is not None:
            try:
                text = Path(api_keys_file).read_text()
            except OSError as e:
                raise InvalidInput(f"OVSG_API_KEYS_FILE {api_keys_file}: {e.strerror}") from e
            for key, tenant in parse_key_entries(text, f"OVSG_API_KEYS_FILE {api_keys_file}").items():
                if entries.get(key, tenant) != tenant:
                    raise InvalidInput("a key is given to two tenants by OVSG_API_KEYS and its file")
                entries[key] = tenant
        return cls(entries)

    @property
    def enabled(self) -> bool:
        return bool(self._tenants)

    @property
    def tenants(self) -> frozenset[str]:
        return frozenset(self._tenants.values())

    def tenant(self, key: str | None) -> str:
        """The tenant of ``key``; Unauthorized when keys are set and ``key`` is not one of them."""
        if not self._tenants:
            return DEFAULT_TENANT
        tenant = self._tenants.get(_digest(key)) if key else None
        if tenant is None:
            raise Unauthorized(WRONG_API_KEY)
        return tenant


def check_token(sent: str | None, token: str) -> None:
    """Unauthorized unless ``sent`` is ``token`` (compared in constant time)."""
    if not hmac.compare_digest(_digest(sent or ""), _digest(token)):
        raise Unauthorized(WRONG_INTERNAL_TOKEN)


def metadata_value(metadata: Iterable[tuple[str, str | bytes]] | None, key: str) -> str | None:
    """The first value of ``key`` in gRPC invocation metadata."""
    for name, value in metadata or ():
        if name == key:
            return value.decode(errors="replace") if isinstance(value, bytes) else value
    return None
