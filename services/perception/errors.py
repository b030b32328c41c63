"""The one exception the perception code raises for bad input; the service turns it into a coded reply."""

from __future__ import annotations

from typing import Any

from shared.wire.perception import PerceptionErrorCode

#: Codes a caller may retry unchanged (a newer frame may arrive).
RETRYABLE = frozenset({PerceptionErrorCode.NO_FRAME, PerceptionErrorCode.STALE_FRAME})


class PerceptionError(Exception):
    """A frame or request perception cannot serve, with its :class:`PerceptionErrorCode`."""

    def __init__(self, code: PerceptionErrorCode, message: str, **details: Any) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message
        self.details = details

    @property
    def retryable(self) -> bool:
        return self.code in RETRYABLE
