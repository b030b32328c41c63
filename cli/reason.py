"""``reason``: ask the reasoner how an object is held for a task (and which exemplar it matches),
in this process, with the provider the ``AFT_LLM_*`` settings choose."""

from __future__ import annotations

import argparse
import asyncio
import json
import sys


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("reason", help="task reasoning (and exemplar matching) for an object and a task",
                              description=__doc__.replace("``", "'"))
    p.add_argument("--object", required=True, help='the object, e.g. "spoon"')
    p.add_argument("--task", required=True, help='the task, e.g. "stir the soup"')
    p.add_argument("--match", action="store_true", help="also match it against the exemplar library")
    p.add_argument("--parts", nargs="*", default=[], help="the object's part names for --match (default: known)")
    p.add_argument("--provider", help="offline | openai | ollama (default: AFT_LLM_PROVIDER or offline)")
    p.add_argument("--model", help="model name (AFT_LLM_MODEL)")
    p.add_argument("--base-url", help="server URL (AFT_LLM_BASE_URL)")
    p.add_argument("--json", action="store_true", help="print the replies as JSON")
    p.set_defaults(func=run)


def _print_task(reply) -> None:
    held = ", ".join(reply.human_parts) or "(unknown)"
    free = ", ".join(reply.free_parts) or "(unknown)"
    print(f"object:     {reply.object_name} -> {reply.object_class or '(unknown object)'}")
    print(f"holds:      {held}")
    print(f"keep free:  {free}")
    if reply.how_task_is_done:
        print(f"how:        {reply.how_task_is_done}")
    print(f"why:        {reply.rationale}")
    print(f"confidence: {reply.confidence:.2f}  ({_provenance(reply)})")


def _print_match(reply) -> None:
    print(f"exemplar:   {reply.exemplar_id or '(none)'}")
    for pair in reply.part_mapping:
        mark = "  (alignment)" if pair in reply.alignment_parts else ""
        print(f"  {pair.query_part} <-> {pair.exemplar_part}{mark}")
    print(f"why:        {reply.rationale}")
    print(f"confidence: {reply.confidence:.2f}  ({_provenance(reply)})")


def _provenance(reply) -> str:
    text = f"{reply.provider} {reply.model} prompts {reply.prompt_version}"
    if reply.fallback_used:
        text += f", offline fallback after {reply.fallback_reason}"
    return text + (", cached" if reply.cached else "")


async def _reason(args: argparse.Namespace) -> int:
    from services.llm_reasoner.providers import ProviderError
    from services.llm_reasoner.reasoner import Reasoner
    from services.llm_reasoner.settings import ReasonerSettings
    from shared.settings import load_settings
    from shared.wire.reasoner import MatchRequest, TaskRequest

    overrides = {"provider": args.provider, "model": args.model, "base_url": args.base_url}
    settings = load_settings(ReasonerSettings)  # (its ``model`` parameter would swallow ours)
    settings = ReasonerSettings.model_validate({**settings.model_dump(),
                                                **{k: v for k, v in overrides.items() if v is not None}})
    reasoner = Reasoner.from_settings(settings)
    replies = []
    try:
        replies.append(await reasoner.task(TaskRequest(object_name=args.object, task_text=args.task)))
        if args.match:
            replies.append(await reasoner.match(MatchRequest(object_name=args.object, task_text=args.task,
                                                             query_parts=args.parts)))
    except ProviderError as exc:
        error = exc
    else:
        error = None
    finally:
        await reasoner.aclose()
    if args.json:
        print(json.dumps([r.model_dump(mode="json") for r in replies], indent=2))
    else:
        for i, reply in enumerate(replies):
            if i:
                print()
            (_print_match if i else _print_task)(reply)
    if error is not None:
        print(f"error: {error.code}: {error.message}", file=sys.stderr)
        return 1
    return 0


def run(args: argparse.Namespace) -> int:
    return asyncio.run(_reason(args))
