"""The stack in this process and the benchmark run.

Perception, the reasoner(s), the transfer and the grasp planner each go through their own
lifecycle (:meth:`shared.service.Service.run`: a bus session of its own that listens nowhere, health,
``setup``, handlers, liveliness, ``teardown``); the methods call their handlers in this process,
without transport, through the in-process bus (:class:`cli.bench.InProcessBus`).
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

from cli.evaluation.toh.methods import Evaluator, Outcome
from cli.evaluation.toh.pairs import TohSettings, Trial, trials
from cli.evaluation.toh.report import summarise
from cli.evaluation.toh.truth import MIN_HELD_POINTS, render_trial
from shared.robot import FRANKA_HAND
from shared.service import Service

#: Seconds one service may take to start (its ``setup`` loads and warms its models up; minutes on a
#: loaded 2-core machine).
START_TIMEOUT_S = 900.0


def openai_settings() -> Any | None:
    """The reasoner settings from ``AFT_LLM_*`` when they name the openai provider, else ``None``."""
    from services.llm_reasoner.settings import ReasonerSettings
    from shared.settings import load_settings

    settings = load_settings(ReasonerSettings)
    return settings if settings.provider == "openai" else None


def transfer_settings() -> tuple[Any, str]:
    """The transfer settings (``AFT_TRANSFER_*``) and a note: without trained weights the lookup is
    the no-network baseline (xyz nearest neighbour after alignment)."""
    from services.transfer.service import TransferSettings
    from shared.settings import load_settings

    settings = load_settings(TransferSettings)
    if settings.method == "diffusion_net" and not Path(settings.weights).is_file():
        return (settings.model_copy(update={"method": "xyz_nearest"}),
                f"no weights at {settings.weights}: transfer by xyz nearest neighbour after alignment")
    return settings, f"{settings.method} ({Path(settings.weights).name})"


@contextlib.asynccontextmanager
async def in_process_stack(with_openai: bool, leave_out: tuple[str, ...] = (), ablations: bool = True
                           ) -> AsyncIterator[tuple[dict[str, Any], dict[str, str]]]:
    """Perception, reasoner(s), transfer and grasp planner in this process; yields the in-process
    buses (``offline``, and ``openai`` when asked) and notes on what was loaded.

    ``leave_out``: classes removed from the reasoner (:func:`reasoner_without`) and from every
    transfer's library; with ``ablations``, the buses ``xyz`` (xyz nearest neighbour) and
    ``untrained`` (a randomly initialised network of the same architecture) are added."""
    from cli.bench import InProcessBus
    from services.grasp_planner.service import GraspPlannerService
    from services.llm_reasoner.service import ReasonerService
    from services.llm_reasoner.settings import ReasonerSettings
    from services.perception.service import PerceptionService
    from services.transfer.service import TransferService
    from shared.settings import BusSettings

    transfer, transfer_note = transfer_settings()
    local = BusSettings(mode="peer", connect=[], listen=[])
    excluded = {"exclude_classes": list(leave_out)} if leave_out else {}
    reasoner = reasoner_without(ReasonerSettings(provider="offline", audit_log="off"), leave_out)
    services = {"perception": PerceptionService(local),
                "offline": ReasonerService(local, reasoner),
                "transfer": TransferService(local, transfer.model_copy(update=excluded)),
                "grasp-planner": GraspPlannerService(local)}
    openai = openai_settings() if with_openai else None
    if openai is not None:
        services["openai"] = ReasonerService(local, openai)
    variants = {}
    if leave_out and ablations:
        variants = {"xyz": {"method": "xyz_nearest"}, "untrained": {"untrained_seed": 0}}
        for name, update in variants.items():
            services[f"transfer-{name}"] = TransferService(local, transfer.model_copy(update={**excluded, **update}))
    async with serving(list(services.values())):
        shared = {k: services[k] for k in ("perception", "transfer", "grasp-planner")}
        buses = {name: InProcessBus({**shared, "llm-reasoner": services[name]})
                 for name in ("offline", "openai") if name in services}
        for name in variants:
            buses[name] = InProcessBus({**shared, "transfer": services[f"transfer-{name}"],
                                        "llm-reasoner": services["offline"]})
        notes = {"transfer": transfer_note,
                 "openai": (f"{openai.resolved_model()} at {openai.resolved_base_url()}" if openai is not None
                            else "not configured (set AFT_LLM_PROVIDER=openai, AFT_LLM_BASE_URL, AFT_LLM_MODEL, "
                                 "AFT_LLM_API_KEY)")}
        yield buses, notes


@contextlib.asynccontextmanager
async def serving(services: list[Service], start_timeout_s: float = START_TIMEOUT_S) -> AsyncIterator[None]:
    """Run ``services`` in this event loop, one after the other in order (each started before the
    next), until the block exits; a service that fails to start raises its own error. The signals
    stay the caller's (Ctrl-C ends the run, not one service)."""
    stop = asyncio.Event()
    tasks: list[asyncio.Task[None]] = []
    try:
        for svc in services:
            task = asyncio.create_task(svc.run(stop, handle_signals=False))
            tasks.append(task)
            deadline = time.monotonic() + start_timeout_s
            while svc.status != "ok":
                if task.done():
                    task.result()  # the service's own error
                    raise RuntimeError(f"{svc.name} stopped while starting")
                if time.monotonic() > deadline:
                    raise TimeoutError(f"{svc.name} not started after {start_timeout_s:.0f} s")
                await asyncio.sleep(0.05)
        yield
    finally:
        stop.set()
        await asyncio.gather(*tasks, return_exceptions=True)


def reasoner_without(settings: Any, classes: tuple[str, ...]) -> Any:
    """``settings`` with ``classes`` removed from what the reasoner knows (their knowledge-table
    entries: names, synonyms, shape priors, uses)."""
    return settings.model_copy(update={"exclude_classes": [*settings.exclude_classes, *classes]})



async def evaluate(settings: TohSettings, data_dir: Path | None, *, with_openai: bool = True,
                   progress: Callable[[int, int], None] | None = None,
                   partial: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """The whole benchmark: ``{"rows", "pairs", "meta"}`` (see :func:`summarise`); ``partial`` gets
    the summary of the trials done so far after each trial (a long run's figures survive it)."""
    from database.exemplars import load_library, without_classes

    todo = list(trials(settings, data_dir))
    real_present = data_dir is not None and (data_dir / "manifest.json").is_file()
    records: list[tuple[Trial, dict[str, Outcome]]] = []
    if progress is not None:
        progress(0, len(todo))
    groups = ([((c,), [t for t in todo if t.pair.object_class == c]) for c in settings.leave_out]
              if settings.leave_out else [((), todo)])
    openai_configured = False
    for left_out, group in groups:
        if not group:
            continue
        async with in_process_stack(with_openai, left_out) as (buses, notes):
            openai_configured = "openai" in buses
            library = without_classes(load_library(), left_out)
            evaluator = Evaluator(buses, library)
            for trial in group:
                records.append((trial, await evaluator.run(render_trial(trial))))
                if progress is not None:
                    progress(len(records), len(todo))
                if partial is not None:
                    partial(summarise(records, openai_configured))
    report = summarise(records, openai_configured)
    report["meta"] = {
        "trials": len(todo), "settings": {"shapes_per_pair": settings.shapes_per_pair, "views": settings.views,
                                          "real": settings.real, "seed": settings.seed,
                                          "leave_out": list(settings.leave_out)},
        "real_scans": ("used" if settings.real and real_present else
                       "skipped (--no-real)" if not settings.real else f"absent: no manifest.json in {data_dir}"),
        "code": _code_version(),
        "success_test": f"closing region of {FRANKA_HAND.finger_breadth_m * 1000:.0f} mm fingers at the "
                        f"commanded opening holds >= {MIN_HELD_POINTS} object surface samples and no sample of "
                        "the person's part",
        **notes,
    }
    return report


def _code_version() -> str:
    """``git describe`` of the checkout the run used (``-dirty`` with uncommitted changes)."""
    import subprocess

    try:
        return subprocess.run(["git", "describe", "--always", "--dirty"], cwd=Path(__file__).resolve().parents[3],
                              capture_output=True, text=True, timeout=10).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"
