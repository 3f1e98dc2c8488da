"""The one exception the client raises."""

from __future__ import annotations

import httpx


class OvsgClientError(Exception):
    """A request failed. ``status`` is the HTTP status (0 when the server could not be reached),
    ``code`` the server's machine-readable error code, ``message`` what went wrong."""

    def __init__(self, status: int, code: str, message: str):
        super().__init__(f"{status} {code}: {message}" if status else f"{code}: {message}")
        self.status = status
        self.code = code
        self.message = message

    @classmethod
    def from_response(cls, response: httpx.Response) -> OvsgClientError:
        """Read the server's ``{"error": {"code", "message"}}`` body; anything else as plain text."""
        try:
            error = response.json()["error"]
            return cls(response.status_code, str(error["code"]), str(error["message"]))
        except (ValueError, KeyError, TypeError):
            return cls(response.status_code, f"http_{response.status_code}", response.text[:500])
