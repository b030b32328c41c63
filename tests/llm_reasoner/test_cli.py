"""``aft-handover reason``."""

from __future__ import annotations

import argparse
import json

import pytest

from cli import reason


def run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    reason.register(parser.add_subparsers())
    args = parser.parse_args(["reason", *argv])
    return args.func(args)


@pytest.fixture(autouse=True)
def no_audit(monkeypatch):
    monkeypatch.setenv("AFT_LLM_AUDIT_LOG", "off")
    monkeypatch.setenv("AFT_LLM_PROVIDER", "offline")


def test_reason_prints_the_held_and_free_parts(capsys):
    assert run(["--object", "spoon", "--task", "stir the soup"]) == 0
    out = capsys.readouterr().out
    assert "holds:      handle" in out and "keep free:  bowl" in out and "offline" in out


def test_reason_json(capsys):
    assert run(["--object", "screwdriver", "--task", "hammer a nail", "--json"]) == 0
    (reply,) = json.loads(capsys.readouterr().out)
    assert reply["human_parts"] == ["shaft"] and reply["free_parts"] == ["handle"]


def test_reason_names_what_it_does_not_know(capsys):
    assert run(["--object", "flux capacitor", "--task", "stir"]) == 0
    assert "(unknown object)" in capsys.readouterr().out


def test_reason_provider_errors_exit_nonzero(capsys, monkeypatch):
    from tests.helpers import free_port

    monkeypatch.setenv("AFT_LLM_MAX_RETRIES", "0")

    code = run(["--object", "spoon", "--task", "stir", "--provider", "ollama",
                "--base-url", f"http://127.0.0.1:{free_port()}"])
    assert code == 1
    assert "UNAVAILABLE" in capsys.readouterr().err
