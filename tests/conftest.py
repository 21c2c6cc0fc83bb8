"""Shared fixtures. Tests that need ../shared/data use ``shared_data`` and skip without it."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest_plugins = ("browser",)  # the headless-Chromium fixtures (tests/browser.py): browser, chromium

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = (REPO / "../shared/data").resolve()


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Path of ../shared/data; skips the test when it is absent (a user's fresh clone)."""
    if not (SHARED_DATA / "manifest.csv").is_file():
        pytest.skip("../shared/data not present (real scans are not part of the repository)")
    return SHARED_DATA
