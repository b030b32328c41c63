"""The bridge admits a servo permit only when the planner signed it, for the plan presented, unexpired,
once (known answers on :meth:`MotionController.admit_permit`); a refused permit moves nothing."""

from __future__ import annotations

import time

import pytest

from services.robot_bridge.drivers.sim import make_sim_drivers
from services.robot_bridge.events import EventLog
from services.robot_bridge.motion import MotionController
from services.robot_bridge.watchdog import ServiceWatch
from shared.errors import ErrorCode
from shared.signing import Signer
from tests.robot_bridge.scripted import PLANNER_KEY, PLANNER_SIGNER, planner_verifier, servo_permit


@pytest.fixture
def motion() -> MotionController:
    return MotionController(make_sim_drivers().arm, "r1", EventLog(), ServiceWatch(()), verifier=planner_verifier())


def expired(plan_id: str):
    permit = servo_permit(plan_id, signer=None)
    now = time.time_ns()
    return PLANNER_SIGNER.signed(permit.model_copy(update={"valid_until_ns": now - 1}), now_ns=now - int(2e9),
                                 valid_until_ns=now - 1)


@pytest.mark.parametrize(("why", "permit", "key", "code"), [
    ("the planner's, for this plan", lambda: servo_permit("h1"), PLANNER_KEY, None),
    ("signed by another key", lambda: servo_permit("h1", signer=Signer.generate()), PLANNER_KEY,
     ErrorCode.NOT_THE_PLANNER),
    ("unsigned", lambda: servo_permit("h1", signer=None), PLANNER_KEY, ErrorCode.NOT_THE_PLANNER),
    ("expired", lambda: expired("h1"), PLANNER_KEY, ErrorCode.TRAJECTORY_EXPIRED),
    ("for another plan", lambda: servo_permit("h2"), PLANNER_KEY, ErrorCode.PERMIT_FOR_ANOTHER_PLAN),
    ("on a key anyone may put on", lambda: servo_permit("h1"), "aft/r1/robot-bridge/stream/hand",
     ErrorCode.NOT_THE_PLANNER),
])
def test_a_permit_is_admitted_only_from_the_planner_for_this_plan_and_unexpired(motion, why, permit, key, code):
    verdict = motion.admit_permit(permit(), key=key, plan_id="h1")
    assert verdict.ok is (code is None), (why, verdict.reason)
    if code is not None:
        assert verdict.code == code, (why, verdict.reason)
        assert [e.status for e in motion.events.history if e.kind == "safety"] == [code]


def test_a_permit_is_admitted_once(motion):
    permit = servo_permit("h1")
    assert motion.admit_permit(permit, key=PLANNER_KEY, plan_id="h1").ok
    again = motion.admit_permit(permit, key=PLANNER_KEY, plan_id="h1")
    assert again.code == ErrorCode.NOT_THE_PLANNER and "already used" in again.reason
