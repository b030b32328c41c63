"""``eval ends``: how often the library reads which end of a held-out object is held, before and after
the exemplars agree on one reading (the README's "Which end is held" figures)."""

from __future__ import annotations

import argparse
import json
import sys

from cli.main import command_group


def cmd_eval_ends(args: argparse.Namespace) -> int:
    from cli.evaluation.ends import EndsSettings, evaluate_ends, markdown, not_held_out

    clash = not_held_out(args.seeds)
    if clash:
        print(f"eval ends: seeds {clash} are not held out (a library seed or one of eval toh's)", file=sys.stderr)
        return 2
    if args.top_k < 1 or args.views < 1:
        print("eval ends: --top-k and --views must be at least 1", file=sys.stderr)
        return 2
    settings = EndsSettings(top_k=args.top_k, seeds=tuple(args.seeds), views=args.views,
                            classes=tuple(args.classes) if args.classes else None)
    try:
        report = evaluate_ends(settings)
    except ValueError as exc:
        print(f"eval ends: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(report) if args.json else markdown(report))
    return 0


#: Said in ``--help`` without importing the evaluation (``aft-handover`` builds every parser at start);
#: :func:`cli.evaluation.ends.not_held_out` checks the seeds against the constants themselves.
RESERVED_SEEDS_HELP = "neither the library's (1-5) nor eval toh's (7100-7199)"


def register(sub: argparse._SubParsersAction) -> None:
    from cli.evaluation.ends import EndsSettings  # light: the evaluation imports its parts when it runs

    d = EndsSettings()
    p = command_group(sub, "eval", "evaluate components").add_parser(
        "ends", help="which end of a held-out object the library reads as held, before and after agree_on_ends")
    p.add_argument("--top-k", type=int, default=d.top_k,
                   help=f"the most similar exemplars that read the ends (default {d.top_k})")
    p.add_argument("--seeds", type=int, nargs="+", default=list(d.seeds),
                   help=f"generator seeds of the held-out shapes of each class (default "
                        f"{' '.join(map(str, d.seeds))}); {RESERVED_SEEDS_HELP}")
    p.add_argument("--views", type=int, default=d.views, help=f"random partial views per shape (default {d.views})")
    p.add_argument("--classes", nargs="+", metavar="CLASS",
                   help="only the library exemplars of these classes as queries (default: all)")
    p.add_argument("--json", action="store_true", help='print {"settings", "views", "results"} instead of Markdown')
    p.set_defaults(func=cmd_eval_ends)
