"""One registry for swappable backends (the reasoner's LLM providers, perception's segmenters, the
planner's grasp scorers): ``register`` a factory under a name, ``get`` it by name, list the
``names``; an unknown name raises one coded error that lists the known ones.

A registry may also know names it has not loaded yet: built-in modules imported on first use (they
register themselves when imported, so a light default never imports a heavy client) and installed
plug-ins, the entry points of a group (``pip install`` one and it is listed).
"""

from __future__ import annotations

import importlib
import importlib.metadata
from collections.abc import Callable, Mapping
from typing import Any, Generic, TypeVar

F = TypeVar("F", bound=Callable[..., Any])


class UnknownName(KeyError):
    """No entry of that name: ``code`` (``UNKNOWN_<KIND>`` unless the registry names its own), a
    one-line ``message`` naming the known entries, ``details`` ``{"name", "known"}``."""

    def __init__(self, code: str, message: str, **details: Any) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.details = details

    def __str__(self) -> str:
        return self.message


class Registry(Generic[F]):
    """Factories of one ``kind`` of backend by name.

    ``builtin``: name -> module that registers it when imported; ``entry_points``: the group of
    installed plug-ins, each an entry point loading the factory; ``code`` and ``error`` (a class
    taking ``(code, message, **details)``): what an unknown name raises."""

    def __init__(self, kind: str, *, builtin: Mapping[str, str] | None = None, entry_points: str | None = None,
                 code: str | None = None, error: Callable[..., Exception] = UnknownName) -> None:
        self.kind = kind
        self.builtin = dict(builtin or {})
        self.entry_points = entry_points
        self.code = code or "UNKNOWN_" + "_".join(kind.upper().split())
        self.error = error
        self._factories: dict[str, F] = {}

    def register(self, name: str, factory: F | None = None) -> Any:
        """Make ``factory`` available as ``name`` (replacing a previous one) and return it; without a
        factory, a decorator that does."""

        def add(f: F) -> F:
            self._factories[name] = f
            return f

        return add if factory is None else add(factory)

    def _plugins(self) -> dict[str, importlib.metadata.EntryPoint]:
        if self.entry_points is None:
            return {}
        return {ep.name: ep for ep in importlib.metadata.entry_points(group=self.entry_points)}

    def names(self) -> list[str]:
        """Every name ``get`` may find: registered, built in, installed (none of them loaded here)."""
        return sorted({*self._factories, *self.builtin, *self._plugins()})

    def get(self, name: str) -> F:
        """The factory ``name``, importing its built-in module or loading its plug-in on first use (an
        ``ImportError`` of theirs propagates); raises ``error(code, ...)`` for a name nobody knows."""
        if name not in self._factories and name in self.builtin:
            importlib.import_module(self.builtin[name])
        if name in self._factories:
            return self._factories[name]
        plugin = self._plugins().get(name)
        if plugin is None:
            known = self.names()
            raise self.error(self.code, f"no {self.kind} {name!r}; known: {', '.join(known) or 'none'}",
                             name=name, known=known)
        return plugin.load()
