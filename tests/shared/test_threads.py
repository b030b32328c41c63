"""Thread budgets from the cores the process may use and the replicas sharing them."""

from __future__ import annotations

import os

import pytest

from shared.threads import THREAD_VARIABLES, limit_threads, thread_budget, usable_cores


@pytest.fixture(autouse=True)
def clean_env(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in (*THREAD_VARIABLES, "OMP_WAIT_POLICY", "OPENBLAS_THREAD_TIMEOUT", "AFT_THREADS", "AFT_REPLICAS"):
        monkeypatch.delenv(name, raising=False)


def test_the_budget_is_the_usable_cores_shared_by_the_replicas(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2, 3})
    assert usable_cores() == 4
    assert thread_budget() == 4
    assert thread_budget(replicas=2) == 2
    assert thread_budget(replicas=8) == 1
    monkeypatch.setenv("AFT_REPLICAS", "3")
    assert thread_budget() == 1
    monkeypatch.setenv("AFT_THREADS", "3")
    assert thread_budget(replicas=4) == 3
    assert thread_budget(threads=2) == 2
    with pytest.raises(ValueError, match="at least 1"):
        thread_budget(threads=0)


def test_limits_are_written_for_the_native_pools_and_the_users_own_are_kept(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    monkeypatch.setenv("MKL_NUM_THREADS", "7")
    assert limit_threads(replicas=2) == 1
    assert os.environ["OMP_NUM_THREADS"] == "1" and os.environ["OPENBLAS_NUM_THREADS"] == "1"
    assert os.environ["MKL_NUM_THREADS"] == "7"
    assert os.environ["OMP_WAIT_POLICY"] == "PASSIVE" and os.environ["OPENBLAS_THREAD_TIMEOUT"] == "4"
