"""The onboard/offboard split on loopback: the shipped configs pointed at test certificates, a
router process that can be killed and restarted on its port, services and clients per role."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
import time
from pathlib import Path

from shared.bus import Bus
from shared.settings import BusSettings
from tests.helpers import REPO, stop_process

DEPLOY = REPO / "deploy"
#: Where the shipped configs expect the certificates (the compose file mounts them there).
CERTS_DIR_IN_CONFIGS = "/etc/aft-handover/certs"

#: Which config each process of the split uses, by service.
ROLE_OF_SERVICE = {"robot-bridge": "onboard", "perception": "onboard", "llm-reasoner": "offboard",
                   "transfer": "offboard", "grasp-planner": "planner"}


def render_configs(certs: Path, out: Path) -> Path:
    """Copies of ``deploy/*.json5`` in ``out`` with the certificate directory replaced by ``certs``."""
    out.mkdir(parents=True, exist_ok=True)
    for src in DEPLOY.glob("*.json5"):
        (out / src.name).write_text(src.read_text().replace(CERTS_DIR_IN_CONFIGS, str(certs)))
    return out


def role_settings(configs: Path, role: str, endpoint: str) -> BusSettings:
    """A client of the router at ``endpoint`` with ``<role>-tls.json5`` (its certificate)."""
    return BusSettings(mode="client", connect=[endpoint], zenoh_config=configs / f"{role}-tls.json5",
                       connect_timeout_s=5.0)


async def open_client(configs: Path, role: str, endpoint: str, name: str = "client") -> Bus:
    return await Bus.open(role_settings(configs, role, endpoint), name)


class RouterProcess:
    """``aft-handover router --config router-tls.json5`` as a child process on a fixed port."""

    def __init__(self, configs: Path, endpoint: str) -> None:
        self.config = configs / "router-tls.json5"
        self.endpoint = endpoint
        self.proc: subprocess.Popen[str] | None = None

    def start(self, timeout_s: float = 20.0) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "cli.main", "router", "--config", str(self.config), "--listen", self.endpoint],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        deadline = time.monotonic() + timeout_s
        line = ""
        while "router listening" not in line:
            line = self.proc.stdout.readline() if self.proc.stdout else ""
            if (not line and self.proc.poll() is not None) or time.monotonic() > deadline:
                raise RuntimeError(f"router did not start on {self.endpoint}: {line!r}")

    def kill(self) -> None:
        """SIGKILL: the link drops without goodbye, as when the offboard host vanishes."""
        assert self.proc is not None
        self.proc.kill()
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc is not None:
            stop_process(self.proc)  # type: ignore[arg-type]


def spawn_service(configs: Path, service: str, endpoint: str, log: Path,
                  env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
    """``python -m services.<service>`` as a TLS client with its role's config and certificate;
    stdout and stderr (INFO) go to ``log``."""
    role = ROLE_OF_SERVICE[service]
    cmd = [sys.executable, "-m", f"services.{service.replace('-', '_')}", "--mode", "client",
           "--instance", f"{role}-{service}", "--connect", endpoint]
    full_env = {**os.environ, "PYTHONPATH": str(REPO), "AFT_LOG_LEVEL": "INFO",
                "AFT_ZENOH_CONFIG": str(configs / f"{role}-tls.json5"), **(env or {})}
    with log.open("wb") as out:
        return subprocess.Popen(cmd, cwd=REPO, stdout=out, stderr=subprocess.STDOUT, env=full_env)


async def eventually(check, timeout_s: float, period_s: float = 0.2):
    """Await ``check()`` until it returns a truthy value (exceptions count as not yet); returns it."""
    deadline = time.monotonic() + timeout_s
    last: object = None
    while time.monotonic() < deadline:
        try:
            result = await check()
            if result:
                return result
            last = result
        except Exception as exc:
            last = exc
        await asyncio.sleep(period_s)
    raise TimeoutError(f"not true after {timeout_s:g} s (last: {last!r})")
