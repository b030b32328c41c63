"""Bundled demo scenes load in the documented format; ``aft-handover scenes`` renders and pictures."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cli.main import main
from database.scenes import SCENES_DIR, bundled_scene, bundled_scenes
from shared.scene import load_scene


def test_bundled_scenes_are_listed_and_small():
    scenes = bundled_scenes()
    assert [s.name for s in scenes][:1] == ["mug_table"]
    assert {"mug", "hammer", "screwdriver", "spoon"} <= {s.target for s in scenes}
    assert any(len(s.objects) == 2 for s in scenes)
    for s in scenes:
        assert s.path.is_file() and s.path.stat().st_size < 400_000
    path, target, task = bundled_scene()
    assert path.name == "mug_table.npz" and target == "mug" and task == "drink"
    with pytest.raises(KeyError, match="no bundled scene"):
        bundled_scene("teapot")


@pytest.mark.parametrize("entry", bundled_scenes(), ids=lambda s: s.name)
def test_bundled_scene_format(entry):
    scene = load_scene(entry.path)
    assert scene.rgb.dtype == np.uint8 and scene.rgb.shape == (480, 640, 3)
    assert scene.depth.dtype == np.float32 and scene.depth.shape == (480, 640)
    assert 0.9 < scene.valid_depth().mean() < 1.0
    assert [o.object_class for o in scene.objects] == list(entry.objects)
    np.testing.assert_array_equal(scene.mask, scene.instance_ids == 1)
    assert scene.mask.sum() > 500
    # the target's points lie on the table, in front of the robot
    pts = scene.points_world(scene.mask)
    assert 0.0 <= np.median(pts[:, 2]) < 0.08
    assert 0.3 < np.median(pts[:, 0]) < 0.8
    assert scene.meta["bundled_scene"] == entry.name


def test_manifest_names_the_objects():
    manifest = json.loads((SCENES_DIR / "manifest.json").read_text())
    for s in manifest["scenes"]:
        assert len(s["object_names"]) == len(s["objects"]) == len(s["shape_seeds"])


def test_scenes_render_writes_scene_and_png(tmp_path, capsys):
    out, png = tmp_path / "s.npz", tmp_path / "s.png"
    assert main(["scenes", "render", "--object", "fork", "--seed", "2", "--out", str(out), "--png", str(png)]) == 0
    scene = load_scene(out)
    assert scene.objects[0].object_class == "fork"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "fork-0: fork, parts handle, tines" in capsys.readouterr().out
    assert main(["scenes", "render", "--object", "teapot", "--png", str(png)]) == 2
    assert "unknown object class" in capsys.readouterr().err


def test_scenes_show_refuses_a_bad_file(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    np.savez(bad, rgb=np.zeros((4, 4, 3), np.uint8), depth=np.zeros((4, 4), np.float32), K=np.eye(3))
    assert main(["scenes", "show", str(bad)]) == 2
    assert "no valid pixel" in capsys.readouterr().err
    assert main(["scenes", "show", "spoon_table"]) == 0


def test_scenes_bench_reports_times(capsys):
    assert main(["scenes", "bench", "--classes", "toothbrush", "--repeats", "1", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["generate_ms"]["toothbrush"]["cpu_p50"] > 0
    assert report["render_640x480_ms"]["wall_p50"] > 0
