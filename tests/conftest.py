from __future__ import annotations

from collections.abc import AsyncIterator, Iterator

import pytest

from shared.settings import default_data_dir
from tests.helpers import DetachedStack, detached_stack, router

#: The session fixture of the one stack the end-to-end modules share.
SHARED_STACK = "shared_stack"


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The tests on the shared stack run last, in their order: the stack's six processes (a GB and
    more of memory) start only then and do not idle beside the rest of the suite, nor beside the
    stacks that other tests start of their own."""
    on_stack = [item for item in items if SHARED_STACK in getattr(item, "fixturenames", ())]
    if on_stack:
        items[:] = [item for item in items if item not in on_stack] + on_stack


@pytest.fixture(scope="session", autouse=True)
def state_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """``AFT_STATE_DIR`` in a temporary folder: stacks' keys, state files and logs stay out of the home."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("AFT_STATE_DIR", str(tmp_path_factory.mktemp("aft-state")))
        yield


@pytest.fixture(scope="session")
def shared_stack(state_dir: None) -> Iterator[DetachedStack]:
    """One default stack (``up --detach``: router and the five services as processes) for every test
    that only sends it requests, started on first use (a minute on a quiet 2-core machine) and stopped
    with ``down`` at the end of the session. A test that kills a service or needs other settings
    starts its own (``tests.helpers.local_stack``)."""
    with detached_stack() as s:
        yield s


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
