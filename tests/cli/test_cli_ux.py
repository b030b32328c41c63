"""What a newcomer meets first: --version, help texts without developer notes, every flag with
help, a pipe to head that does not raise, scenes show that prints each object once."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from cli.main import build_parser, main
from shared.service import package_version
from tests.helpers import REPO


def test_version(capsys):
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0 and capsys.readouterr().out.strip() == f"aft-handover {package_version()}"


def _parsers(parser: argparse.ArgumentParser, name: str = "aft-handover"):
    yield name, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, sub in action.choices.items():
                yield from _parsers(sub, f"{name} {sub_name}")


#: Commands whose flags are being reworked on other branches (benchmarks, training).
ELSEWHERE = ("aft-handover bench", "aft-handover train")


def test_every_flag_has_help():
    missing = {name: [a.option_strings[0] for a in p._actions
                      if a.help is None and a.dest != "help" and a.option_strings]
               for name, p in _parsers(build_parser()) if not name.startswith(ELSEWHERE)}
    assert not {k: v for k, v in missing.items() if v}


def test_help_texts_carry_no_developer_notes():
    texts = {name: p.format_help() for name, p in _parsers(build_parser())}
    assert not [n for n, t in texts.items() if "==SUPPRESS==" in t]
    assert "eval localise" not in texts["aft-handover reason"]
    assert not [n for n, t in texts.items() if "``" in t or ":class:" in t]


def test_a_pipe_closed_early_does_not_raise():
    proc = subprocess.run(f"{sys.executable} -m cli.main channels | head -n 1", shell=True, cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert proc.stdout.startswith("| key |") and "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr


def test_scenes_show_prints_each_object_once(capsys):
    assert main(["scenes", "show", "knife_and_mug"]) == 0
    lines = [line.strip().split(":")[0] for line in capsys.readouterr().out.splitlines()[1:]]
    assert sorted(lines) == ["knife-0", "mug-1"]


def test_up_starts_the_ros2_role_when_asked_or_enabled(monkeypatch):
    from cli.stack import stack_services
    from shared.channels import SERVICES

    monkeypatch.delenv("AFT_ROS2_ENABLED", raising=False)
    assert stack_services() == SERVICES
    assert stack_services(ros2=True) == (*SERVICES, "ros2-bridge")
    monkeypatch.setenv("AFT_ROS2_ENABLED", "1")
    assert stack_services() == (*SERVICES, "ros2-bridge")
