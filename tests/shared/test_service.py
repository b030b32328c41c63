from __future__ import annotations

import json
import subprocess
import sys

from shared.bus import Bus
from shared.channels import health
from shared.settings import BusSettings, load_settings
from shared.wire.common import HealthRequest
from tests.helpers import REPO, client_settings, peer_settings, running, spawn, stop_process, wait_alive, wait_healthy


async def test_service_answers_health_and_declares_liveliness(router_endpoint):
    from services.perception.service import PerceptionService

    async with running(PerceptionService, peer_settings(router_endpoint, instance="p1")) as svc:
        assert svc.status == "ok"
        async with await Bus.open(client_settings(router_endpoint), "t") as bus:
            reply = await bus.call(health("perception"), HealthRequest())
            assert (reply.service, reply.instance, reply.status) == ("perception", "p1", "ok")
            assert reply.rss_mb > 0
            assert await wait_alive(bus, lambda alive: ("perception", "p1") in alive)


async def test_service_process_shuts_down_gracefully_on_sigterm(router_endpoint):
    proc = spawn("services.llm_reasoner", peer_settings(router_endpoint, instance="r1"))
    try:
        async with await Bus.open(client_settings(router_endpoint), "t") as bus:
            await wait_healthy(bus, "llm-reasoner", timeout_s=60)
    finally:
        assert stop_process(proc) == 0


def test_robot_bridge_imports_neither_torch_nor_open3d():
    code = "import sys, services.robot_bridge.service, services.robot_bridge.__main__; " \
           "print([m for m in ('torch', 'open3d') if m in sys.modules])"
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_settings_from_env_and_overrides(tmp_path):
    env = {"AFT_ROBOT": "franka2", "AFT_CONNECT": "tcp/127.0.0.1:1,tcp/127.0.0.1:2", "AFT_MODE": "client"}
    s = load_settings(BusSettings, env, instance="x")
    assert (s.robot, s.mode, s.connect, s.instance) == ("franka2", "client", ["tcp/127.0.0.1:1",
                                                                              "tcp/127.0.0.1:2"], "x")
    cfg = tmp_path / "z.json5"
    cfg.write_text('{ mode: "peer", connect: { endpoints: ["tcp/127.0.0.1:7"] }, // comment\n }')
    s = load_settings(BusSettings, {"AFT_ZENOH_CONFIG": str(cfg)})
    conf = json.loads(s.to_zenoh().get_json("connect/endpoints"))
    assert conf == ["tcp/127.0.0.1:7"]
    assert json.loads(s.to_zenoh().get_json("scouting/multicast/enabled")) is False
