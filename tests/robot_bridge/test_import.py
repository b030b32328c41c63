"""The bridge is onboard: importing it, and the plan source it loads by default, must not pull torch
or open3d (nor pinocchio: the gate has its own limits; nor the offboard hand detector, mediapipe)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.helpers import REPO

HEAVY = ("print(','.join(sorted(m for m in sys.modules if m.split('.')[0] in "
         "('torch', 'open3d', 'pinocchio', 'mediapipe', 'cv2', 'jax'))))")

BRIDGE = "import sys, services.robot_bridge.service, services.robot_bridge.__main__"
DEFAULT_PLAN_SOURCE = """
import importlib, importlib.util, sys
from services.robot_bridge.service import BridgeSettings
module = BridgeSettings().plan_source.partition(":")[0]
if importlib.util.find_spec(module) is not None:
    importlib.import_module(module)
"""


@pytest.mark.parametrize("code", [BRIDGE, DEFAULT_PLAN_SOURCE], ids=["bridge", "default-plan-source"])
def test_no_heavy_module_is_imported(code: str) -> None:
    out = subprocess.run([sys.executable, "-c", f"{code}\n{HEAVY}"], cwd=REPO, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ""
