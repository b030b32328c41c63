from __future__ import annotations

import platform

import pytest

from services.grasp_planner.allocator import keep_working_memory


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc's mallopt")
def test_glibc_takes_the_planner_allocator_settings() -> None:
    """The service's ``__main__`` reaches glibc's ``mallopt`` and glibc accepts both thresholds."""
    assert keep_working_memory()
