"""LLM reasoner: task reasoning, part localisation, exemplar retrieval and part matching."""
