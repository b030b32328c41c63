"""``db``: the exemplar library: list its entries, show one, add one (no retraining needed)."""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("db", help="the exemplar library: list | show ID | add | build",
                              description=__doc__.replace("``", "'"))
    p.add_argument("--root", type=Path, default=None,
                   help="library folder (default: AFT_EXEMPLAR_DIR or the bundled database/exemplars)")
    sub = p.add_subparsers(dest="db_command", required=True, metavar="ACTION")
    ls = sub.add_parser("list", help="one line per entry")
    ls.add_argument("--json", action="store_true", help="print the entries as JSON")
    ls.set_defaults(func=cmd_list)
    show = sub.add_parser("show", help="one entry in detail")
    show.add_argument("id")
    show.add_argument("--json", action="store_true", help="print the entry as JSON")
    show.set_defaults(func=cmd_show)
    add = sub.add_parser("add", help="validate and add an entry from a mesh and per-vertex part labels")
    add.add_argument("--mesh", type=Path, required=True, help="triangle mesh in metres (.ply, .obj, .off, .stl)")
    add.add_argument("--labels", type=Path, required=True, help=".npy integer part index per vertex")
    add.add_argument("--parts", nargs="+", required=True, help="part names in label order, e.g. handle head")
    add.add_argument("--object", required=True, help="object class, e.g. spatula")
    add.add_argument("--task", required=True, help='the task, e.g. "flip pancakes"')
    add.add_argument("--human-parts", nargs="+", required=True, help="the part(s) the person holds")
    add.add_argument("--id", default=None, help="entry id (default: <object>-<first word of task>)")
    add.add_argument("--grip-fraction", type=float, default=0.5,
                     help="grip centre along the human part, 0 = far end, 1 = next to the other parts")
    add.add_argument("--sigma-m", type=float, default=None, help="heat width over the surface (metres)")
    add.add_argument("--overwrite", action="store_true", help="replace an entry of the same id")
    add.set_defaults(func=cmd_add)
    build = sub.add_parser("build", help="(re)write the four default entries from the shape generator")
    build.set_defaults(func=cmd_build)


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def cmd_list(args: argparse.Namespace) -> int:
    from database.exemplars import ExemplarError, load_library

    try:
        lib = load_library(args.root)
    except ExemplarError as exc:
        return _fail(str(exc))
    if args.json:
        print(json.dumps([{"id": e.id, "object_class": e.object_class, "task": e.task,
                           "part_names": list(e.part_names), "human_parts": e.human_parts,
                           "n_vertices": len(e.vertices), "content_hash": e.content_hash} for e in lib]))
        return 0
    print(f"{'id':<18} {'object':<12} {'task':<14} {'parts':<24} {'human parts':<14} {'vertices':>8}  hash")
    for e in lib:
        print(f"{e.id:<18} {e.object_class:<12} {e.task:<14} {', '.join(e.part_names):<24} "
              f"{', '.join(e.human_parts):<14} {len(e.vertices):>8}  {e.content_hash[:12]}")
    return 0


def _summary(e) -> dict:
    import numpy as np

    return {"id": e.id, "object_class": e.object_class, "task": e.task, "part_names": list(e.part_names),
            "human_parts": e.human_parts, "n_vertices": len(e.vertices), "n_faces": len(e.faces),
            "extent_m": np.ptp(e.vertices, axis=0).round(4).tolist(),
            "part_vertex_counts": {p: int((e.part_labels == k).sum()) for k, p in enumerate(e.part_names)},
            "part_centres_m": {p: c.round(4).tolist() for p, c in e.part_centres().items()},
            "grip_centre_m": e.grip_centre.round(4).tolist(),
            "human_area_fraction": round(float(e.human_area.mean()), 4),
            "heat": e.info.get("heat", {}), "source": e.info.get("source", {}), "content_hash": e.content_hash}


def cmd_show(args: argparse.Namespace) -> int:
    from database.exemplars import ExemplarError, get_exemplar

    try:
        e = get_exemplar(args.id, args.root)
    except ExemplarError as exc:
        return _fail(str(exc))
    s = _summary(e)
    if args.json:
        print(json.dumps(s))
        return 0
    for key, value in s.items():
        print(f"{key + ':':<22} {value}")
    return 0


def cmd_add(args: argparse.Namespace) -> int:
    import numpy as np

    from database.exemplars import ExemplarError, HeatSpec, add_exemplar
    from database.shapes.mesh import read_mesh

    try:
        if not args.mesh.is_file():
            raise ValueError(f"{args.mesh}: no such mesh file")
        vertices, faces = read_mesh(args.mesh)
        if not args.labels.is_file():
            raise ValueError(f"{args.labels}: no such labels file")
        labels = np.load(args.labels, allow_pickle=False)
        if not 0.0 <= args.grip_fraction <= 1.0:
            raise ValueError("--grip-fraction must lie in [0, 1]")
        entry_id = args.id or f"{args.object}-{re.sub(r'[^a-z0-9]+', '-', args.task.lower()).strip('-').split('-')[0]}"
        e = add_exemplar(entry_id, args.object, args.task, vertices, faces, labels, args.parts, args.human_parts,
                         root=args.root, heat=HeatSpec(grip_fraction=args.grip_fraction, sigma_m=args.sigma_m),
                         source={"mesh": args.mesh.name, "labels": args.labels.name}, overwrite=args.overwrite)
    except (ExemplarError, ValueError) as exc:
        return _fail(str(exc))
    print(f"added {e.id}: {e.object_class} / {e.task}, {len(e.vertices)} vertices, human parts "
          f"{', '.join(e.human_parts)} ({100 * e.human_area.mean():.1f} % of vertices in the human area, "
          f"{e.info['heat']['method']} heat), hash {e.content_hash[:12]}")
    return 0


def cmd_build(args: argparse.Namespace) -> int:
    from database.exemplars import build_default_library

    for e in build_default_library(args.root):
        print(f"wrote {e.id} ({len(e.vertices)} vertices, hash {e.content_hash[:12]})")
    return 0
