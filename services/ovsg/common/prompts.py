"""Prompt lists: the entropy prompt list (prior for view selection) and the label prompt list.

The paper uses the Replica class list as its entropy prompt list and the 351 labels of its
supplement table "Evaluation prompt list grouped into broader item categories" for labelling
(``prompt_lists/paper_eval_categories.json``, parsed from that table). Named lists can be referred
to as ``"@name"`` wherever a prompt list is accepted (see :func:`resolve_prompts`): the built-in
lists here, and lists users registered in the store (``POST /v1/prompt-lists``), which callers
pass in as a ``lookup``.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from .errors import InvalidInput

PROBE_MODEL = "probe-color"
_PROMPT_LIST_DIR = Path(__file__).with_name("prompt_lists")

REPLICA_CLASSES: list[str] = [
    "backpack", "base-cabinet", "basket", "bathtub", "beam", "beanbag", "bed", "bench", "bike", "bin",
    "blanket", "blinds", "book", "bottle", "box", "bowl", "camera", "cabinet", "candle", "chair",
    "chopping-board", "clock", "cloth", "clothing", "coaster", "comforter", "computer-keyboard", "cup",
    "cushion", "curtain", "ceiling", "cooktop", "countertop", "desk", "desk-organizer", "desktop-computer",
    "door", "exercise-ball", "faucet", "floor", "handbag", "hair-dryer", "handrail", "indoor-plant",
    "knife-block", "kitchen-utensil", "lamp", "laptop", "major-appliance", "mat", "microwave", "monitor",
    "mouse", "nightstand", "pan", "panel", "paper-towel", "phone", "picture", "pillar", "pillow", "pipe",
    "plant-stand", "plate", "pot", "rack", "refrigerator", "remote-control", "scarf", "sculpture", "shelf",
    "shoe", "shower-stall", "sink", "small-appliance", "sofa", "stair", "stool", "switch", "table",
    "table-runner", "tablet", "tissue-paper", "toilet", "toothbrush", "towel", "tv-screen", "tv-stand",
    "umbrella", "utensil-holder", "vase", "vent", "wall", "wall-cabinet", "wall-plug", "wardrobe", "window",
    "rug", "logo", "bag", "set-of-clothing",
]  # fmt: skip

# The Replica classes present in room0-2 and office0-4: the paper's entropy prompt list.
REPLICA_EVAL51: list[str] = [
    "basket", "bed", "bench", "bin", "blanket", "blinds", "book", "bottle", "box", "bowl", "camera",
    "cabinet", "candle", "chair", "clock", "cloth", "comforter", "cushion", "ceiling", "desk",
    "desk-organizer", "door", "floor", "indoor-plant", "lamp", "monitor", "nightstand", "panel", "picture",
    "pillar", "pillow", "pipe", "plant-stand", "plate", "pot", "sculpture", "shelf", "sofa", "stool",
    "switch", "table", "tablet", "tissue-paper", "tv-screen", "tv-stand", "vase", "vent", "wall",
    "wall-plug", "window", "rug",
]  # fmt: skip

# The probe model's bins as words (ARCHITECTURE.md, "Probe model"); gray stands for "none".
PROBE_ENTROPY_PROMPTS: list[str] = ["red", "yellow", "green", "cyan", "blue", "magenta", "gray"]
PROBE_LABEL_PROMPTS: list[str] = list(PROBE_ENTROPY_PROMPTS)

DEFAULT_TEMPLATE = "{}"

# A registered list by name (``Store.get_prompt_list``): its labels, or None when unknown.
PromptListLookup = Callable[[str], "list[str] | None"]


@dataclass(frozen=True)
class LabelPrompt:
    label: str
    category: str


def dedupe(labels: Iterable[str]) -> list[str]:
    """Strip, drop empty entries and repeats, keep the first occurrence's position."""
    return list(dict.fromkeys(s.strip() for s in labels if s and s.strip()))


@cache
def paper_label_prompts() -> tuple[LabelPrompt, ...]:
    """The paper's evaluation labels with their category, deduplicated (first category wins)."""
    table = json.loads((_PROMPT_LIST_DIR / "paper_eval_categories.json").read_text())["categories"]
    seen: dict[str, LabelPrompt] = {}
    for category, labels in table.items():
        for label in labels:
            seen.setdefault(label.strip(), LabelPrompt(label.strip(), category))
    return tuple(seen.values())


def paper_eval_labels() -> list[str]:
    return [p.label for p in paper_label_prompts()]


def paper_label_categories() -> dict[str, str]:
    return {p.label: p.category for p in paper_label_prompts()}


def _registry() -> dict[str, list[str]]:
    return {
        "replica": REPLICA_CLASSES,
        "replica-eval51": REPLICA_EVAL51,
        "paper-eval": paper_eval_labels(),
        "probe": PROBE_ENTROPY_PROMPTS,
    }


def prompt_list_names() -> list[str]:
    return list(_registry())


def named_prompt_list(name: str, lookup: PromptListLookup | None = None) -> list[str]:
    """A built-in list, else the registered one ``lookup`` finds; InvalidInput when neither has it."""
    lists = _registry()
    if name in lists:
        return list(lists[name])
    found = lookup(name) if lookup is not None else None
    if found is None:
        known = ", ".join("@" + n for n in lists)
        raise InvalidInput(f"unknown prompt list @{name}; built-in: {known} (others must be registered)")
    return list(found)


def resolve_prompts(spec: str | Sequence[str], lookup: PromptListLookup | None = None) -> list[str]:
    """A list of labels in which any ``"@name"`` entry expands to that named list (built-in, or
    registered and found by ``lookup``); a single string is a one-entry list. The result is
    deduplicated with order kept."""
    entries = [spec] if isinstance(spec, str) else list(spec)
    out: list[str] = []
    for entry in entries:
        entry = entry.strip()
        out.extend(named_prompt_list(entry[1:], lookup) if entry.startswith("@") else [entry])
    return dedupe(out)


def default_entropy_prompts(model_name: str | None) -> list[str]:
    return list(PROBE_ENTROPY_PROMPTS) if model_name == PROBE_MODEL else list(REPLICA_EVAL51)


def default_label_prompts(model_name: str | None) -> list[str]:
    return list(PROBE_LABEL_PROMPTS) if model_name == PROBE_MODEL else paper_eval_labels()


def prompt_text(label: str, template: str = DEFAULT_TEMPLATE) -> str:
    """The text sent to the encoder for a label: Replica's '-' joined names read as words."""
    return template.format(label.replace("-", " "))
