"""``train transfer`` and ``eval transfer``: the texture-transfer network's training and its evaluation."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from cli.main import command_group
from database.weights import MODELS_DIR

REPO = Path(__file__).resolve().parents[1]
CACHE_DIR = Path.home() / ".cache" / "aft-handover"


def cmd_train(args: argparse.Namespace) -> int:
    import dataclasses

    from tqdm import tqdm

    from services.transfer.training import CONFIGS, train

    config = CONFIGS[args.config]
    overrides = {k: v for k, v in {"input_type": args.input, "iterations": args.iterations,
                                   "threads": args.threads}.items() if v is not None}
    config = dataclasses.replace(config, **overrides)
    bar = tqdm(total=config.iterations, desc=f"train transfer ({config.name}, {config.input_type})",
               unit="it", file=sys.stderr)

    def progress(i: int, n: int, losses: dict[str, float]) -> None:
        bar.n = i
        bar.set_postfix({k: f"{v:.3g}" for k, v in losses.items() if k in ("loss", "contrast", "val_accuracy")},
                        refresh=False)
        bar.refresh()

    started = time.monotonic()
    ckpt_dir = args.checkpoint_dir or CACHE_DIR / "train" / f"{config.name}-{config.input_type}-{args.seed}"
    meta = train(config, args.out, seed=args.seed, resume=args.resume, checkpoint_dir=ckpt_dir,
                 cache_root=CACHE_DIR, progress=progress)
    bar.close()
    best = meta["metrics"]["best"]
    net, xyz = (100 * best.get(k, float("nan")) for k in ("val_accuracy", "val_accuracy_xyz"))
    print(f"trained {meta['model']} in {time.monotonic() - started:.0f} s; best validation part accuracy "
          f"{net:.1f} % (xyz NN {xyz:.1f} %) at iteration {best.get('iteration')}; weights in {args.out}")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    import dataclasses

    import torch
    from tqdm import tqdm

    from database.weights import available_models
    from services.transfer.evaluation import QUICK, EvalSettings, evaluate, markdown
    from shared.settings import default_data_dir

    torch.set_num_threads(args.threads)
    settings = QUICK if args.quick else EvalSettings()
    if args.views is not None:
        settings = dataclasses.replace(settings, views_per_shape=args.views)
    if args.no_real:
        settings = dataclasses.replace(settings, real=False)
    if args.classes:
        settings = dataclasses.replace(settings, classes=tuple(args.classes))
    models = available_models(args.models)
    if args.features:
        models = {f: p for f, p in models.items() if f in args.features}
    bar = tqdm(desc="eval transfer", unit="case", file=sys.stderr)

    def progress(i: int, n: int) -> None:
        bar.total = n
        bar.n = i
        bar.refresh()

    report, records = evaluate(settings, models, default_data_dir(), cache_root=CACHE_DIR,
                               progress=progress)
    bar.close()
    text = markdown(report["summary"], report["meta"])
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "transfer_eval.md").write_text(text)
        (args.out / "transfer_eval.json").write_text(json.dumps(report, indent=1))
        (args.out / "transfer_eval_records.json").write_text(json.dumps(records))
    print(json.dumps(report) if args.json else text)
    return 0


def cmd_eval_retrieval(args: argparse.Namespace) -> int:
    from services.transfer.evaluation import evaluate_retrieval
    from shared.settings import default_data_dir

    report = evaluate_retrieval(None if args.no_real else default_data_dir(), shapes_per_class=args.shapes,
                                views=args.views, cache_root=CACHE_DIR)
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"retrieval by shape ({report['signature']}):")
    for dataset, d in report["datasets"].items():
        print(f"  {dataset}: top-1 class accuracy {d['top1_accuracy']:.1f} % of {d['n']} views (similarity "
              f"{d['mean_similarity']:.2f}; own class left out: {d['left_out_mean_similarity']:.2f})")
        for cls, counts in sorted(d["left_out_retrieves"].items()):
            ranked = sorted(counts.items(), key=lambda x: -x[1])
            print(f"    {cls} left out -> " + ", ".join(f"{c} {n}" for c, n in ranked))
    return 0


#: ``services.transfer.training.CONFIGS`` keys (not imported here: that would load torch for every command).
TRAIN_CONFIGS = ("small", "paper", "tiny")


def register(sub: argparse._SubParsersAction) -> None:
    p = command_group(sub, "train", "train the learned models").add_parser(
        "transfer", help="self-supervised training of the texture-transfer network")
    p.add_argument("--config", choices=TRAIN_CONFIGS, default="small")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=MODELS_DIR, help="where the weights and metadata go")
    p.add_argument("--resume", action="store_true", help="continue from the last checkpoint")
    p.add_argument("--input", choices=["xyz", "hks", "wks"], help="input feature (default: the config's)")
    p.add_argument("--iterations", type=int, help="override the config's iteration count")
    p.add_argument("--threads", type=int, help="torch threads (default 2)")
    p.add_argument("--checkpoint-dir", type=Path, help="default ~/.cache/aft-handover/train/<run>")
    p.set_defaults(func=cmd_train)

    p = command_group(sub, "eval", "evaluate components").add_parser(
        "transfer", help="affordance transfer on partial clouds: the paper's Tables 1-3 on our data")
    p.add_argument("--json", action="store_true", help="print the JSON report instead of Markdown")
    p.add_argument("--out", type=Path, help="also write transfer_eval.{md,json} and the records here")
    p.add_argument("--quick", action="store_true", help="three classes, one view, no real scans (seconds)")
    p.add_argument("--views", type=int, help="partial views per shape")
    p.add_argument("--no-real", action="store_true", help="skip the real scans")
    p.add_argument("--classes", nargs="+", help="procedural query classes (default: every generator class)")
    p.add_argument("--models", type=Path, default=MODELS_DIR, help="folder of transfer_<feature>.pt")
    p.add_argument("--features", nargs="+", choices=["xyz", "hks", "wks"], help="only these trained models")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1: see the training note)")
    p.set_defaults(func=cmd_eval)

    p = command_group(sub, "eval", "evaluate components").add_parser(
        "retrieval", help="exemplar retrieval by shape: top-1 class accuracy on held-out partial views")
    p.add_argument("--json", action="store_true", help="print the JSON report (every view) instead of text")
    p.add_argument("--shapes", type=int, default=2, help="procedural test shapes per class")
    p.add_argument("--views", type=int, default=3, help="partial views per shape")
    p.add_argument("--no-real", action="store_true", help="skip the real scans")
    p.set_defaults(func=cmd_eval_retrieval)
