"""``bench handover`` on a few reaches: both methods on each, every segment through the gate, the
figures of the report (the 50-reach figures are the command's, not a test's)."""

from __future__ import annotations

import json

from cli.bench_handover import METHODS, bench_handover
from cli.main import main


def test_a_short_bench_reports_both_methods() -> None:
    report = bench_handover(n_reaches=2, seed=1)
    assert set(report["methods"]) == set(METHODS)
    for figures in report["methods"].values():
        assert figures["reaches"] == 2 and figures["released"] == 2
        assert figures["gate_refusals"] == 0 and figures["segments_with_limit_violation"] == 0
        assert figures["segments"] >= 2
    assert report["methods"]["retarget"]["distance_at_release_cm"]["max"] < 3.0
    assert [c["object"] for c in report["cases"]] == ["mug", "knife"]
    assert report["cases"][0]["constraints"][0]["kind"] == "upright"


def test_the_command_prints_json(capsys) -> None:
    assert main(["bench", "handover", "--reaches", "1", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["reaches"] == 1 and "load_average" in report
