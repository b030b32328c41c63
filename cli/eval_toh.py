"""``eval toh``: task-oriented handover grasp success, the paper's Table 4 on our data."""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from pathlib import Path

from cli.main import command_group


def cmd_eval_toh(args: argparse.Namespace) -> int:
    import dataclasses

    import torch
    from tqdm import tqdm

    from cli.evaluation.toh import QUICK, TohSettings, evaluate, leave_out_classes, markdown, save_chart
    from shared.settings import default_data_dir

    torch.set_num_threads(2)
    settings = QUICK if args.quick else TohSettings()
    overrides = {k: v for k, v in {"shapes_per_pair": args.shapes, "views": args.views, "seed": args.seed,
                                   "pairs": tuple(args.pairs) if args.pairs else None}.items() if v is not None}
    if args.no_real:
        overrides["real"] = False
    if args.leave_out:
        overrides["leave_out"] = leave_out_classes(args.leave_out)
        if args.quick:  # one shape and view of each class's pairs, no scans
            overrides.setdefault("pairs", ())
    settings = dataclasses.replace(settings, **overrides)
    try:
        settings.selected()
    except ValueError as exc:
        print(f"eval toh: {exc}", file=sys.stderr)
        return 2
    bar = tqdm(desc="eval toh", unit="trial", file=sys.stderr)

    def progress(i: int, n: int) -> None:
        bar.total = n
        bar.n = i
        bar.refresh()

    def partial(report: dict) -> None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "toh_eval.partial.json").write_text(json.dumps(report, indent=1))

    report = asyncio.run(evaluate(settings, default_data_dir(), with_openai=not args.no_openai, progress=progress,
                                  partial=partial if args.out is not None else None))
    bar.close()
    text = markdown(report)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "toh_eval.md").write_text(text)
        (args.out / "toh_eval.json").write_text(json.dumps(report, indent=1))
        save_chart(report, args.out / "toh_eval.png")
    print(json.dumps({"rows": report["rows"], "pairs": report["pairs"]}) if args.json else text)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = command_group(sub, "eval", "evaluate components").add_parser(
        "toh", help="task-oriented handover grasp success per method: the paper's Table 4 on our data")
    p.add_argument("--json", action="store_true", help='print {"rows": [...], "pairs": [...]} instead of Markdown')
    p.add_argument("--out", type=Path, help="also write toh_eval.md, toh_eval.json and toh_eval.png here")
    p.add_argument("--quick", action="store_true", help="three pairs (one per group), one shape, one view, no scans")
    p.add_argument("--shapes", type=int, help="procedural shapes per pair (default 2)")
    p.add_argument("--views", type=int, help="viewpoints per shape (default 2)")
    p.add_argument("--pairs", nargs="+", metavar="OBJECT/TASK", help="only these pairs, e.g. 'mug/drink'")
    p.add_argument("--seed", type=int, help="base seed of shapes' placement and viewpoints (default 0)")
    p.add_argument("--no-real", action="store_true", help="skip the real scans of ../shared/data")
    p.add_argument("--no-openai", action="store_true", help="leave out the OpenAI-compatible row even if configured")
    p.add_argument("--leave-out", nargs="+", metavar="CLASS", help="leave-one-class-out: for each CLASS (or 'all'), "
                   "remove it from the reasoner and the exemplar library and run its pairs under its own name")
    p.set_defaults(func=cmd_eval_toh)
