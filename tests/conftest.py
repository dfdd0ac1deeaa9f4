"""Shared fixtures: the ../shared/data folder beside the checkout, skipped when absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("MRPCA_SHARED_DATA", REPO.parent / "shared" / "data"))


def shared_file(rel: str) -> Path:
    """Path of a file in ../shared/data, or skip the test saying what is missing."""
    p = SHARED_DATA / rel
    if not p.exists():
        pytest.skip(f"shared test data not found: {p} (set MRPCA_SHARED_DATA or place "
                    f"../shared/data beside the checkout)")
    return p


@pytest.fixture
def shared():
    return shared_file
