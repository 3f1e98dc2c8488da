"""Client of the ovsg REST API: ``OvsgClient`` and its one exception, ``OvsgClientError``."""

from .client import DEFAULT_BASE_URL, OvsgClient
from .errors import OvsgClientError
from .live import LiveFrame, LiveScene

__all__ = ["DEFAULT_BASE_URL", "LiveFrame", "LiveScene", "OvsgClient", "OvsgClientError"]
__version__ = "0.1.0"
