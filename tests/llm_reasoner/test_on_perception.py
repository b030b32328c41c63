"""Offline part localisation on the regions perception makes of rendered procedural tools."""

from __future__ import annotations

import pytest

from cli.reason import localisation_accuracy


@pytest.mark.parametrize("object_class", ["hammer", "spoon", "screwdriver", "bottle"])
def test_offline_localisation_on_perceived_regions(object_class):
    assert localisation_accuracy(object_class, seed=1) >= 0.8
