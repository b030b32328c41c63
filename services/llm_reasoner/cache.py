"""The answer cache: keyed by (provider, model, prompt version, method, request), in memory (LRU)
and optionally on disk (one JSON file per answer)."""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
from collections import OrderedDict
from pathlib import Path
from typing import Any

import msgpack

from shared.messages import WireModel

log = logging.getLogger(__name__)


def cache_key(provider: str, model: str, prompt_version: str, method: str, request: WireModel) -> str:
    """sha256 hex of the identity of an answer; arrays and crops enter by their bytes."""
    packed = msgpack.packb([provider, model, prompt_version, method, request.SCHEMA,
                            request.model_dump(mode="python")], use_bin_type=True)
    return hashlib.sha256(packed).hexdigest()


class AnswerCache:
    """``get``/``put`` JSON-able answers; ``size`` 0 disables the memory tier."""

    def __init__(self, directory: Path | None = None, size: int = 512) -> None:
        self.directory = directory
        self.size = size
        self._memory: OrderedDict[str, dict[str, Any]] = OrderedDict()
        if directory is not None:
            directory.mkdir(parents=True, exist_ok=True)

    def __len__(self) -> int:
        return len(self._memory)

    def _path(self, key: str) -> Path:
        assert self.directory is not None
        return self.directory / f"{key}.json"

    def get(self, key: str) -> dict[str, Any] | None:
        if key in self._memory:
            self._memory.move_to_end(key)
            return self._memory[key]
        if self.directory is None:
            return None
        try:
            value = json.loads(self._path(key).read_text())
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:
            log.warning("unreadable cache entry %s: %s", key, exc)
            return None
        self._remember(key, value)
        return value

    def put(self, key: str, value: dict[str, Any]) -> None:
        self._remember(key, value)
        if self.directory is not None:
            tmp = self._path(key).with_suffix(f".tmp{os.getpid()}")
            try:
                tmp.write_text(json.dumps(value))
                tmp.replace(self._path(key))
            except OSError as exc:
                log.warning("cannot write cache entry %s: %s", key, exc)
                with contextlib.suppress(OSError):
                    tmp.unlink()

    def _remember(self, key: str, value: dict[str, Any]) -> None:
        if self.size <= 0:
            return
        self._memory[key] = value
        self._memory.move_to_end(key)
        while len(self._memory) > self.size:
            self._memory.popitem(last=False)
