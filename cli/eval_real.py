"""``eval real``: the planner's human area on real RGB-D frames against the part a person holds
(the RealSense mug frame's hand-drawn handle, the UMD_i crops' grasp labels)."""

from __future__ import annotations

import argparse
import asyncio
import json
import sys

from cli.main import command_group


def _line(row: dict) -> str:
    extra = f"  {row['error']}" if "error" in row else ""
    grasp = row.get("grasp_on_part_points")
    return (f"{row['case']:32s} IoU {row['iou']:.2f}  (transfer alone {row.get('iou_transfer', 0.0):.2f}, "
            f"part in mask {row.get('part_in_mask', 0.0):.2f}, {row.get('alignment', '-')}, grasp on the part: "
            f"{'-' if grasp is None else grasp} points){extra}")


def cmd_eval_real(args: argparse.Namespace) -> int:
    import torch

    from cli.evaluation.real import UMD_CLASSES, evaluate
    from database.real import DataError, data_root

    torch.set_num_threads(2)
    try:
        root = data_root()
    except DataError as exc:
        print(f"eval real: {exc}", file=sys.stderr)
        return 2
    classes = tuple(args.classes) if args.classes is not None else UMD_CLASSES
    unknown = sorted(set(classes) - set(UMD_CLASSES))
    if unknown:
        print(f"eval real: unknown classes {unknown}; known: {', '.join(UMD_CLASSES)}", file=sys.stderr)
        return 2
    progress = None if args.json else (lambda row: print(_line(row), flush=True))
    report = asyncio.run(evaluate(root, realsense=not args.no_realsense, classes=classes, progress=progress))
    if args.json:
        print(json.dumps(report))
        return 0
    for object_class, s in report["umd"]["classes"].items():
        print(f"umd {object_class:10s} IoU mean {s['iou_mean']:.2f} median {s['iou_median']:.2f} over {s['n']} "
              f"crops; grasps on the part {s['grasps_on_part']}, errors {s['errors']}")
    for note in report["umd"]["skipped"]:
        print(f"skipped {note}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = command_group(sub, "eval", "evaluate components").add_parser(
        "real", help="IoU of the planner's human area with the held part on real RGB-D frames")
    p.add_argument("--classes", nargs="*", help="UMD classes (default: mug knife spoon hammer scissors ladle; "
                                                "none: the RealSense frame only)")
    p.add_argument("--no-realsense", action="store_true", help="skip the RealSense mug frame")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.set_defaults(func=cmd_eval_real)
