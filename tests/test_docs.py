"""README.md against docs/RESULTS.md: every number README quotes is in RESULTS as it is written, and every
link into RESULTS names one of its headings; the docs pages README links to exist."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text(encoding="utf-8")
RESULTS = (REPO / "docs/RESULTS.md").read_text(encoding="utf-8")

NUMBER = re.compile(r"(?<![\w.])\d+(?:[.,]\d+)*(?:\s?%| (?:s|ms|min|h|mm|MB|GB)\b)")
"""A number with a unit: ``96.6 %``, ``4.73 s``, ``0.13 mm``, ``41 min``."""


def _slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def test_every_number_in_the_readme_is_in_results() -> None:
    numbers = set(NUMBER.findall(README))
    assert len(numbers) > 10  # the headline table is there
    assert sorted(n for n in numbers if n not in RESULTS) == []


def test_the_readme_links_into_results_name_its_headings_and_its_pages_exist() -> None:
    headings = {_slug(h) for h in re.findall(r"^#+ (.+)$", RESULTS, flags=re.M)}
    anchors = set(re.findall(r"docs/RESULTS\.md#([\w-]+)", README))
    assert anchors and sorted(anchors - headings) == []
    for page in set(re.findall(r"\]\((docs/[\w./-]+?)(?:#[\w-]+)?\)", README)):
        assert (REPO / page).is_file(), page


def test_the_readme_keeps_its_places_for_the_crowns_and_speed_numbers() -> None:
    for title in ("Crown classifier / atypical dentitions", "Speed (per stage)"):
        assert title in README and f"## {title}" in RESULTS
