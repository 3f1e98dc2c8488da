"""RGB-D dataset loaders, one module per input layout; ``open_dataset`` picks the layout.

See docs/input-layouts.md for what each layout contains and what is rejected.
"""

from __future__ import annotations

from pathlib import Path

from ovsg.common.errors import InvalidInput

from .base import Frame, RGBDDataset
from .replica import ReplicaDataset
from .scannet import ScanNetDataset
from .scannetpp import ScanNetPPIphoneDataset
from .sevenscenes import SevenScenesDataset
from .tum import TumDataset

# Detection order; the layouts' marker files do not overlap, the order only makes the choice stable.
LAYOUTS: tuple[type[RGBDDataset], ...] = (
    ReplicaDataset,
    SevenScenesDataset,
    ScanNetDataset,
    TumDataset,
    ScanNetPPIphoneDataset,
)


def _known() -> str:
    return "; ".join(f"{cls.format}: {cls.needs}" for cls in LAYOUTS)


def detect_format(root: Path) -> str | None:
    """The first layout whose markers ``root`` has, or None."""
    return next((cls.format for cls in LAYOUTS if cls.detect(root)), None)


def open_dataset(root: Path, format: str | None = None) -> RGBDDataset:
    """Open ``root`` as ``format``, or as the layout it is detected as when ``format`` is None."""
    root = Path(root)
    by_name = {cls.format: cls for cls in LAYOUTS}
    if format is not None and format not in by_name:
        raise InvalidInput(f"unknown format {format!r}; known formats: {', '.join(by_name)}")
    detected = detect_format(root)
    if format is None:
        if detected is None:
            raise InvalidInput(f"unknown dataset layout; known layouts are {_known()}")
        return by_name[detected](root)
    cls = by_name[format]
    if not cls.detect(root):
        looks_like = f"; it looks like {detected!r}" if detected else ""
        raise InvalidInput(f"dataset is not in the {format!r} layout (needs {cls.needs}){looks_like}")
    return cls(root)


__all__ = [
    "LAYOUTS",
    "Frame",
    "RGBDDataset",
    "ReplicaDataset",
    "ScanNetDataset",
    "ScanNetPPIphoneDataset",
    "SevenScenesDataset",
    "TumDataset",
    "detect_format",
    "open_dataset",
]
