"""Prompt lists: contents, the paper's categorised label table, named lists and defaults."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from ovsg.common import prompts
from ovsg.common.errors import InvalidInput

PAPER_TEX = Path(__file__).resolve().parents[3] / "shared" / "reference" / "bare-necessities-paper.tex"


def test_replica_lists():
    assert len(prompts.REPLICA_CLASSES) == len(set(prompts.REPLICA_CLASSES)) == 101
    assert len(prompts.REPLICA_EVAL51) == len(set(prompts.REPLICA_EVAL51)) == 51
    assert set(prompts.REPLICA_EVAL51) <= set(prompts.REPLICA_CLASSES)


def test_paper_label_prompts_have_17_categories():
    labels = prompts.paper_label_prompts()
    assert len(labels) == len({p.label for p in labels}) == 351
    assert len({p.category for p in labels}) == 17
    categories = prompts.paper_label_categories()
    assert categories["office chair"] == "Seating" and categories["ceiling"] == "Background"
    assert prompts.paper_eval_labels()[:3] == ["beverage can", "blender", "bread toaster"]


def parse_category_table(tex: str) -> dict[str, list[str]]:
    """The rows of the supplement table "Evaluation prompt list grouped into broader item categories"."""
    table = tex[tex.index("Evaluation prompt list grouped") :]
    body = table[table.index(r"\midrule") + len(r"\midrule") : table.index(r"\bottomrule")]
    body = re.sub(r"\\begin\{tabular\}\[c\]\{@\{\}l@\{\}\}|\\end\{tabular\}", "", body)
    rows: dict[str, list[str]] = {}
    for row in re.split(r"\\\\\s*\n", body):
        if "&" not in row:
            continue
        category, labels = re.split(r"(?<!\\)&", row, maxsplit=1)
        rows[category.replace(r"\&", "&").strip()] = [
            s.strip() for s in labels.replace("\\\\", " ").split(",") if s.strip()
        ]
    return rows


@pytest.mark.skipif(not PAPER_TEX.exists(), reason="the paper's source is not next to the repository")
def test_category_file_matches_the_paper_table():
    table = parse_category_table(PAPER_TEX.read_text())
    assert len(table) == 17
    by_category: dict[str, list[str]] = {}
    for p in prompts.paper_label_prompts():
        by_category.setdefault(p.category, []).append(p.label)
    assert by_category == table


def test_resolve_prompts_expands_named_lists_and_dedupes():
    assert prompts.resolve_prompts("@probe") == prompts.PROBE_ENTROPY_PROMPTS
    assert prompts.resolve_prompts(["chair", " @probe", "red", "chair", ""]) == [
        "chair",
        *prompts.PROBE_ENTROPY_PROMPTS,
    ]
    assert prompts.resolve_prompts(["@replica-eval51"]) == prompts.REPLICA_EVAL51
    assert len(prompts.resolve_prompts("@paper-eval")) == 351
    assert prompts.prompt_list_names() == ["replica", "replica-eval51", "paper-eval", "probe"]
    with pytest.raises(InvalidInput, match="unknown prompt list @nope"):
        prompts.resolve_prompts(["@nope"])


def test_defaults_depend_on_the_model():
    assert prompts.default_entropy_prompts("probe-color") == [
        "red",
        "yellow",
        "green",
        "cyan",
        "blue",
        "magenta",
        "gray",
    ]
    assert prompts.default_label_prompts("probe-color") == prompts.PROBE_LABEL_PROMPTS
    assert prompts.default_entropy_prompts("ViT-H-14:laion2b_s32b_b79k") == prompts.REPLICA_EVAL51
    assert prompts.default_label_prompts(None) == prompts.paper_eval_labels()
    # Callers may change the returned lists without changing the module's.
    prompts.default_entropy_prompts(None).append("x")
    assert len(prompts.REPLICA_EVAL51) == 51


def test_prompt_text():
    assert prompts.prompt_text("tissue-paper") == "tissue paper"
    assert prompts.prompt_text("tv-screen", "a photo of a {}") == "a photo of a tv screen"
