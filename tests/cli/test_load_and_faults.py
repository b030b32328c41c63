"""``loadtest`` and ``faults`` in their short settings: bounded, loopback only."""

from __future__ import annotations

import json

from tests.cli.test_stack import run_cli


def test_fault_suite_loses_no_accepted_request():
    out = run_cli("faults", "--short", "--json", timeout=300)
    scenarios = json.loads(out.stdout)["scenarios"]
    assert len(scenarios) == 5
    for s in scenarios:
        assert s["lost"] == 0, s
        assert s["issued"] == s["replies"] + sum(s["coded_errors"].values()), s
    by_name = {s["scenario"]: s for s in scenarios}
    assert by_name["malformed and oversize requests"]["coded_errors"].get("PAYLOAD_TOO_LARGE") == 1
    assert all("served again" in " ".join(s["notes"]) for s in scenarios[:4])
    assert out.returncode == 0


def test_loadtest_reports_throughput_latency_errors_and_queue_depth():
    out = run_cli("loadtest", "llm-reasoner", "--rate", "15", "--duration", "2", "--concurrency", "4",
                  "--replicas", "1", "2", "--json", timeout=240)
    assert out.returncode == 0, out.stderr
    runs = json.loads(out.stdout)["runs"]
    assert [r["replicas"] for r in runs] == [1, 2]
    for r in runs:
        assert r["sent"] + r["errors"].get("CLIENT_SATURATED", 0) == 30
        assert r["completed"] > 0 and r["throughput_rps"] > 0
        assert r["latency_ms"]["p50"] <= r["latency_ms"]["p99"] <= r["latency_ms"]["max"]
        assert r["queue_depth"]["max"] >= 0
