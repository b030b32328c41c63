"""The one registry helper of the swappable backends: register / get / names, lazy built-ins, one coded
error for an unknown name."""

from __future__ import annotations

import sys

import pytest

from shared.registry import Registry, UnknownName


def test_register_get_names_and_the_coded_error_of_an_unknown_name():
    widgets: Registry = Registry("widget maker")

    @widgets.register("round")
    def round_widget() -> str:
        return "round"

    widgets.register("square", lambda: "square")
    assert widgets.names() == ["round", "square"]
    assert widgets.get("round") is round_widget and widgets.get("square")() == "square"
    with pytest.raises(KeyError) as err:
        widgets.get("oval")
    assert isinstance(err.value, UnknownName) and err.value.code == "UNKNOWN_WIDGET_MAKER"
    assert str(err.value) == "no widget maker 'oval'; known: round, square"
    assert err.value.details == {"name": "oval", "known": ["round", "square"]}


#: A registry whose built-in ``late`` lives in a module written by the test below.
LAZY: Registry = Registry("plug", builtin={"late": "aft_lazy_plug"})


def test_a_builtin_is_imported_on_first_use(tmp_path, monkeypatch):
    (tmp_path / "aft_lazy_plug.py").write_text(
        "from tests.shared.test_registry import LAZY\nLAZY.register('late', lambda: 'late')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "aft_lazy_plug", raising=False)
    assert LAZY.names() == ["late"] and "aft_lazy_plug" not in sys.modules  # listed, not loaded
    assert LAZY.get("late")() == "late" and "aft_lazy_plug" in sys.modules


def test_a_domain_error_class_and_code_replace_the_default():
    class DomainError(Exception):
        def __init__(self, code: str, message: str, **details: object) -> None:
            super().__init__(message)
            self.code, self.details = code, details

    stages: Registry = Registry("stage", code="NO_STAGE", error=DomainError)
    with pytest.raises(DomainError) as err:
        stages.get("online")
    assert err.value.code == "NO_STAGE" and str(err.value) == "no stage 'online'; known: none"
