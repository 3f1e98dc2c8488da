"""The text output of `ovsg upload` (progress bar) and `ovsg ask` (results table), and how `ask`
reads a relational query."""

from __future__ import annotations

import io

import pytest

from ovsg.cli import build_parser
from ovsg.cli.client import ProgressBar, QueryUsageError, format_progress, format_results, parse_query


def test_progress_line_shows_fraction_and_stage() -> None:
    assert (
        format_progress({"status": "queued", "stage": None, "progress": 0.0}, width=10)
        == "[..........]   0.0% queued"
    )
    running = {"status": "running", "stage": "segmenting", "progress": 0.456}
    assert format_progress(running, width=10) == "[#####.....]  45.6% segmenting"
    assert (
        format_progress({"status": "ready", "stage": None, "progress": 0.9}, width=4) == "[####] 100.0% ready"
    )
    assert format_progress({"status": "failed", "stage": "mapping", "progress": 0.3}, width=4).endswith(
        "failed"
    )


def test_progress_bar_prints_a_line_per_change_when_not_a_terminal() -> None:
    stream = io.StringIO()
    bar = ProgressBar(stream)
    bar.update({"status": "running", "stage": "mapping", "progress": 0.5})
    bar.update({"status": "ready", "stage": None, "progress": 1.0})
    bar.finish()
    lines = stream.getvalue().splitlines()
    assert len(lines) == 2 and lines[0].endswith("50.0% mapping") and "\r" not in stream.getvalue()


def test_results_table_aligns_columns() -> None:
    results = [
        {"id": 3, "label": "chair", "score": 0.31234, "n_points": 1200, "centroid": [1.0, -0.25, 0.5]},
        {"id": 12, "label": "sofa-cushion", "score": 0.3, "n_points": 80, "centroid": [0, 0, 0]},
    ]
    lines = format_results(results).splitlines()
    assert lines[0].split() == ["rank", "id", "label", "score", "n_points", "centroid"]
    assert lines[1].split() == ["1", "3", "chair", "0.3123", "1200", "(1.00,", "-0.25,", "0.50)"]
    assert lines[2].split()[:4] == ["2", "12", "sofa-cushion", "0.3000"]
    assert lines[0].index("score") == lines[1].index("0.3123") == lines[2].index("0.3000")
    assert format_results([]).split() == ["rank", "id", "label", "score", "n_points", "centroid"]


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["S", "cup --on table"], ("S", "cup", "on", "table")),
        (["S", "cup", "--next-to", "the sink"], ("S", "cup", "next_to", "the sink")),
        (["S", "red mug --inside 'the top drawer'"], ("S", "red mug", "inside", "the top drawer")),
        (["S", "a place to sit"], ("S", "a place to sit", None, None)),
        (["--all", "a place to sit"], (None, "a place to sit", None, None)),
    ],
)
def test_ask_reads_relation_flags_inside_or_outside_the_text(argv, expected) -> None:
    args = build_parser().parse_args(["ask", *argv])
    assert parse_query(args) == expected


@pytest.mark.parametrize(
    "argv",
    [
        ["S", "cup --on table", "--near", "sink"],
        ["S", "cup --on"],
        ["S", "red", "--image", "x.png"],
        ["S"],
        ["S", "two", "words"],
        ["--all", "cup --on table"],
        ["--all", "red", "--image", "x.png"],
        ["S", "red", "--scene", "T"],
    ],
)
def test_ask_refuses_contradictory_queries(argv) -> None:
    with pytest.raises(QueryUsageError, match="error"):
        parse_query(build_parser().parse_args(["ask", *argv]))
