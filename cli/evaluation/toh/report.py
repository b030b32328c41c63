"""The report: rates per pair, group and method (the table), diagnostics, Markdown and the chart.

Rates: a pair's rate is its share of successful trials; a group's is the mean of its pairs' rates;
the average is the mean over all pairs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cli.evaluation.toh.methods import METHODS, REFUSED, Outcome
from cli.evaluation.toh.pairs import GROUPS, Trial


def _rate(values: list[bool]) -> float:
    return round(float(np.mean(values)), 4) if values else 0.0


def summarise(records: list[tuple[Trial, dict[str, Outcome]]], openai_configured: bool) -> dict[str, Any]:
    """Rows (per method: group rates and the average, in [0, 1]) and per-pair detail with every trial."""
    pairs: dict[str, dict[str, Any]] = {}
    for trial, outcomes in records:
        p = trial.pair
        entry = pairs.setdefault(p.key, {"object": p.object_class, "task": p.task, "group": p.group,
                                         "human_part": p.human_part, "why": p.why, "trials": []})
        entry["trials"].append({"source": trial.source, "shape": trial.shape, "view": trial.view, "seed": trial.seed,
                                "results": {m: o.to_json() for m, o in outcomes.items()}})
    ran = {m for _, outcomes in records for m in outcomes}
    for entry in pairs.values():
        entry["n_trials"] = len(entry["trials"])
        entry["rates"] = {m: _rate([t["results"][m]["success"] for t in entry["trials"] if m in t["results"]])
                          for m in METHODS if m in ran}
    rows = []
    for method, name in METHODS.items():
        if method == "ours_openai" and not openai_configured:
            rows.append({"method": f"{name} (not configured)", "groups": dict.fromkeys(GROUPS), "average": None})
            continue
        if method not in ran:
            continue
        groups = {g: _group_rate([e["rates"][method] for e in pairs.values() if e["group"] == g]) for g in GROUPS}
        rates = [e["rates"][method] for e in pairs.values()]
        rows.append({"method": name, "groups": groups, "average": round(float(np.mean(rates)), 4) if rates else None})
    return {"rows": rows, "pairs": list(pairs.values())}


def _group_rate(rates: list[float]) -> float | None:
    return round(float(np.mean(rates)), 4) if rates else None


def _pct(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.0f}"


def causes(report: dict[str, Any], method: str = "ours_offline") -> dict[str, int]:
    """Failed trials of ``method`` by cause (:func:`failure_cause`)."""
    out: dict[str, int] = {}
    for entry in report["pairs"]:
        for t in entry["trials"]:
            r = t["results"].get(method)
            if r is not None and not r["success"]:
                key = r.get("cause") or r["failure"] or "unknown"
                out[key] = out.get(key, 0) + 1
    return out


def diagnostics(report: dict[str, Any]) -> dict[str, dict[str, float | None]]:
    """Per method, over all trials: the share with no grasp, refused honestly (not task compliant),
    with a wrong grasp (one the planner called compliant that holds the person's part or too little),
    failed with no ranked grasp that leaves the part free, the share where some ranked grasp of the
    planner would have passed (the ceiling grasp sampling leaves), and the mean precision / recall of
    the predicted human area on the perceived cloud (methods that predict one)."""
    out: dict[str, dict[str, float | None]] = {}
    results = [t["results"] for e in report["pairs"] for t in e["trials"]]
    for method in METHODS:
        rs = [r[method] for r in results if method in r]
        if not rs:
            continue
        areas = [r["area"] for r in rs if "area" in r]
        out[method] = {
            "no_grasp": _rate(["NO_GRASP" in r["failure"] for r in rs]),
            "refused": _rate([r["failure"] == REFUSED for r in rs]),
            "wrong_grasp": _rate([r["failure"] in ("holds the person's part", "holds too little of the object")
                                  for r in rs]),
            "none_free_on_offer": _rate([not r["success"] and r.get("good_in_top_k", 0) == 0 for r in rs]),
            "good_grasp_on_offer": _rate([r.get("good_in_top_k", 0) > 0 for r in rs]),
            "area_precision": round(float(np.mean([a["precision"] for a in areas])), 3) if areas else None,
            "area_recall": round(float(np.mean([a["recall"] for a in areas])), 3) if areas else None,
        }
    return out


def markdown(report: dict[str, Any]) -> str:
    """The table (success rate %), the per-pair table and the notes."""
    head = ["method", "conv. simple", "conv. complex", "unconventional", "average"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in report["rows"]:
        cells = [_pct(row["groups"][g]) for g in GROUPS] + [_pct(row["average"])]
        lines.append(f"| {row['method']} | " + " | ".join(cells) + " |")
    methods = [m for m in METHODS if report["pairs"] and m in report["pairs"][0]["rates"]]
    lines += ["", "Per pair (success %, trials):", "",
              "| pair | group | person holds | trials | " + " | ".join(methods) + " |",
              "|" + "---|" * (4 + len(methods))]
    for e in report["pairs"]:
        lines.append(f"| {e['object']} / {e['task']} | {e['group']} | {e['human_part']} | {e['n_trials']} | "
                     + " | ".join(_pct(e["rates"][m]) for m in methods) + " |")
    diag = diagnostics(report)
    lines += ["", "Diagnostics over all trials (%): no grasp at all; refused honestly (the planner said no "
              "grasp leaves the part free); a wrong grasp (called compliant, but holds the person's part or too "
              "little); failed with no ranked grasp that leaves the part free; some ranked grasp of the planner "
              "would have passed; precision / recall of the predicted human area on the perceived cloud:", "",
              "| method | no grasp | refused honestly | wrong grasp | none free on offer | good grasp on offer "
              "| area precision | area recall |", "|---|---|---|---|---|---|---|---|"]
    for method, d in diag.items():
        lines.append(f"| {method} | {_pct(d['no_grasp'])} | {_pct(d['refused'])} | {_pct(d['wrong_grasp'])} | "
                     f"{_pct(d['none_free_on_offer'])} | {_pct(d['good_grasp_on_offer'])} | "
                     f"{_pct(d['area_precision'])} | {_pct(d['area_recall'])} |")
    meta = report.get("meta", {})
    lines += ["", "Failures of ours (offline) by cause: "
              + (", ".join(f"{k} {v}" for k, v in sorted(causes(report).items())) or "none") + "."]
    results = [t["results"] for e in report["pairs"] for t in e["trials"]]
    for method in ("ours_offline", "ours_gt"):
        failed = [r[method] for r in results if method in r and not r[method]["success"]]
        none_free = [r for r in failed if r.get("good_in_top_k", 0) == 0]
        lines.append(f"- {method}: {len(failed)} failed; no grasp on offer leaves the part free in {len(none_free)}"
                     f" (refused honestly {sum(r['failure'] == REFUSED for r in none_free)}); refused honestly in "
                     f"all {sum(r['failure'] == REFUSED for r in failed)}")
    for key in ("trials", "real_scans", "transfer", "openai", "code", "success_test"):
        if key in meta:
            lines.append(f"- {key.replace('_', ' ')}: {meta[key]}")
    return "\n".join(lines) + "\n"


def save_chart(report: dict[str, Any], path: Path) -> None:
    """Grouped bars: one group of bars per benchmark group and the average, one bar per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in report["rows"] if r["average"] is not None]
    columns = [*GROUPS, "average"]
    fig, ax = plt.subplots(figsize=(10, 4.2))
    width = 0.8 / max(len(rows), 1)
    for k, row in enumerate(rows):
        values = [row["groups"].get(c) if c != "average" else row["average"] for c in columns]
        xs = np.arange(len(columns)) + (k - (len(rows) - 1) / 2) * width
        ax.bar(xs, [100 * (v or 0.0) for v in values], width, label=row["method"])
    ax.set_xticks(np.arange(len(columns)), [c.replace("_", " ") for c in columns])
    ax.set_ylabel("successful handover grasps (%)")
    ax.set_ylim(0, 105)
    ax.set_title("Task-oriented handover grasps (Table 4 analogue)")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
