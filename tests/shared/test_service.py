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


async def test_a_service_warms_up_after_its_shared_memory_and_before_it_serves(router_endpoint, caplog):
    """``warm_up`` runs once setup has built the service and the bus has warmed its shared memory,
    while the service is still starting: nothing answers its requests yet and it is not alive."""
    import logging

    from services.llm_reasoner.service import ReasonerService
    from services.llm_reasoner.settings import ReasonerSettings
    from shared.bus import NoResponder
    from shared.channels import TASK
    from shared.wire.reasoner import TaskRequest

    seen: dict[str, object] = {}

    class Recording(ReasonerService):
        async def warm_up(self) -> None:
            seen["status"] = self.status
            seen["set_up"] = self.reasoner is not None
            seen["shared_memory_warmed"] = any("shared memory warmed" in r.getMessage() for r in caplog.records)
            async with await Bus.open(client_settings(router_endpoint), "t") as bus:
                try:
                    await bus.call(TASK, TaskRequest(object_name="mug", task_text="drink"), timeout_s=2.0)
                except NoResponder:
                    seen["answered"] = False
                else:
                    seen["answered"] = True
                seen["alive"] = ("llm-reasoner", "w1") in await bus.alive()
            await super().warm_up()

    caplog.set_level(logging.DEBUG, logger="shared.bus")
    async with running(Recording, peer_settings(router_endpoint, instance="w1"),
                       ReasonerSettings(provider="offline", audit_log="off")) as svc:
        assert svc.status == "ok"
    assert seen == {"status": "starting", "set_up": True, "shared_memory_warmed": True, "answered": False,
                    "alive": False}
