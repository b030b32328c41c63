"""Versioned prompt templates: ``prompts/<name>.v<N>.txt``; one version is a coherent set.

A template file has ``=== system`` and ``=== user`` sections; ``$name`` placeholders are filled by
:meth:`PromptTemplate.render` (``string.Template``; a missing variable is an error). The version
(``"v1"``) travels in every reply, cache key and audit record.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from string import Template

PROMPTS_DIR = Path(__file__).parent
_SECTION = re.compile(r"^=== (system|user)\s*$", re.MULTILINE)


@dataclass(frozen=True)
class PromptTemplate:
    name: str
    sections: tuple[tuple[str, str], ...]  #: (role, text) in order

    @classmethod
    def parse(cls, name: str, text: str) -> PromptTemplate:
        parts = _SECTION.split(text)
        if parts[0].strip() or len(parts) < 3:
            raise ValueError(f"prompt {name}: expected '=== system' / '=== user' sections")
        sections = tuple((parts[i], parts[i + 1].strip()) for i in range(1, len(parts), 2))
        return cls(name, sections)

    def render(self, **variables: str) -> list[dict[str, str]]:
        """Chat messages ``[{role, content}, ...]`` with the placeholders filled."""
        return [{"role": role, "content": Template(text).substitute(variables)} for role, text in self.sections]


@dataclass(frozen=True)
class PromptSet:
    version: str
    templates: dict[str, PromptTemplate]

    def __getitem__(self, name: str) -> PromptTemplate:
        return self.templates[name]


_FILE = re.compile(r"^(\w+)\.v(\d+)\.txt$")


def available_versions() -> list[int]:
    return sorted({int(m.group(2)) for p in PROMPTS_DIR.glob("*.txt") if (m := _FILE.match(p.name))})


def load_prompts(version: int | None = None) -> PromptSet:
    """The template set ``v<version>`` (default: the newest); ``FileNotFoundError`` if absent."""
    versions = available_versions()
    if not versions:
        raise FileNotFoundError(f"no prompt versions under {PROMPTS_DIR}")
    chosen = versions[-1] if version is None else version
    files = sorted(PROMPTS_DIR.glob(f"*.v{chosen}.txt"))
    if not files:
        raise FileNotFoundError(f"prompt version v{chosen} not found; available: {versions}")
    templates = {}
    for path in files:
        name = path.name.split(".")[0]
        templates[name] = PromptTemplate.parse(name, path.read_text())
    return PromptSet(f"v{chosen}", templates)
