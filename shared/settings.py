"""Settings: a Zenoh config file plus ``AFT_*`` environment variables plus command-line flags.

Precedence, lowest first: the model's defaults, the Zenoh JSON5 file (``AFT_ZENOH_CONFIG``) for
transport keys, ``AFT_*`` variables, explicit keyword overrides (command-line flags).
Service-specific settings are pydantic models with their own prefix (``AFT_LLM_PROVIDER`` ...),
read by :func:`load_settings`.
"""

from __future__ import annotations

import json
import os
import typing
import uuid
from pathlib import Path
from typing import Any, ClassVar, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field

S = TypeVar("S", bound="EnvSettings")


class EnvSettings(BaseModel):
    """A settings model read from ``<ENV_PREFIX><FIELD>`` variables (list fields: comma-separated)."""

    model_config = ConfigDict(extra="forbid")
    ENV_PREFIX: ClassVar[str] = "AFT_"


def _parse_env(raw: str, annotation: Any) -> Any:
    raw = raw.strip()
    if raw[:1] in "[{":
        return json.loads(raw)
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    is_list = origin is list or any(typing.get_origin(a) is list for a in args)
    if is_list:
        return [part.strip() for part in raw.split(",") if part.strip()]
    return raw


def load_settings(model: type[S], env: dict[str, str] | None = None, /, **overrides: Any) -> S:
    """Build ``model`` from its defaults, the environment and ``overrides`` (``None`` = not given).

    ``model`` and ``env`` are positional-only so that settings fields of those names can be overridden.
    """
    env = os.environ if env is None else env
    values: dict[str, Any] = {}
    for name, info in model.model_fields.items():
        var = f"{model.ENV_PREFIX}{name.upper()}"
        if var in env and env[var] != "":
            values[name] = _parse_env(env[var], info.annotation)
    values.update({k: v for k, v in overrides.items() if v is not None})
    return model.model_validate(values)


class BusSettings(EnvSettings):
    """Where this process joins the bus. Env: ``AFT_ROBOT``, ``AFT_MODE``, ``AFT_CONNECT``,
    ``AFT_LISTEN``, ``AFT_ZENOH_CONFIG``, ``AFT_INSTANCE``, ``AFT_MULTICAST``, ``AFT_SHARED_MEMORY``,
    ``AFT_PAYLOAD_BUFFERS``."""

    robot: str = Field(default="r1", pattern=r"^[A-Za-z0-9_\-]+$")
    #: zenoh mode; ``None`` keeps the config file's (``peer`` without a file).
    mode: Literal["peer", "client", "router"] | None = None
    #: Endpoints to dial; ``None`` keeps the config file's (or the local default).
    connect: list[str] | None = None
    #: Endpoints to listen on; ``None`` keeps the config file's (or the mode's local default).
    listen: list[str] | None = None
    zenoh_config: Path | None = None
    instance: str = Field(default_factory=lambda: uuid.uuid4().hex[:8], pattern=r"^[A-Za-z0-9_\-]+$")
    multicast: bool = False
    #: Seconds to wait for the first connection to a ``connect`` endpoint when the process starts.
    connect_timeout_s: float = 10.0
    #: zenoh's shared-memory transport to processes on the same host (``None``: the file's or zenoh's
    #: default, on). Payloads over 3 KB then travel in the sender's 16 MiB pool, which the receiver
    #: maps: its RSS (RssShmem) grows once by the pool of each process that sent it something large.
    shared_memory: bool | None = None
    #: What this process does with freed payload-sized buffers (``shared.bus.set_payload_buffers``):
    #: ``recycle`` (kept for the next message, in one malloc arena, handed back shortly after a large
    #: request) or ``release`` (buffers of 1 MiB and more handed back to the OS at once). Trade-offs
    #: measured: deploy/README, "Memory under decoding bombs".
    payload_buffers: Literal["recycle", "release"] = "recycle"

    def zenoh_config_json(self) -> dict[str, Any]:
        """The config keys this process sets on top of the file, as path -> JSON value. zenoh's receive
        path drops a message longer than the largest any channel allows (it would otherwise assemble
        up to 1 GiB before the channel's size check could refuse it)."""
        from shared.channels import max_message_bytes

        keys: dict[str, Any] = {"scouting/multicast/enabled": self.multicast,
                                "transport/link/rx/max_message_size": max_message_bytes()}
        if self.shared_memory is not None:
            keys["transport/shared_memory/enabled"] = self.shared_memory
        mode = self.effective_mode()
        if self.mode is not None or self.zenoh_config is None:
            keys["mode"] = mode
        connect = self.connect
        listen = self.listen
        if self.zenoh_config is None:
            connect = ["tcp/127.0.0.1:7447"] if connect is None and mode != "router" else connect
            if listen is None:
                listen = {"router": ["tcp/127.0.0.1:7447"], "peer": ["tcp/127.0.0.1:0"], "client": []}[mode]
        if connect is not None:
            keys["connect/endpoints"] = connect
        if listen is not None:
            keys["listen/endpoints"] = listen
        if mode == "client" and (self.zenoh_config is None or self.mode is not None):
            # keep retrying the router instead of failing at open; the service decides when to give up
            keys["connect/timeout_ms"] = {"client": int(self.connect_timeout_s * 1000)}
            keys["connect/exit_on_failure"] = {"client": False}
        return keys

    def effective_mode(self) -> str:
        """The mode this process runs in: the explicit one, else the config file's, else ``peer``."""
        if self.mode is not None:
            return self.mode
        if self.zenoh_config is not None:
            import zenoh

            mode = json.loads(zenoh.Config.from_file(str(self.zenoh_config)).get_json("mode") or "null")
            if mode in ("peer", "client", "router"):
                return mode
        return "peer"

    def to_zenoh(self) -> Any:
        """A ``zenoh.Config`` (imported lazily so settings stay importable without zenoh)."""
        import zenoh

        conf = zenoh.Config.from_file(str(self.zenoh_config)) if self.zenoh_config else zenoh.Config()
        for key, value in self.zenoh_config_json().items():
            conf.insert_json5(key, json.dumps(value))
        return conf


class OnboardBusSettings(BusSettings):
    """:class:`BusSettings` of a process on the robot's computer (the bridge): bounded memory before
    throughput. No shared memory (the offboard services run on another host anyway) and freed
    payloads go back to the OS, so that what it is sent leaves its RSS where it was (the price: a
    multi-MB message costs tens of ms more, see ``shared.bus.set_payload_buffers``). Env as
    :class:`BusSettings` (``AFT_SHARED_MEMORY``, ``AFT_PAYLOAD_BUFFERS``)."""

    shared_memory: bool | None = False
    payload_buffers: Literal["recycle", "release"] = "release"


def default_data_dir() -> Path:
    """``../shared/data`` beside the checkout, or ``AFT_DATA_DIR``."""
    env = os.environ.get("AFT_DATA_DIR")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[1].parent / "shared" / "data"


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port on ``host`` that nobody listens on right now (for loopback stacks and tests)."""
    import socket

    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]
