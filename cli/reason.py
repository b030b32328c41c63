"""``reason``: ask the reasoner how an object is held for a task (and which exemplar it matches),
in this process, with the provider the ``AFT_LLM_*`` settings choose.

``eval localise``: accuracy of the offline part localisation on the regions perception makes of
rendered procedural tools (``database.render`` scenes, the ``mask`` segmenter); a region's truth is
the majority part of its points (nearest ground-truth pixel).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("reason", help="task reasoning (and exemplar matching) for an object and a task",
                              description=__doc__.split("\n\n")[0].replace("``", "'"))
    p.add_argument("--object", required=True, help='the object, e.g. "spoon"')
    p.add_argument("--task", required=True, help='the task, e.g. "stir the soup"')
    p.add_argument("--match", action="store_true", help="also match it against the exemplar library")
    p.add_argument("--parts", nargs="*", default=[], help="the object's part names for --match (default: known)")
    p.add_argument("--provider", help="offline | openai | ollama (default: AFT_LLM_PROVIDER or offline)")
    p.add_argument("--model", help="model name (AFT_LLM_MODEL)")
    p.add_argument("--base-url", help="server URL (AFT_LLM_BASE_URL)")
    p.add_argument("--json", action="store_true", help="print the replies as JSON")
    p.set_defaults(func=run)

    from cli.main import command_group

    e = command_group(subparsers, "eval", "evaluate components").add_parser(
        "localise", help="offline part localisation accuracy on perceived regions of rendered tools")
    e.add_argument("--classes", nargs="+", help="object classes (default: every generated class)")
    e.add_argument("--scenes", type=int, default=4, help="rendered scenes per class (default 4)")
    e.add_argument("--regions", type=int, default=6, help="coarse regions per object (default 6)")
    e.add_argument("--json", action="store_true", help="print the figures as JSON")
    e.set_defaults(func=run_eval_localise)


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

    settings = load_settings(ReasonerSettings, provider=args.provider, model=args.model, base_url=args.base_url)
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


def perceived_regions(object_class: str, seed: int, n_regions: int = 6):
    """Perception's reply for one rendered scene of a generated tool, and each region's true part
    (``{region index: generator part name}``)."""
    import numpy as np
    from scipy.spatial import cKDTree

    from database.render import random_scene
    from services.perception.pipeline import segment_frame
    from services.perception.segmenters import create
    from services.perception.settings import PerceptionSettings
    from shared.scene import scene_to_frame
    from shared.wire.perception import SegmentRequest

    scene = random_scene([object_class], seed)
    frame = scene_to_frame(scene)
    settings = PerceptionSettings()
    request = SegmentRequest(frame=frame, object_name=object_class, n_regions=n_regions, with_crops=False)
    reply = segment_frame(frame, request, create("mask", settings), settings)
    pixels = scene.mask & scene.valid_depth()
    _, nearest = cKDTree(scene.points_world(pixels)).query(np.asarray(reply.points_world))
    point_parts = scene.part_ids[pixels][nearest]
    names = scene.objects[0].part_names
    truth = {r.index: names[np.bincount(point_parts[r.point_indices]).argmax()] for r in reply.regions}
    return reply, truth


def localisation_accuracy(object_class: str, seed: int, n_regions: int = 6) -> float:
    """Fraction of perceived regions the offline provider names with their true part."""
    from database.knowledge import load_knowledge
    from services.llm_reasoner.providers.offline import localise_parts
    from shared.wire.reasoner import LocaliseRequest

    table = load_knowledge()[0]
    reply, truth = perceived_regions(object_class, seed, n_regions)
    answer = localise_parts(table, LocaliseRequest(object_name=object_class, regions=reply.regions,
                                                   object_length_m=reply.length_m))
    axial = table.objects[object_class].part_names
    correct = [table.canonical_part(truth[lab.region_index], axial) == lab.part for lab in answer.labels]
    return sum(correct) / len(correct)


def run_eval_localise(args: argparse.Namespace) -> int:
    from database.shapes import CLASSES

    classes = args.classes or list(CLASSES)
    unknown = sorted(set(classes) - set(CLASSES))
    if unknown:
        print(f"eval localise: unknown classes {unknown}; known: {', '.join(CLASSES)}", file=sys.stderr)
        return 2
    rows = {}
    for object_class in classes:
        scores = [localisation_accuracy(object_class, seed, args.regions) for seed in range(args.scenes)]
        rows[object_class] = {"mean": round(sum(scores) / len(scores), 3), "min": round(min(scores), 3)}
        if not args.json:
            print(f"{object_class:12s} region accuracy {rows[object_class]['mean']:.2f} "
                  f"(worst scene {rows[object_class]['min']:.2f})", flush=True)
    overall = round(sum(r["mean"] for r in rows.values()) / len(rows), 3)
    if args.json:
        print(json.dumps({"classes": rows, "mean": overall, "scenes": args.scenes, "regions": args.regions}))
    else:
        print(f"{'all':12s} region accuracy {overall:.2f} ({args.scenes} scenes x {args.regions} regions per class)")
    return 0
