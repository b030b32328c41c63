"""The one exception the perception code raises for bad input; the bus answers it as a coded reply."""

from __future__ import annotations

from typing import Any

from shared.errors import CodedError, ErrorCode


class PerceptionError(CodedError):
    """A frame or request perception cannot serve, with its :class:`shared.errors.ErrorCode`
    (``NO_FRAME`` and ``STALE_FRAME`` are retryable: a newer frame may arrive)."""

    def __init__(self, code: ErrorCode, message: str, **details: Any) -> None:
        super().__init__(code, message, details)
