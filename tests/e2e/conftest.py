"""Fixtures of the browser tests: one headless Chromium per test module."""

from __future__ import annotations

import pytest

from tests.e2e.support import chromium


@pytest.fixture(scope="module")
def browser():
    with chromium() as browser:
        yield browser
