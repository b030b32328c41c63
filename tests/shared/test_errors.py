"""One code registry, one coded-error base, and the bus's mapping of it to an error reply and back."""

from __future__ import annotations

import pytest

from shared.bus import RemoteError, RemoteTimeout, error_reply, remote_error
from shared.errors import RETRYABLE_CODES, CodedError, DefaultCodedError, ErrorCode
from shared.messages import ErrorReply, decode, encode


def test_every_code_travels_as_its_own_name() -> None:
    assert all(code.value == code.name for code in ErrorCode)
    assert set(ErrorCode) >= RETRYABLE_CODES


def test_a_coded_error_has_the_four_fields_of_the_error_reply() -> None:
    exc = CodedError(ErrorCode.UNKNOWN_PART, "exemplar mug_1 has no part spout", {"parts": ["handle"]})
    assert (exc.code, exc.retryable, exc.details, str(exc)) == (
        "UNKNOWN_PART", False, {"parts": ["handle"]}, "UNKNOWN_PART: exemplar mug_1 has no part spout")
    assert CodedError(ErrorCode.NO_FRAME, "no frame yet").retryable  # a newer frame may arrive
    assert not CodedError(ErrorCode.UNAVAILABLE, "gone", retryable=False).retryable


def test_an_error_raised_with_its_message_alone_has_its_class_code() -> None:
    class FileRefused(DefaultCodedError, ValueError):
        default_code = ErrorCode.INVALID_ARGUMENT

    exc = FileRefused("K has NaN entries")
    assert (exc.code, str(exc), isinstance(exc, ValueError)) == ("INVALID_ARGUMENT", "K has NaN entries", True)
    assert FileRefused("late", code=ErrorCode.DEADLINE_EXCEEDED).retryable


@pytest.mark.parametrize("exc, code, retryable", [
    (CodedError(ErrorCode.CLOUD_TOO_SMALL, "3 points", {"points": 3}), "CLOUD_TOO_SMALL", False),
    (TimeoutError(), "DEADLINE_EXCEEDED", True),
    (ValueError("cannot reshape array of size 0"), "INTERNAL", False),
])
def test_the_bus_answers_a_raised_error_and_the_caller_gets_it_back(exc: Exception, code: str,
                                                                   retryable: bool) -> None:
    reply = error_reply(exc, "aft/r1/grasp-planner/rpc/plan_grasp")
    wired, _ = decode(encode(reply), ErrorReply)
    back = remote_error(wired)
    assert isinstance(back, RemoteError) and (back.code, back.retryable) == (code, retryable)
    assert isinstance(back, RemoteTimeout) == (code == "DEADLINE_EXCEEDED")
    if isinstance(exc, CodedError):
        assert (back.message, back.details) == (exc.message, exc.details)
    else:
        assert "ValueError: cannot reshape" in back.message or code == "DEADLINE_EXCEEDED"
