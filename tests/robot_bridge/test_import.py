"""The bridge is onboard: importing it must not pull torch or open3d."""

from __future__ import annotations

import subprocess
import sys

from tests.helpers import REPO


def test_the_bridge_does_not_import_torch_or_open3d() -> None:
    code = ("import sys, services.robot_bridge.service, services.robot_bridge.__main__; "
            "heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'open3d', 'pinocchio')); "
            "print(','.join(heavy))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ""
