"""API key entries (tenant:key, bare keys, the file form) and the service token check."""

from __future__ import annotations

import pytest

from ovsg.common.auth import WRONG_API_KEY, KeyRing, check_token, parse_key_entries
from ovsg.common.errors import InvalidInput, Unauthorized


def test_entries_name_their_tenant_and_bare_keys_are_the_default_tenant() -> None:
    assert parse_key_entries(" acme:k1, k2 ,globex:k:with:colons,", "test") == {
        "k1": "acme",
        "k2": "default",
        "k:with:colons": "globex",
    }


def test_the_file_form_adds_one_entry_per_line(tmp_path) -> None:
    keys = tmp_path / "keys"
    keys.write_text("# tenants of the lab\nacme:k1\n\n  globex:k3  \nk4\n")
    ring = KeyRing.load("acme:k1,k2", keys)
    assert [ring.tenant(k) for k in ("k1", "k2", "k3", "k4")] == ["acme", "default", "globex", "default"]
    assert ring.tenants == {"acme", "default", "globex"}
    for wrong in (None, "", "k5", "k1 "):
        with pytest.raises(Unauthorized) as err:
            ring.tenant(wrong)
        assert err.value.message == WRONG_API_KEY


def test_no_keys_means_everyone_is_the_default_tenant() -> None:
    ring = KeyRing.load("", None)
    assert not ring.enabled and ring.tenant(None) == ring.tenant("anything") == "default"


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("Acme:k1", "invalid tenant 'Acme'"),
        ("acme:", "no key"),
        ("acme:k1,globex:k1", "two tenants"),
        ("../x:k1", "invalid tenant"),
    ],
)
def test_bad_entries_are_refused_at_start(text: str, words: str) -> None:
    with pytest.raises(InvalidInput, match=words):
        KeyRing.load(text, None)


def test_a_missing_key_file_names_itself(tmp_path) -> None:
    with pytest.raises(InvalidInput, match="OVSG_API_KEYS_FILE .*missing"):
        KeyRing.load("", tmp_path / "missing")


def test_service_token() -> None:
    check_token("t0k", "t0k")
    for wrong in (None, "", "t0", "t0k0"):
        with pytest.raises(Unauthorized, match="internal service token"):
            check_token(wrong, "t0k")
