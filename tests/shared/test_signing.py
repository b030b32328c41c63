"""Signatures of messages (shared.signing): what is signed, and every refusal with its code."""

from __future__ import annotations

import time

import numpy as np
import pytest

from shared.errors import ErrorCode
from shared.messages import decode, encode
from shared.signing import (
    KeyFileError,
    SignatureError,
    Signer,
    Verifier,
    canonical_bytes,
    load_private_key,
    load_public_key,
    write_keypair,
)
from shared.wire.bridge import BridgeEvent, ExecuteRequest, MotionHeartbeat
from shared.wire.common import JointTrajectory

SIGNER = Signer.generate()


def trajectory(**kw: object) -> JointTrajectory:
    q = np.linspace(0, 1, 14).reshape(2, 7)
    fields = {"plan_id": "p", "joint_names": [f"j{i}" for i in range(7)], "t_s": np.array([0.0, 1.0]), "q": q,
              "qd": np.zeros((2, 7)), "qdd": np.zeros((2, 7)), "valid_until_ns": time.time_ns() + 10**10, **kw}
    return JointTrajectory(**fields)


def refused(verifier: Verifier, model, **kw) -> str:
    with pytest.raises(SignatureError) as exc:
        verifier.verify(model, **kw)
    return exc.value.code


def test_a_signature_survives_the_wire_and_covers_the_whole_body() -> None:
    signed = SIGNER.signed(trajectory(gripper_width_m=0), valid_for_s=5)
    received, _ = decode(encode(ExecuteRequest(trajectory=signed)), ExecuteRequest)
    assert canonical_bytes(received.trajectory) == canonical_bytes(signed)
    assert Verifier([SIGNER.public_key]).verify(received.trajectory).key_id == SIGNER.key_id
    # big-endian arrays on the wire are the same values: the same bytes once validated
    swapped = signed.model_dump(mode="python")
    swapped["q"] = {"dtype": ">f8", "shape": [2, 7], "data": signed.q.astype(">f8").tobytes()}
    assert Verifier([SIGNER.public_key]).verify(JointTrajectory.model_validate(swapped))
    for change in ({"plan_id": "q"}, {"label": "x"}, {"valid_until_ns": signed.valid_until_ns + 1},
                   {"q": signed.q + 1e-12}, {"joint_names": [*signed.joint_names[1:], "j0"]}):
        assert refused(Verifier([SIGNER.public_key]), signed.model_copy(update=change)) == ErrorCode.SIGNATURE_INVALID


def test_a_signature_is_bound_to_its_message_kind_its_times_and_its_request() -> None:
    verifier = Verifier([SIGNER.public_key])
    beat = SIGNER.signed(MotionHeartbeat(plan_id="p"), valid_for_s=1)
    event = BridgeEvent(seq=0, t_ns=0, kind="motion", message="p", signature=beat.signature)
    assert refused(verifier, event) == ErrorCode.SIGNATURE_INVALID  # another schema
    sig = beat.signature
    assert sig is not None
    for change in ({"t_ns": sig.t_ns - 1}, {"valid_until_ns": sig.valid_until_ns + 10**9},
                   {"request_id": "r"}, {"id": "0" * 32}):
        assert refused(verifier, beat.model_copy(update={"signature": sig.model_copy(update=change)})) == \
            ErrorCode.SIGNATURE_INVALID
    answer = SIGNER.signed(MotionHeartbeat(plan_id="p"), valid_for_s=1, request_id="abc")
    assert verifier.verify(answer).request_id == "abc"


def test_every_bad_signature_gets_its_code() -> None:
    now = time.time_ns()
    verifier = Verifier([SIGNER.public_key], max_skew_s=2.0, max_validity_s=60.0)
    good = SIGNER.signed(MotionHeartbeat(plan_id="p"), valid_for_s=5)
    sig = good.signature
    assert sig is not None
    cases = {
        ErrorCode.SIGNATURE_MISSING: MotionHeartbeat(plan_id="p"),
        ErrorCode.SIGNATURE_UNKNOWN_KEY: Signer.generate().signed(MotionHeartbeat(plan_id="p"), valid_for_s=5),
        ErrorCode.SIGNATURE_MALFORMED:
            good.model_copy(update={"signature": sig.model_copy(update={"sig": b"\0" * 10})}),
        ErrorCode.SIGNATURE_INVALID: good.model_copy(update={"signature": sig.model_copy(update={"sig": bytes(64)})}),
        ErrorCode.SIGNATURE_EXPIRED: SIGNER.signed(MotionHeartbeat(plan_id="p"), valid_until_ns=now - 1),
        ErrorCode.SIGNATURE_NOT_YET_VALID: SIGNER.signed(MotionHeartbeat(plan_id="p"), now_ns=now + 10 * 10**9,
                                                   valid_for_s=5),
        ErrorCode.SIGNATURE_VALID_TOO_LONG: SIGNER.signed(MotionHeartbeat(plan_id="p"), valid_for_s=3600),
    }
    for code, message in cases.items():
        assert refused(verifier, message) == code, code
    assert refused(Verifier(), good) == ErrorCode.SIGNATURE_NO_TRUSTED_KEY
    assert len(verifier.replay) == 0  # nothing refused was remembered
    verifier.verify(good)
    assert refused(verifier, good) == ErrorCode.SIGNATURE_REPLAYED


def test_checking_without_using_and_the_replay_memory_s_bounds() -> None:
    verifier = Verifier([SIGNER.public_key], capacity=2)
    a, b, c = (SIGNER.signed(MotionHeartbeat(plan_id=p), valid_for_s=0.2) for p in "abc")
    assert verifier.verify(a, use=False) and verifier.verify(a, use=False)  # checked twice, not used
    verifier.verify(a)
    verifier.verify(b)
    assert refused(verifier, c) == ErrorCode.SIGNATURE_REPLAY_CACHE_FULL  # two still valid: full
    later = time.time_ns() + 10**9
    fresh = SIGNER.signed(MotionHeartbeat(plan_id="d"), valid_for_s=5, now_ns=later)
    assert verifier.verify(fresh, now_ns=later) and len(verifier.replay) == 1  # the expired ones are forgotten


def test_signatures_too_large_or_of_the_wrong_shape_are_refused_at_decoding() -> None:
    good = SIGNER.signed(MotionHeartbeat(plan_id="p"), valid_for_s=5)
    body = good.model_dump(mode="python")
    for bad in ({**body["signature"], "sig": b"\0" * 1_000_000}, {**body["signature"], "key_id": "k" * 10_000},
                "not a map", {**body["signature"], "t_ns": "soon"}, {**body["signature"], "t_ns": 2**70}):
        with pytest.raises(ValueError, match="signature"):
            MotionHeartbeat.model_validate({**body, "signature": bad})


def test_key_files(tmp_path) -> None:
    key, pub = write_keypair(tmp_path / "keys", "planner-ed25519")
    assert key.stat().st_mode & 0o777 == 0o600 and (tmp_path / "keys").stat().st_mode & 0o777 == 0o700
    signer = Signer.from_file(key)
    assert Verifier.from_files([pub]).verify(signer.signed(MotionHeartbeat(plan_id="p"), valid_for_s=1))
    key.chmod(0o640)
    with pytest.raises(KeyFileError, match="chmod 600"):
        load_private_key(key)
    (tmp_path / "junk.pub").write_text("not a key")
    (tmp_path / "huge.pub").write_bytes(b"x" * 100_000)
    for bad in ("junk.pub", "huge.pub", "absent.pub"):
        with pytest.raises(KeyFileError):
            load_public_key(tmp_path / bad)
    with pytest.raises(KeyFileError):
        load_public_key(key)  # a private key where a public one is expected


def test_a_signed_message_dumps_to_json_and_back() -> None:
    # the ROS 2 bridge republishes events as JSON: the signature's bytes travel as base64
    event = SIGNER.signed(BridgeEvent(seq=3, t_ns=1, kind="motion", message="m"), valid_for_s=5)
    again = BridgeEvent.model_validate_json(event.model_dump_json())
    assert isinstance(event.model_dump(mode="json")["signature"]["sig"], str)
    assert Verifier([SIGNER.public_key]).verify(again).key_id == SIGNER.key_id
