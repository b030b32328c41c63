"""The llm-reasoner service process."""

from __future__ import annotations

from shared.service import Service


class ReasonerService(Service):
    """LLM reasoner: task reasoning, part localisation, exemplar retrieval and part matching."""

    name = "llm-reasoner"
