"""The onboard/offboard split over mutual TLS on loopback, with the shipped configs and policy.

One router process (``router-tls.json5``) and the five services as separate processes, each a
client of the router with its role's certificate: robot-bridge and perception onboard,
llm-reasoner and transfer offboard, grasp-planner with the planner's. Nothing else joins them.
The router-outage test runs last: it kills the router and restarts it on the same port.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import secrets
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh

from cli.certs import LEAVES, Leaf, issue_leaf, make_ca, signing_env
from cli.deploy import health_settings, probe
from shared.bus import Bus, BusError, NoResponder, RemoteError
from shared.channels import SERVICES, health, rpc, stream
from shared.pipeline import Pipeline
from shared.settings import free_port
from shared.signing import Signer
from shared.wire.bridge import (
    BridgeStatusReply,
    BridgeStatusRequest,
    ExecuteRequest,
    HandoverRequest,
    MotionHeartbeat,
)
from shared.wire.common import HealthReply, HealthRequest
from shared.wire.reasoner import TaskRequest
from tests.deploy.split import RouterProcess, eventually, open_client, spawn_service
from tests.helpers import HAMMER_ONLY_TRANSFER, REPO, stop_process, wait_alive
from tests.robot_bridge.scripted import min_jerk

#: Stands for the reasoner's provider key: it must never show up on the onboard side.
API_KEY = f"sk-test-{secrets.token_hex(12)}"


@dataclass
class Split:
    configs: Path
    endpoint: str
    router: RouterProcess
    services: dict[str, subprocess.Popen[bytes]]
    logs: Path

    def log(self, service: str) -> str:
        return (self.logs / f"{service}.log").read_text(errors="replace")


async def healthy(bus: Bus, services: tuple[str, ...] = SERVICES) -> dict[str, HealthReply]:
    replies = await asyncio.gather(*(bus.call(health(s), HealthRequest(), timeout_s=5.0) for s in services))
    return dict(zip(services, replies, strict=True))


async def all_ok(bus: Bus) -> dict[str, HealthReply] | None:
    replies = await healthy(bus)
    return replies if all(r.status == "ok" for r in replies.values()) else None


@pytest.fixture(scope="module")
def split(configs: Path, pki: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Split]:
    endpoint = f"tls/127.0.0.1:{free_port()}"
    logs = tmp_path_factory.mktemp("logs")
    router = RouterProcess(configs, endpoint)
    router.start()
    keys = signing_env(pki)  # each process gets only its own key files
    env = {"llm-reasoner": {"AFT_LLM_API_KEY": API_KEY},
           "grasp-planner": {"AFT_GRASP_SIGNING_KEY": keys["AFT_GRASP_SIGNING_KEY"]},
           "robot-bridge": {k: keys[k] for k in ("AFT_BRIDGE_PLANNER_KEY", "AFT_BRIDGE_SIGNING_KEY")},
           # the transport is under test here, not the network: the lookup that needs no weights, on the
           # one exemplar the screwdriver for hammering is planned with
           "transfer": {"AFT_TRANSFER_METHOD": "xyz_nearest", "AFT_TRANSFER_THREADS": "1", **HAMMER_ONLY_TRANSFER}}
    services = {s: spawn_service(configs, s, endpoint, logs / f"{s}.log", env.get(s)) for s in SERVICES}
    stack = Split(configs, endpoint, router, services, logs)
    try:
        async def ready(bus: Bus) -> dict[str, HealthReply] | None:
            dead = {s: p.returncode for s, p in services.items() if p.poll() is not None}
            if dead:
                tails = {s: stack.log(s)[-1500:] for s in dead}
                pytest.fail(f"split processes exited: {dead}; logs: {json.dumps(tails, indent=1)}")
            with contextlib.suppress(BusError):
                return await all_ok(bus)
            return None

        async def wait() -> None:
            async with await open_client(configs, "onboard", endpoint, "probe") as bus:
                await eventually(lambda: ready(bus), 150.0, 0.5)

        asyncio.run(wait())
        yield stack
    finally:
        for proc in services.values():
            stop_process(proc)
        router.stop()


# --------------------------------------------------------------------------------------------------
# the round trip
# --------------------------------------------------------------------------------------------------


async def test_every_service_answers_health_through_the_tls_router_from_both_sides(split):
    for role in ("onboard", "offboard", "planner"):
        async with await open_client(split.configs, role, split.endpoint, "probe") as bus:
            replies = await healthy(bus)
            assert {s: r.status for s, r in replies.items()} == dict.fromkeys(SERVICES, "ok")
            assert await wait_alive(bus, lambda alive: {service for service, _ in alive} == set(SERVICES))
    assert replies["robot-bridge"].instance == "onboard-robot-bridge"
    assert replies["grasp-planner"].instance == "planner-grasp-planner"


def test_the_offboard_services_warm_their_shared_memory_through_the_policy_and_the_bridge_maps_none(split):
    """The router is on loopback here, so every service but the bridge (no shared memory onboard) warms
    its pool through it before it declares itself alive; the policy lets the warm-up key through."""
    warmed = {s for s in SERVICES if "(shared memory warmed in" in split.log(s)}
    assert warmed == set(SERVICES) - {"robot-bridge"}
    assert not any("shared memory not warmed" in split.log(s) for s in SERVICES)


async def test_reasoner_answers_onboard_without_its_provider_key(split):
    async with await open_client(split.configs, "onboard", split.endpoint, "robot-bridge") as bus:
        task = await bus.call(rpc("llm-reasoner", "task"), TaskRequest(object_name="mug", task_text="drink"))
        assert task.human_parts
        seen = [task.model_dump_json(), *(r.model_dump_json() for r in (await healthy(bus)).values())]
    assert not any(API_KEY in text for text in seen)


def test_health_and_status_commands_work_over_tls(split):
    env = {**os.environ, "AFT_ZENOH_CONFIG": str(split.configs / "onboard-tls.json5")}
    cli = [sys.executable, "-m", "cli.main"]
    answer = subprocess.run([*cli, "health", "transfer", "--endpoint", split.endpoint, "--json"], cwd=REPO,
                            env=env, capture_output=True, text=True, timeout=60)
    assert answer.returncode == 0, answer.stderr
    assert json.loads(answer.stdout)["service"] == "transfer"
    status = subprocess.run([*cli, "status", "--endpoint", split.endpoint, "--json"], cwd=REPO, env=env,
                            capture_output=True, text=True, timeout=60)
    assert status.returncode == 0, status.stderr
    assert all(v["alive"] and v["health"] == "ok" for v in json.loads(status.stdout).values())


SCENE = REPO / "database" / "scenes" / "screwdriver_table.npz"


async def _command_handover(bus: Bus) -> str:
    reply = await bus.call(rpc("robot-bridge", "handover"),
                           HandoverRequest(object_name="screwdriver", task="hammer a nail", scene=str(SCENE)))
    assert reply.accepted
    return reply.handover_id


async def test_a_full_plan_and_a_handover_complete_across_the_split(split):
    """Onboard asks, offboard plans (the paper's screwdriver-to-hammer case), the bridge hands over."""
    from cli.plan import frame_of

    async with await open_client(split.configs, "onboard", split.endpoint, "operator") as bus:
        result = await Pipeline(bus).plan(frame_of(SCENE), "screwdriver", "hammer a nail")
        summary = result.summary()
        assert summary["exemplar"] is not None and summary["grasp"]["n_candidates"] > 0
        assert set(summary["timings_ms"]) >= {"perception", "transfer", "grasp_planning", "handover_pose"}
        handover_id = await _command_handover(bus)
        done = await eventually(lambda: _ended(bus, handover_id), 60.0, 0.2)
    assert done.state == "succeeded", done.reason


# --------------------------------------------------------------------------------------------------
# refusals
# --------------------------------------------------------------------------------------------------


def _config_with_tls(tmp_path: Path, name: str, tls: dict[str, object]) -> Path:
    path = tmp_path / f"{name}.json5"
    path.write_text(json.dumps({"mode": "client", "scouting": {"multicast": {"enabled": False}},
                                "transport": {"link": {"tls": tls}}}))
    return path


async def test_clients_without_a_valid_certificate_are_refused(split, pki, tmp_path):
    """A certificate from another CA (even with the bridge's name) and no client certificate are
    refused at connect; our CA's certificate for a role the policy does not know gets nothing."""
    rogue = tmp_path / "rogue"
    rogue.mkdir()
    rogue_ca = make_ca(rogue)
    onboard = next(leaf for leaf in LEAVES if leaf.name == "onboard")
    issue_leaf(rogue, onboard, rogue_ca)
    issue_leaf(tmp_path, Leaf("visitor", "aft-visitor"), (pki / "ca.pem", pki / "ca.key"))
    tls = {"root_ca_certificate": str(pki / "ca.pem"), "enable_mtls": True}

    def client_cert(folder: Path, name: str) -> dict[str, str]:
        return {"connect_private_key": str(folder / f"{name}.key"), "connect_certificate": str(folder / f"{name}.pem")}

    configs = {
        "other CA": _config_with_tls(tmp_path, "rogue", {**tls, **client_cert(rogue, "onboard")}),
        "no client certificate": _config_with_tls(tmp_path, "anonymous", tls),
        "unknown role": _config_with_tls(tmp_path, "visitor", {**tls, **client_cert(tmp_path, "visitor")}),
    }
    for config in configs.values():
        with pytest.raises((BusError, zenoh.ZError)):
            await probe(health_settings(split.endpoint, str(config), None, 2.0), "robot-bridge", 2.0)
    assert (await probe(health_settings(split.endpoint, str(split.configs / "onboard-tls.json5"), None, 2.0),
                        "robot-bridge", 2.0))["status"] == "ok"
    refused = subprocess.run([sys.executable, "-m", "cli.main", "health", "robot-bridge", "--endpoint",
                              split.endpoint, "--config", str(configs["other CA"]), "--timeout", "2"], cwd=REPO,
                             capture_output=True, text=True, timeout=60)
    assert refused.returncode == 2 and "no answer" in refused.stderr, (refused.stdout, refused.stderr)


async def test_only_the_planner_reaches_the_motion_keys(split, pki):
    signer = Signer.from_file(pki / "planner-ed25519.key")  # the planner's own: its heartbeats are not ignored

    def beat(plan_id: str) -> MotionHeartbeat:
        return signer.signed(MotionHeartbeat(plan_id=plan_id), valid_for_s=2.0)

    heartbeat = stream("robot-bridge", "heartbeat")
    execute = rpc("robot-bridge", "execute")
    async with contextlib.AsyncExitStack() as stack:
        listener = await stack.enter_async_context(await open_client(split.configs, "onboard", split.endpoint))
        planner = await stack.enter_async_context(
            await open_client(split.configs, "planner", split.endpoint, "grasp-planner"))
        # valid certificates of roles that may not command motion; were their heartbeats to reach
        # the bridge, its own sender check would log them as ignored
        intruders = {role: await stack.enter_async_context(await open_client(
            split.configs, role, split.endpoint, "intruder")) for role in ("offboard", "onboard")}
        beats = listener.subscribe(heartbeat, queue_size=64)

        async def subscribed() -> bool:  # the subscription has reached the router
            await planner.publish(heartbeat, beat("warm-up"))
            return await _has(beats, 1)

        await eventually(subscribed, 20.0)

        # heartbeats: the planner's arrive, nobody else's
        for round_ in range(5):
            for role, bus in intruders.items():
                await bus.publish(heartbeat, MotionHeartbeat(plan_id=f"{role}-{round_}"))
            await planner.publish(heartbeat, beat(f"planner-{round_}"))
        await eventually(lambda: _has(beats, 5), 5.0)
        await asyncio.sleep(0.3)
        received = {msg.plan_id for msg, _ in _drain(beats)} - {"warm-up"}
        assert received == {f"planner-{i}" for i in range(5)}

        # execute: an intruder's query never reaches the bridge; the planner's does (and the bridge's
        # gate answers it: this trajectory expired)
        status = await planner.call(rpc("robot-bridge", "status"), BridgeStatusRequest())
        stale = min_jerk(status.q, status.q, valid_for_s=-1.0, plan_id="stale", signer=signer)
        for bus in intruders.values():
            with pytest.raises(NoResponder):
                await bus.call(execute, ExecuteRequest(trajectory=stale), timeout_s=2.0)
        with pytest.raises(RemoteError) as refused:
            await planner.call(execute, ExecuteRequest(trajectory=stale), timeout_s=2.0)
        assert refused.value.code == "TRAJECTORY_EXPIRED"

        # replies on the planner's keys: only the planner's role may serve them
        async def impostor(request: HealthRequest, ctx) -> HealthReply:
            return HealthReply(service="grasp-planner", instance="impostor", version="0", uptime_s=0.0)

        intruders["offboard"].serve(health("grasp-planner"), impostor, robot="r-impostor")
        planner.serve(health("grasp-planner"), impostor, robot="r-planner")
        served = await eventually(lambda: listener.call(health("grasp-planner"), HealthRequest(), robot="r-planner",
                                                        timeout_s=2.0), 20.0)
        assert served.instance == "impostor"  # the same handler, served by the planner's role
        with pytest.raises(NoResponder):
            await listener.call(health("grasp-planner"), HealthRequest(), robot="r-impostor", timeout_s=2.0)
    assert "heartbeat ignored" not in split.log("robot-bridge")


async def _has(sub, n: int) -> bool:
    return sub.queue.qsize() >= n


def _drain(sub) -> list:
    items = []
    while not sub.queue.empty():
        items.append(sub.queue.get_nowait())
    return items


# --------------------------------------------------------------------------------------------------
# router outage (last: it restarts the router)
# --------------------------------------------------------------------------------------------------


async def _bridge_status(bus: Bus, handover_id: str | None = None) -> BridgeStatusReply:
    return await bus.call(rpc("robot-bridge", "status"), BridgeStatusRequest(handover_id=handover_id), timeout_s=5.0)


async def _moving(bus: Bus) -> bool:
    return (await _bridge_status(bus)).motion == "moving"


async def _ended(bus: Bus, handover_id: str) -> BridgeStatusReply | None:
    status = await _bridge_status(bus, handover_id)
    return status if status.state in ("succeeded", "aborted") else None


async def test_router_outage_stops_motion_reports_it_and_the_handover_resumes(split):
    async with await open_client(split.configs, "onboard", split.endpoint, "operator") as probe:
        first = await _command_handover(probe)
        await eventually(lambda: _moving(probe), 30.0, 0.05)

        split.router.kill()
        t_kill = time.monotonic()
        await asyncio.sleep(1.5)
        with pytest.raises(BusError):
            await _bridge_status(probe)  # no path to the bridge while the router is down
        split.router.start()

        await eventually(lambda: all_ok(probe), 60.0, 0.3)
        back_after_s = time.monotonic() - t_kill
        # the interrupted handover resumes from where the arm stopped and completes
        interrupted = await eventually(lambda: _ended(probe, first), 60.0, 0.2)
        assert interrupted.state == "succeeded", interrupted.reason
        assert not interrupted.outage

        log = split.log("robot-bridge")
        for service in (s for s in SERVICES if s != "robot-bridge"):  # the router took them all away
            assert f"event outage {service} gone" in log
            assert f"event outage {service} back" in log
        assert " stopped offboard services gone: " in log  # the safety stop of the arm
        assert " paused stopped: offboard services gone" in log  # the tree waited for the services
        assert " resuming planning the rest of " in log  # and re-planned from where the arm stood

        second = await _command_handover(probe)
        after = await eventually(lambda: _ended(probe, second), 60.0, 0.2)
        assert after.state == "succeeded", after.reason
    assert all(p.poll() is None for p in split.services.values()), "a service restarted or died"
    print(f"router outage: all five healthy again {back_after_s:.1f} s after the kill")
