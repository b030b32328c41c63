"""Task-oriented handover (TOH) grasp success: the paper's Table 4 (Sec. 4.4) on our data.

A benchmark of object-task pairs in three groups (conventional simple, conventional complex,
unconventional), each with the part the person holds for the task (ground truth). Every pair is
rendered (:mod:`database.render`) with procedural shapes and, when ``../shared/data`` is present,
the real scans of its class, from several random viewpoints, with fixed seeds.

A trial succeeds when the chosen grasp's closing region (the volume between the finger pads of the
grasp planner's hand, :meth:`shared.robot.ParallelJawHand.closing_region`) holds no
point of the person's part and holds the object: the test uses dense samples of the whole placed mesh
with their ground-truth part, so the unseen side of the object counts too.

Methods (rows), all on the same perception reply of a trial, all through the services' own handlers
(the services started through their own lifecycle in this process, called without transport):

- task-agnostic best grasp: the planner with zero heat (quality and reachability alone);
- part reasoning only (LLM-Handover-like): the reasoner's task answer and its part labels on the
  coarse regions; the human area is the points of the regions labelled with a held part; no transfer;
- same-class affordance only (OS-TOG-like): one per-object, task-agnostic affordance transferred
  from the library's exemplar of the same class (the object's conventional use), none otherwise;
- ours with the offline reasoner: the full :class:`shared.pipeline.Pipeline`;
- ours with an OpenAI-compatible reasoner (``AFT_LLM_PROVIDER=openai``), when configured;
- ours with the ground-truth affordance (upper bound): the person's part is the human area.

Modules: :mod:`.pairs` (the pairs, settings, trials), :mod:`.truth` (ground truth, the success
test), :mod:`.methods` (the rows on one trial), :mod:`.runner` (the stack in this process, the run),
:mod:`.report` (rates, diagnostics, Markdown, chart).
"""

from cli.evaluation.toh.methods import METHODS, REFUSED, CaseBus, Evaluator, Outcome, failure_cause
from cli.evaluation.toh.pairs import (
    GROUPS,
    PAIRS,
    QUICK,
    QUICK_PAIRS,
    SHAPE_SEED,
    TohPair,
    TohSettings,
    Trial,
    leave_out_classes,
    trials,
)
from cli.evaluation.toh.report import causes, diagnostics, markdown, save_chart, summarise
from cli.evaluation.toh.runner import (
    evaluate,
    in_process_stack,
    openai_settings,
    reasoner_without,
    serving,
    transfer_settings,
)
from cli.evaluation.toh.truth import (
    MIN_HELD_POINTS,
    SAMPLES_PER_M2,
    RenderedTrial,
    area_scores,
    closing_region_counts,
    is_success,
    mesh_area_m2,
    render_trial,
    surface_samples,
)

__all__ = [
    "GROUPS",
    "METHODS",
    "MIN_HELD_POINTS",
    "PAIRS",
    "QUICK",
    "QUICK_PAIRS",
    "REFUSED",
    "SAMPLES_PER_M2",
    "SHAPE_SEED",
    "CaseBus",
    "Evaluator",
    "Outcome",
    "RenderedTrial",
    "TohPair",
    "TohSettings",
    "Trial",
    "area_scores",
    "causes",
    "closing_region_counts",
    "diagnostics",
    "evaluate",
    "failure_cause",
    "in_process_stack",
    "is_success",
    "leave_out_classes",
    "markdown",
    "mesh_area_m2",
    "openai_settings",
    "reasoner_without",
    "render_trial",
    "save_chart",
    "serving",
    "summarise",
    "surface_samples",
    "transfer_settings",
    "trials",
]
