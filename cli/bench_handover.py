"""``aft-handover bench handover``: following the hand while presenting vs presenting once.

Simulated reaches (:mod:`services.robot_bridge.drivers.person`: minimum-jerk, noisy, a late change
of target, seeded) toward a held mug (to drink: kept upright) and a held knife (to cut: the blade
kept away from the person), alternating; for each reach both methods run from the same lift pose
on the sim arm (virtual clock), alternating which goes first:

- ``retarget``: :class:`services.robot_bridge.retarget.Retargeter` from the turn to the person
  until the pull, 10 Hz, the reasoner's constraints kept;
- ``retarget_unconstrained``: the same without the constraints (the ablation: what they keep);
- ``one_shot`` (today's): the turn to the planned handover pose as one joint-space segment, the
  hand detected once when the turn is over, the presentation computed for that hand and executed
  as one joint-space segment (what the planner's ``plan_handover`` + ``present`` do, with the
  bridge's IK and quintic instead of pinocchio and toppra), facing level toward the hand (it takes
  no palm normal), no constraint checked.

The receiving palm is turned up 10-40 deg, so facing it exactly would tip the mug: where the
constraints matter.

Every segment of both goes through the same path to the arm: the servo permit (signed, real
Ed25519), the workspace check and the gate (:meth:`MotionController.submit_servo`). The person
pulls once the hand is still, the arm has held still for ``pull_after_s`` and the object is
within ``reach_m`` of the hand (as the sim person does today). Figures: distance between the
presented human area and the hand at release, time from the hand stopping to the human area
within 3 cm of it, the mug's largest tilt and the blade's smallest angle to the person from lift
to release, gate refusals, and limit violations on the path the arm executed (1 kHz finite
differences across segment switches, against the Panda limits).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cli.main import command_group
from database.knowledge import load_knowledge
from services.llm_reasoner.constraints import constraints_for
from services.llm_reasoner.providers.offline import reason_task
from services.robot_bridge.drivers.person import Reach, random_reach
from services.robot_bridge.drivers.sim import SimArm
from services.robot_bridge.events import EventLog
from services.robot_bridge.hand import HandTracker
from services.robot_bridge.interpolation import cubic_hermite
from services.robot_bridge.kinematics import panda_ik, panda_tcp_pose
from services.robot_bridge.motion import MotionConfig, MotionController
from services.robot_bridge.retarget import RetargetConfig, Retargeter, presentation_pose, presented_point_grip
from services.robot_bridge.safety import PANDA_LIMITS
from services.robot_bridge.watchdog import ServiceWatch
from shared.object_state import pointing_angle_deg, pose_constraints, tilt_deg
from shared.robot import PANDA_READY_Q, lift_pose
from shared.signing import Signer, Verifier
from shared.wire.bridge import HeldObject, PoseConstraint, ServoPermit
from shared.wire.common import JointTrajectory

METHODS = ("retarget", "one_shot", "retarget_unconstrained")
#: The palm of a receiving hand, turned up this much (deg, drawn per reach).
PALM_UP_DEG = (10.0, 40.0)
ROBOT = "bench"
PLANNER_KEY = f"aft/{ROBOT}/grasp-planner/rpc/plan_handover"
#: Where the person's hand goes on average (world, m), and the planned handover pose's hand.
HAND_CENTRE = np.array([0.62, 0.0, 0.40])
#: Tick of the simulated bridge (its tree ticks at 50 Hz), s.
TICK_S = 0.02
AT_HAND_M = 0.03
#: A hand still moving this long after the one-shot presentation looked at it, s.
MOVING_AFTER_LOOK_S = 0.1


@dataclass(frozen=True)
class Case:
    """An object held in the gripper for a task, with its constraints made concrete."""

    name: str
    task: str
    held: HeldObject
    constraints: list[PoseConstraint]
    T_grasp: np.ndarray


def _case(name: str, task: str, grasp_world: np.ndarray, centre_below_m: float, parts: dict[str, np.ndarray],
          human_part: str) -> Case:
    """A top grasp at ``grasp_world`` (3,) of an object whose centre is ``centre_below_m`` below the
    TCP and whose part centres are offsets (3,) from it in the world; constraints from the offline
    reasoner's answer for (``name``, ``task``)."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # fingers along y, approach down
    T[:3, 3] = grasp_world
    centre = grasp_world - np.array([0.0, 0.0, centre_below_m])
    centres = {k: centre + v for k, v in parts.items()}
    table = load_knowledge()[0]
    answer = reason_task(table, name, task)
    constraints, missing = pose_constraints(constraints_for(table, answer.object_class, answer.task_function), T,
                                            centre, centres)
    if missing:
        raise RuntimeError(f"{name}: {missing}")
    R, t = T[:3, :3], T[:3, 3]
    held = HeldObject(centre_grip=R.T @ (centre - t), human_area_grip=R.T @ (centres[human_part] - t))
    return Case(name, task, held, constraints, T)


def bench_cases() -> list[Case]:
    """A mug to drink from (held by the body, the person's handle to the side) and a knife to cut
    with (held by the blade's spine near the bolster, the person's handle along it)."""
    return [
        _case("mug", "drink some coffee", np.array([0.45, -0.30, 0.14]), 0.05,
              {"body": np.zeros(3), "handle": np.array([0.0, 0.07, 0.0])}, "handle"),
        _case("knife", "cut the bread", np.array([0.45, -0.30, 0.06]), 0.01,
              {"blade": np.array([-0.07, 0.0, 0.0]), "handle": np.array([0.08, 0.0, 0.0])}, "handle"),
    ]


class VirtualClock:
    """The sim's clock, advanced by the bench (s)."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


@dataclass
class Episode:
    """One reach under one method: what happened and the executed segments ``(start_s, traj)``."""

    method: str
    case: str
    reach_index: int = 0
    #: When the hand was first looked at (one-shot: once the turn was over), s.
    first_look_s: float = float("nan")
    released: bool = False
    release_s: float = float("nan")
    distance_at_release_m: float = float("nan")
    hand_stop_to_at_hand_s: float | None = None
    hand_stop_s: float = float("nan")
    max_tilt_deg: float | None = None
    min_point_away_deg: float | None = None
    refusals: list[str] = field(default_factory=list)
    segments: list[tuple[float, JointTrajectory]] = field(default_factory=list)
    violating_segments: int = 0
    #: CPU time of each re-targeting step with its submission (the gate included), ms.
    step_ms: list[float] = field(default_factory=list)
    steps: int = 0
    pauses: int = 0


def _lift_q(case: Case) -> np.ndarray:
    res = panda_ik(lift_pose(case.T_grasp), PANDA_READY_Q, max_iterations=200)
    if not res.success:
        raise RuntimeError(f"{case.name}: the lift pose has no IK solution")
    return res.q


def run_episode(case: Case, reach: Reach, reach_delay_s: float, method: str, noise_seed: int, signer: Signer,
                verifier: Verifier, *, pull_after_s: float = 0.3, reach_m: float = 0.35,
                max_s: float = 12.0, reach_index: int = 0) -> Episode:
    """One simulated presentation (see the module docstring)."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, not {method!r}")
    clock = VirtualClock()
    q_lift = _lift_q(case)
    arm = SimArm(q_lift, clock=clock)
    motion = MotionController(arm, ROBOT, EventLog(), ServiceWatch(()), MotionConfig(keepalive_s=1.0), verifier)
    plan_id = f"{case.name}-{method}-{noise_seed}"
    permit = signer.signed(ServoPermit(plan_id=plan_id, centre_world=HAND_CENTRE, radius_m=0.45, z_min_m=0.1,
                                       valid_until_ns=time.time_ns() + int(600e9)),
                           valid_until_ns=time.time_ns() + int(600e9))
    verdict = motion.admit_permit(permit, key=PLANNER_KEY, plan_id=plan_id)
    if not verdict.ok:
        raise RuntimeError(f"the bench's permit was refused: {verdict.reason}")
    one_shot = method == "one_shot"
    config = (RetargetConfig(one_shot=True, max_step_m=np.inf, max_step_deg=np.inf) if one_shot
              else RetargetConfig())
    T_default = presentation_pose(panda_tcp_pose(q_lift), case.held, HAND_CENTRE, np.array([-1.0, 0.0, 0.0]),
                                  case.constraints)
    retargeter = Retargeter(case.held, case.constraints if method == "retarget" else [], permit, q_lift, config,
                            default_goal=T_default)
    tracker = HandTracker()
    rng = np.random.default_rng(noise_seed)
    out = Episode(method, case.name, reach_index, hand_stop_s=reach_delay_s + reach.end_s)
    p_grip, _ = presented_point_grip(case.held)
    still_since: float | None = None
    commander = f"bench:{plan_id}"
    last: tuple[float, JointTrajectory] | None = None
    for k in range(int(max_s / TICK_S)):
        t = clock.t = k * TICK_S
        motion.feed(commander)
        state = motion.supervise_once()
        moving = state.motion == "moving"
        hand_true = reach.position(max(0.0, t - reach_delay_s))
        presented = panda_tcp_pose(state.q) @ np.append(p_grip, 1.0)
        still_since = None if moving else (t if still_since is None else still_since)
        if (t >= out.hand_stop_s and still_since is not None and t - still_since >= pull_after_s
                and np.linalg.norm(presented[:3] - hand_true) <= reach_m):
            out.released, out.release_s = True, t
            out.distance_at_release_m = float(np.linalg.norm(presented[:3] - hand_true))
            break
        looking = t >= reach_delay_s and (not one_shot or (retargeter.steps > 0 and not moving and k > 1))
        if looking and not np.isfinite(out.first_look_s):
            out.first_look_s = t
        if looking:  # today's presentation takes the hand's position only
            tracker.observe(reach.observe(t - reach_delay_s, rng), None if one_shot else reach.palm_normal(), t)
        if not retargeter.due(t):
            continue
        qdd = (np.zeros(7) if last is None or not moving
               else cubic_hermite(last[1].t_s, last[1].q, last[1].qd, np.array([t - last[0]]))[2][0])
        t0 = time.thread_time()
        decision = retargeter.step(t, state.q, state.qd, qdd, tracker.latest(t), moving)
        if decision.trajectory is not None:
            verdict = motion.submit_servo(decision.trajectory, permit, commander=commander)
            if verdict.ok:
                last = (t, decision.trajectory)
                out.segments.append(last)
            else:
                out.refusals.append(f"{verdict.code}: {verdict.reason}")
        out.step_ms.append((time.thread_time() - t0) * 1000)
        out.pauses += decision.action == "pause"
    out.steps = retargeter.steps
    _measure_path(out, case, reach, reach_delay_s, q_lift)
    return out


def _executed_path(segments: list[tuple[float, JointTrajectory]], q_start: np.ndarray, end_s: float,
                   dt: float = 1e-3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The joints the arm followed every ``dt`` from 0 to ``end_s``: (M,) times, (M, 7) positions and
    the index of the segment in force at each tick (-1 before the first)."""
    times = np.arange(0.0, end_s + dt / 2, dt)
    q = np.tile(q_start, (len(times), 1))
    which = np.full(len(times), -1)
    for i, (t0, traj) in enumerate(segments):
        t1 = segments[i + 1][0] if i + 1 < len(segments) else end_s
        sel = (times >= t0 - 1e-9) & (times < t1 - 1e-9) if i + 1 < len(segments) else times >= t0 - 1e-9
        q[sel] = cubic_hermite(traj.t_s, traj.q, traj.qd, times[sel] - t0)[0]
        which[sel] = i
    return times, q, which


def _measure_path(out: Episode, case: Case, reach: Reach, reach_delay_s: float, q_lift: np.ndarray) -> None:
    if out.released:
        end_s = out.release_s
    else:
        end_s = out.segments[-1][0] + float(out.segments[-1][1].t_s[-1]) if out.segments else 0.0
    times, q, which = _executed_path(out.segments, q_lift, end_s)
    dt = times[1] - times[0] if len(times) > 1 else 1e-3
    vel = np.diff(q, axis=0) / dt
    acc = np.diff(vel, axis=0) / dt
    jerk = np.diff(acc, axis=0) / dt
    slack = 1.0 + 1e-3
    bad = np.zeros(len(times), dtype=bool)
    bad[1:] |= (np.abs(vel) > PANDA_LIMITS.qd_max * slack).any(axis=1)
    bad[2:] |= (np.abs(acc) > PANDA_LIMITS.qdd_max * slack).any(axis=1)
    bad[3:] |= (np.abs(jerk) > PANDA_LIMITS.jerk_max * slack).any(axis=1)
    bad |= ((q < PANDA_LIMITS.q_min - 1e-4) | (q > PANDA_LIMITS.q_max + 1e-4)).any(axis=1)
    out.violating_segments = len(set(which[bad].tolist()))
    p_grip, _ = presented_point_grip(case.held)
    every = max(1, round(0.01 / dt))
    tilts, angles, at_hand = [], [], None
    for i in range(0, len(times), every):
        T = panda_tcp_pose(q[i])
        hand = reach.position(max(0.0, times[i] - reach_delay_s))
        for c in case.constraints:
            if c.kind == "upright":
                tilts.append(tilt_deg(T, c.axis_grip))
            else:
                angles.append(pointing_angle_deg(T, c.axis_grip, case.held.centre_grip, hand))
        if (at_hand is None and times[i] >= out.hand_stop_s - 1e-9
                and np.linalg.norm((T @ np.append(p_grip, 1.0))[:3] - hand) <= AT_HAND_M):
            at_hand = times[i]
    out.max_tilt_deg = max(tilts) if tilts else None
    out.min_point_away_deg = min(angles) if angles else None
    out.hand_stop_to_at_hand_s = None if at_hand is None else max(0.0, at_hand - out.hand_stop_s)


def _stats(values: list[float], scale: float = 1.0, digits: int = 2) -> dict[str, float | None]:
    a = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=np.float64) * scale
    if not len(a):
        return {"median": None, "p95": None, "max": None, "n": 0}
    return {"median": round(float(np.median(a)), digits), "p95": round(float(np.percentile(a, 95)), digits),
            "max": round(float(a.max()), digits), "n": len(a)}


def summarise(episodes: list[Episode]) -> dict[str, Any]:
    """Figures per method over the episodes."""
    report: dict[str, Any] = {}
    for method in METHODS:
        eps = [e for e in episodes if e.method == method]
        if not eps:
            continue
        mugs = [e.max_tilt_deg for e in eps if e.max_tilt_deg is not None]
        knives = [e.min_point_away_deg for e in eps if e.min_point_away_deg is not None]
        step_ms = [x for e in eps for x in e.step_ms]
        report[method] = {
            "reaches": len(eps),
            "released": sum(e.released for e in eps),
            "distance_at_release_cm": _stats([e.distance_at_release_m for e in eps], 100.0),
            "hand_stop_to_at_hand_s": {**_stats([e.hand_stop_to_at_hand_s for e in eps if e.hand_stop_to_at_hand_s
                                                 is not None]),
                                       "never_within_3cm": sum(e.hand_stop_to_at_hand_s is None for e in eps)},
            "hand_stop_to_release_s": _stats([e.release_s - e.hand_stop_s for e in eps if e.released]),
            "mug_max_tilt_deg": round(max(mugs), 2) if mugs else None,
            "knife_min_blade_angle_to_person_deg": round(min(knives), 2) if knives else None,
            "segments": sum(len(e.segments) for e in eps),
            "gate_refusals": sum(len(e.refusals) for e in eps),
            "refusal_examples": sorted({r for e in eps for r in e.refusals})[:3],
            "segments_with_limit_violation": sum(e.violating_segments for e in eps),
            "pauses": sum(e.pauses for e in eps),
            "step_cpu_ms": _stats(step_ms, digits=3),
            "steps_per_s": round(sum(e.steps for e in eps) / max(sum(e.release_s for e in eps if e.released), 1e-9),
                                 2),
        }
    return report


def bench_handover(n_reaches: int = 50, seed: int = 0) -> dict[str, Any]:
    """``n_reaches`` reaches, both methods on each (alternating which goes first); the report."""
    load_before = os.getloadavg()
    t_start = time.perf_counter()
    cases = bench_cases()
    signer = Signer.generate()
    verifier = Verifier([signer.public_key])
    rng = np.random.default_rng(seed)
    episodes: list[Episode] = []
    for i in range(n_reaches):
        case = cases[i % len(cases)]
        reach = random_reach(rng, HAND_CENTRE, palm_up_deg=PALM_UP_DEG)
        delay = float(rng.uniform(0.0, 0.6))
        noise_seed = int(rng.integers(2**31))
        for method in (METHODS if i % 2 == 0 else METHODS[::-1]):
            episodes.append(run_episode(case, reach, delay, method, noise_seed, signer, verifier, reach_index=i))
    report = summarise(episodes)
    # the reaches where today's presentation looked at a hand still moving (the case it cannot follow)
    moving = {e.reach_index for e in episodes
              if e.method == "one_shot" and e.first_look_s < e.hand_stop_s - MOVING_AFTER_LOOK_S}
    subset = summarise([e for e in episodes if e.reach_index in moving])
    r, o = report.get("retarget"), report.get("one_shot")
    targets = None
    if r and o:
        targets = {
            "median_distance_le_3cm": (r["distance_at_release_cm"]["median"] or np.inf) <= 3.0,
            "no_gate_refusal": r["gate_refusals"] == 0,
            "no_limit_violation": r["segments_with_limit_violation"] == 0,
            "mug_tilt_le_15deg": r["mug_max_tilt_deg"] is None or r["mug_max_tilt_deg"] <= 15.0,
            "blade_ge_60deg_from_person": (r["knife_min_blade_angle_to_person_deg"] is None
                                           or r["knife_min_blade_angle_to_person_deg"] >= 60.0),
        }
    return {"reaches": n_reaches, "seed": seed, "methods": report, "targets": targets,
            "hand_moving_when_one_shot_looked": {
                "reaches": len(moving), "distance_at_release_cm": {
                    m: subset[m]["distance_at_release_cm"] for m in subset}},
            "cases": [{"object": c.name, "task": c.task,
                       "constraints": [{"kind": k.kind, "part": k.part, "bound_deg": k.bound_deg}
                                       for k in c.constraints]} for c in cases],
            "wall_s": round(time.perf_counter() - t_start, 1),
            "load_average": {"before": [round(x, 2) for x in load_before],
                             "after": [round(x, 2) for x in os.getloadavg()]}}


def cmd_bench_handover(args: argparse.Namespace) -> int:
    report = bench_handover(args.reaches, args.seed)
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"{report['reaches']} simulated reaches (seed {report['seed']}), every method on each, alternating "
          f"which goes first; {report['wall_s']} s; load average {report['load_average']['before']} -> "
          f"{report['load_average']['after']}")
    print(f"{'method':<22} {'release cm p50/p95':>19} {'at hand s p50/p95 (never)':>26} {'mug tilt':>9} "
          f"{'blade':>7} {'segments':>9} {'refused':>8} {'violations':>11}")
    for method, m in report["methods"].items():
        d, h = m["distance_at_release_cm"], m["hand_stop_to_at_hand_s"]
        print(f"{method:<22} {d['median']!s:>9}/{d['p95']!s:<9} {h['median']!s:>11}/{h['p95']!s:<6} "
              f"({h['never_within_3cm']}) {m['mug_max_tilt_deg']!s:>9} {m['knife_min_blade_angle_to_person_deg']!s:>7} "
              f"{m['segments']:>9} {m['gate_refusals']:>8} {m['segments_with_limit_violation']:>11}")
    sub = report["hand_moving_when_one_shot_looked"]
    print(f"{sub['reaches']} reaches where the hand still moved when the one-shot looked, release cm p50/p95: "
          + ", ".join(f"{m} {d['median']}/{d['p95']}" for m, d in sub["distance_at_release_cm"].items()))
    if report["targets"]:
        print("targets: " + ", ".join(f"{k} {'met' if v else 'NOT met'}" for k, v in report["targets"].items()))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = command_group(sub, "bench", "benchmarks").add_parser(
        "handover", help="following the hand while presenting vs presenting once, simulated reaches")
    p.add_argument("--reaches", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench_handover)
