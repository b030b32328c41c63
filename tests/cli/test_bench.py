"""``aft-handover bench --help`` and ``bench stream`` as a user runs them."""

from __future__ import annotations

import json

import numpy as np

from cli.bench import median_interval, steal_percent
from tests.cli.test_stack import run_cli


def test_bench_help_lists_what_it_can_run_and_hides_the_helper_processes():
    out = run_cli("bench", "--help")
    assert out.returncode == 0, out.stderr
    assert "SUPPRESS" not in out.stdout
    assert "stream" in out.stdout and "bus" in out.stdout
    assert "echo-server" not in out.stdout and "stream-sink" not in out.stdout


def test_bench_stream_sends_frames_on_both_paths_and_compares_their_latency():
    out = run_cli("bench", "stream", "--json", "--rate", "10", "--duration", "1", "--chunks", "1", timeout=120)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert report["frame"] == {"width": 640, "height": 480, "bytes": 640 * 480 * 3 + 640 * 480 * 4}
    for path in ("ours", "zenoh"):
        row = report["paths"][path]
        assert row["sent"] == 10
        assert 0 < row["received"] <= row["sent"]
        assert 0 < row["latency_ms"]["p50"] <= row["latency_ms"]["p99"]
        assert row["cpu_percent"]["publisher_s"] > 0
    assert report["latency_ratio_p50"] > 0
    assert len(report["load_average"]["before"]) == 3


def test_the_median_interval_is_the_binomial_order_statistics_and_covers_the_median():
    assert median_interval([float(x) for x in range(1, 11)]) == (2.0, 9.0)  # P(B <= 1) = 11 / 1024
    assert median_interval([float(x) for x in range(20, 0, -1)]) == (6.0, 15.0)  # order does not matter
    assert median_interval([1.0, 2.0, 3.0, 4.0, 5.0]) is None  # P(B = 0) = 1 / 32 > 0.025: no interval
    rng = np.random.default_rng(7)
    draws = rng.lognormal(0.0, 0.2, (2000, 20))  # true median 1
    covered = [lo <= 1.0 <= hi for lo, hi in map(median_interval, draws.tolist())]
    assert 0.94 <= np.mean(covered) <= 0.98  # 1 - 2 P(B <= 5) = 95.9 % for n = 20


def test_steal_is_the_share_of_all_cpu_time_the_hypervisor_took():
    before = [100, 0, 50, 800, 0, 0, 0, 50, 0, 0]
    after = [200, 0, 70, 880, 0, 0, 0, 70, 0, 0]  # +100 user, +20 system, +80 idle, +20 steal
    assert steal_percent(before, after) == 9.09
    assert steal_percent(before, before) is None and steal_percent(None, after) is None
