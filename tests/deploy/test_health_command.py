"""``aft-handover health SERVICE``: the exit codes container health checks rely on (plain TCP)."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys

from shared.bus import Bus
from shared.channels import health
from shared.settings import free_port
from shared.wire.common import HealthReply, HealthRequest
from tests.helpers import REPO, client_settings


async def run_health(*args: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "cli.main", "health", *args]
    return await asyncio.to_thread(subprocess.run, cmd, cwd=REPO, capture_output=True, text=True, timeout=60)


async def test_exit_codes_follow_the_health_reply(router_endpoint):
    status = {"now": "starting"}

    async def answer(request: HealthRequest, ctx) -> HealthReply:
        return HealthReply(service="transfer", instance="t1", version="0", uptime_s=1.0, status=status["now"])

    async with await Bus.open(client_settings(router_endpoint), "transfer") as bus:
        bus.serve(health("transfer"), answer)
        starting = await run_health("transfer", "--endpoint", router_endpoint)
        assert starting.returncode == 1, starting.stderr
        assert starting.stdout.startswith("transfer starting instance=t1")
        status["now"] = "ok"
        ok = await run_health("transfer", "--endpoint", router_endpoint, "--json")
        assert ok.returncode == 0, ok.stderr
        assert json.loads(ok.stdout)["status"] == "ok"
        missing = await run_health("perception", "--endpoint", router_endpoint, "--timeout", "1")
        assert missing.returncode == 2 and "no answer" in missing.stderr


async def test_no_router_is_no_answer():
    out = await run_health("robot-bridge", "--endpoint", f"tcp/127.0.0.1:{free_port()}", "--timeout", "1")
    assert out.returncode == 2 and "no answer" in out.stderr
