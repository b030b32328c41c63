"""``bench handover`` on two reaches (the mug and the knife): every method on each, every segment
through the gate, the report's figures (the 50-reach figures are the command's, not a test's)."""

from __future__ import annotations

import json

import pytest

from cli.bench_handover import METHODS
from cli.main import main


def test_a_short_bench_reports_every_method(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "handover", "--reaches", "2", "--seed", "1", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["reaches"] == 2 and "load_average" in report
    assert set(report["methods"]) == set(METHODS)
    for figures in report["methods"].values():
        assert figures["reaches"] == 2 and figures["released"] == 2
        assert figures["gate_refusals"] == 0 and figures["segments_with_limit_violation"] == 0
        assert figures["segments"] >= 2
    assert report["methods"]["retarget"]["distance_at_release_cm"]["max"] < 3.0
    assert [c["object"] for c in report["cases"]] == ["mug", "knife"]
    assert [k["kind"] for c in report["cases"] for k in c["constraints"]] == ["upright", "point_away"]
