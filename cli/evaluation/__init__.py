"""Evaluations that run the whole stack in this process (the ``eval`` command group's heavy parts)."""
