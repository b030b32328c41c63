"""The onboard install stays light: no torch, open3d or rerun in its requirements, and neither the
robot bridge, the CLI's parser nor the ROS 2 role imports them."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib

from tests.helpers import REPO

HEAVY = ("torch", "open3d", "rerun")


def _requirements(extra: str, project: dict) -> set[str]:
    """Distribution names an extra brings in, following ``aft-handover[...]`` references."""
    names = set()
    for req in project["optional-dependencies"][extra]:
        inner = re.match(r"aft-handover\[(.+)\]", req)
        if inner:
            for sub in inner[1].split(","):
                names |= _requirements(sub.strip(), project)
        else:
            names.add(re.split(r"[<>=\[ ;]", req, maxsplit=1)[0].lower())
    return names


def test_the_onboard_install_names_no_heavy_package_and_the_offboard_extras_do():
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    onboard = _requirements("onboard", project) | {re.split(r"[<>=\[ ;]", r, maxsplit=1)[0].lower()
                                                   for r in project["dependencies"]}
    assert not {n for n in onboard if n.split("-")[0] in HEAVY}, onboard
    assert {"rerun-sdk", "rosbags", "torch", "open3d"} <= _requirements("dev", project)


def test_the_onboard_processes_import_nothing_heavy():
    code = ("import sys, services.robot_bridge.service, services.ros2_bridge.service, cli.main\n"
            "cli.main.build_parser()\n"
            f"print(','.join(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r})))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ""
