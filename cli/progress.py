"""Stage-by-stage progress on stderr, so a 10-30 s plan does not go quiet."""

from __future__ import annotations

import sys
import time
from typing import TextIO

#: What each pipeline stage does, as a newcomer reads it.
STAGE_TEXT = {
    "perception": "segmenting the object in the RGB-D frame",
    "task_reasoning": "asking the reasoner which part the person holds",
    "part_localisation": "naming the object's parts",
    "part_matching": "matching an exemplar and its parts",
    "transfer": "transferring the human-grasp area onto the cloud",
    "grasp_planning": "choosing a grasp that leaves that area free",
    "handover_pose": "turning the area toward the person",
}


class StagePrinter:
    """A :data:`shared.pipeline.StageProgress` that prints ``[  1.2 s] stage: what ... done (ms)``."""

    def __init__(self, out: TextIO | None = None) -> None:
        self.out = out or sys.stderr
        self.t0 = time.perf_counter()

    def __call__(self, stage: str, event: str, elapsed_ms: float | None) -> None:
        t = time.perf_counter() - self.t0
        if event == "start":
            line = f"{stage}: {STAGE_TEXT.get(stage, stage)} ..."
        else:
            line = f"{stage}: {event} ({elapsed_ms:.0f} ms)"
        print(f"[{t:6.1f} s] {line}", file=self.out, flush=True)


def add_progress_arguments(p, *, default: bool | None = None) -> None:
    """``--progress`` / ``--quiet``; neither: progress when stderr is a terminal (``default=None``)."""
    when = {None: "when stderr is a terminal", True: "on", False: "off"}[default]
    g = p.add_mutually_exclusive_group()
    g.add_argument("--progress", dest="progress", action="store_true", default=default,
                   help=f"print each pipeline stage on stderr as it starts and ends (default: {when})")
    g.add_argument("--quiet", "-q", dest="progress", action="store_false", help="no stage-by-stage progress")


def stage_printer(args) -> StagePrinter | None:
    """A printer when ``--progress`` (or neither flag and stderr is a terminal), else ``None``: a
    pipe or a log keeps one line per failure."""
    show = getattr(args, "progress", None)
    return StagePrinter() if (sys.stderr.isatty() if show is None else show) else None
