from __future__ import annotations

from collections.abc import AsyncIterator

import pytest

from shared.settings import default_data_dir
from tests.helpers import router


@pytest.fixture
async def router_endpoint() -> AsyncIterator[str]:
    """A fresh in-process zenoh router on a unique loopback port."""
    async with router() as ep:
        yield ep


@pytest.fixture(scope="session")
def shared_data():
    """``../shared/data`` (or ``AFT_DATA_DIR``); skips the test where it is absent."""
    path = default_data_dir()
    if not (path / "manifest.json").exists():
        pytest.skip(f"real data not found at {path} (set AFT_DATA_DIR)")
    return path
