"""Bundled demo scenes: small rendered RGB-D frames of procedural tools on a table, in the scene
file format (``shared.scene``), for the embedded demo, benchmarks and tests. ``manifest.json``
names each scene's file, its objects (class, shape seed), the target object and a task;
``README.md`` describes them. ``build_bundled_scenes()`` remakes them deterministically."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

SCENES_DIR = Path(__file__).resolve().parent


@dataclass(frozen=True)
class BundledScene:
    """One bundled scene: ``target`` is the object to hand over (instance 1, the scene's mask)."""

    name: str
    path: Path
    target: str
    task: str
    objects: tuple[str, ...]
    shape_seeds: tuple[int, ...]
    seed: int


#: (name, object classes (target first), shape seeds, scene seed, task)
SPECS: tuple[tuple[str, tuple[str, ...], tuple[int, ...], int, str], ...] = (
    ("mug_table", ("mug",), (21,), 1, "drink"),
    ("hammer_table", ("hammer",), (22,), 2, "hammer a nail"),
    ("screwdriver_table", ("screwdriver",), (23,), 3, "tighten a screw"),
    ("spoon_table", ("spoon",), (24,), 4, "stir the soup"),
    ("knife_and_mug", ("knife", "mug"), (25, 26), 5, "cut bread"),
)


def bundled_scenes(root: Path = SCENES_DIR) -> list[BundledScene]:
    """The scenes listed in ``root/manifest.json``, in order."""
    manifest = json.loads((root / "manifest.json").read_text())
    return [BundledScene(s["name"], root / s["file"], s["target"], s["task"], tuple(s["objects"]),
                         tuple(s["shape_seeds"]), s["seed"]) for s in manifest["scenes"]]


def bundled_scene(name: str | None = None, root: Path = SCENES_DIR) -> tuple[Path, str, str]:
    """(scene file, target object, task) of the scene ``name`` (default: the first)."""
    scenes = bundled_scenes(root)
    if name is None:
        s = scenes[0]
    else:
        by_name = {s.name: s for s in scenes}
        if name not in by_name:
            raise KeyError(f"no bundled scene {name!r}; known: {', '.join(by_name)}")
        s = by_name[name]
    return s.path, s.target, s.task


def _fully_visible(scene, margin_px: int = 8) -> bool:
    """Every object is in view, away from the image border, and not hidden behind another."""
    ids = scene.instance_ids
    border = ids.copy()
    border[margin_px:-margin_px, margin_px:-margin_px] = 0
    return all((ids == k).sum() > 500 for k in range(1, len(scene.objects) + 1)) and not border.any()


def build_bundled_scenes(root: Path = SCENES_DIR, max_tries: int = 20) -> list[BundledScene]:
    """Render every scene of :data:`SPECS` (first camera draw that sees every object whole)."""
    from database.render import SensorNoise, random_scene
    from shared.scene import save_scene

    noise = SensorNoise(rgb_noise=0.0)  # colour noise would triple the file size
    entries = []
    for name, classes, shape_seeds, seed, task in SPECS:
        for attempt in range(max_tries):
            scene = random_scene(classes, seed * 1000 + attempt, noise=noise, shape_seeds=shape_seeds)
            if _fully_visible(scene):
                break
        else:
            raise RuntimeError(f"{name}: no camera draw in {max_tries} sees every object whole")
        scene.meta["bundled_scene"] = name
        save_scene(root / f"{name}.npz", scene)
        entries.append({"name": name, "file": f"{name}.npz", "target": classes[0], "task": task,
                        "objects": list(classes), "shape_seeds": list(shape_seeds), "seed": seed * 1000 + attempt,
                        "object_names": [o.name for o in scene.objects]})
    (root / "manifest.json").write_text(json.dumps({"format_version": 1, "scenes": entries}, indent=1) + "\n")
    return bundled_scenes(root)
