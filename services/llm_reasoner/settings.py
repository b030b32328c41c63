"""Settings of the llm-reasoner, read from ``AFT_LLM_*`` environment variables."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar, Literal

from pydantic import Field

from shared.settings import EnvSettings

#: Model used when ``AFT_LLM_MODEL`` is not set, per provider.
DEFAULT_MODELS = {"openai": "gpt-4o-mini", "ollama": "llama3.1:8b"}
DEFAULT_BASE_URLS = {"openai": "https://api.openai.com/v1", "ollama": "http://127.0.0.1:11434"}


def default_audit_log() -> Path:
    return Path.home() / ".local" / "state" / "aft-handover" / "llm-audit.jsonl"


class ReasonerSettings(EnvSettings):
    """``AFT_LLM_PROVIDER`` (offline | openai | ollama), ``AFT_LLM_BASE_URL``, ``AFT_LLM_MODEL``,
    ``AFT_LLM_API_KEY`` (or ``AFT_LLM_API_KEY_FILE``), ``AFT_LLM_TIMEOUT_S``, ``AFT_LLM_FALLBACK``
    (none | offline), ``AFT_LLM_MAX_RETRIES``, ``AFT_LLM_CACHE_DIR``, ``AFT_LLM_AUDIT_LOG``,
    ``AFT_LLM_EXCLUDE_CLASSES`` ..."""

    ENV_PREFIX: ClassVar[str] = "AFT_LLM_"

    provider: str = "offline"
    #: Server root: ``.../v1`` for openai-compatible servers, ``http://host:11434`` for ollama.
    base_url: str | None = None
    model: str | None = None
    api_key: str | None = Field(default=None, repr=False)
    api_key_file: Path | None = None
    #: Deadline of one reasoning call, retries and repair included.
    timeout_s: float = Field(default=30.0, gt=0)
    connect_timeout_s: float = Field(default=5.0, gt=0)
    #: HTTP retries after the first attempt (429, 408, 409, 5xx, connection failures).
    max_retries: int = Field(default=2, ge=0, le=10)
    backoff_s: float = Field(default=0.5, ge=0)
    max_backoff_s: float = Field(default=8.0, ge=0)
    #: What to do when the provider fails: a coded error (none) or the offline answer, flagged.
    fallback: Literal["none", "offline"] = "none"
    #: openai: ``json_schema`` (structured outputs), ``json_object`` (JSON mode) or ``none``.
    response_format: Literal["json_schema", "json_object", "none"] = "json_schema"
    temperature: float = Field(default=0.0, ge=0, le=2)
    max_tokens: int = Field(default=1024, gt=0)
    #: Send the regions' PNG crops to the model (it must accept images).
    vision: bool = False
    #: Pin a prompt version (``1``); default: the newest template file.
    prompt_version: int | None = None
    #: Directory of the answer cache (one JSON file per answer); unset: in memory only.
    cache_dir: Path | None = None
    cache_size: int = Field(default=512, ge=0)
    #: JSON-lines audit log of every prompt and answer; ``off`` disables it.
    audit_log: str = Field(default_factory=lambda: str(default_audit_log()))
    #: The offline reasoner's knowledge table; default: ``database/knowledge.json``.
    knowledge: Path | None = None
    #: Object classes the offline reasoner must not know (leave-one-class-out evaluation):
    #: ``AFT_LLM_EXCLUDE_CLASSES=spatula,ladle``.
    exclude_classes: list[str] = Field(default_factory=list)

    def resolved_api_key(self) -> str | None:
        if self.api_key:
            return self.api_key
        if self.api_key_file is not None:
            return self.api_key_file.read_text().strip() or None
        return None

    def resolved_model(self) -> str:
        return self.model or DEFAULT_MODELS.get(self.provider, self.provider)

    def resolved_base_url(self) -> str:
        return (self.base_url or DEFAULT_BASE_URLS.get(self.provider, "")).rstrip("/")
