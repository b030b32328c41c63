"""The segmentation evaluation runs on rendered scenes and reports its figures."""

from __future__ import annotations

from services.perception.evaluate import evaluate
from tests.perception import scenes


def test_evaluate_one_class_one_seed():
    report = evaluate(seeds=range(1), several_scenes=0, classes=("mug",),
                      single_scene=lambda c, seed: scenes.scene((c,), seed))
    single = report["single_object"]
    assert single["scenes"] == 1 and single["per_scene"][0]["class"] == "mug"
    assert single["precision_min"] >= 0.95 and single["recall_min"] >= 0.95
    assert report["three_objects"]["queries"] == 0
