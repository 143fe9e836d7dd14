"""A benchmark that regenerates its page keeps the page's hand-written sections."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

import sim_throughput  # noqa: E402


def test_sim_throughput_keeps_the_sections_under_its_table():
    page = "# Simulator throughput\n\n| a | b |\n|---|---|\n\n## Notes (2026-12-25)\n\nkept\n"
    assert sim_throughput.kept_notes(page) == ["## Notes (2026-12-25)", "", "kept"]


def test_a_page_without_notes_keeps_nothing():
    assert sim_throughput.kept_notes("# Simulator throughput\n\n| a |\n") == []
