"""``aft-handover db``: list the bundled library, add a real mesh into a temporary library."""

from __future__ import annotations

import json

import pytest

from cli.main import main


def test_db_list_shows_the_bundled_exemplars(capsys):
    from database.exemplars import DEFAULT_ENTRIES

    assert main(["db", "list"]) == 0
    out = capsys.readouterr().out
    for entry in ("mug-drink", "hammer-hammer", "pan-cook", "bottle-drink", "wrench-tighten"):
        assert entry in out
    assert main(["db", "list", "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)) == len(DEFAULT_ENTRIES)


def test_db_show(capsys):
    assert main(["db", "show", "hammer-hammer", "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["human_parts"] == ["handle"] and shown["part_names"] == ["handle", "head"]
    assert main(["db", "show", "teapot-pour"]) == 2
    assert "no exemplar 'teapot-pour'" in capsys.readouterr().err


@pytest.mark.data
def test_db_add_real_mesh(shared_data, tmp_path, capsys):
    root = tmp_path / "lib"
    argv = ["db", "--root", str(root), "add", "--mesh", str(shared_data / "meshes" / "ycb_spatula.ply"),
            "--labels", str(shared_data / "labels" / "ycb_spatula.parts.npy"), "--parts", "handle", "blade",
            "--object", "spatula", "--task", "flip pancakes", "--human-parts", "handle", "--grip-fraction", "0.35"]
    assert main(argv) == 0, capsys.readouterr().err
    assert "added spatula-flip" in capsys.readouterr().out
    assert main(["db", "--root", str(root), "list", "--json"]) == 0
    (entry,) = json.loads(capsys.readouterr().out)
    assert entry["id"] == "spatula-flip" and entry["n_vertices"] == 4483

    from database.exemplars import get_exemplar

    e = get_exemplar("spatula-flip", root)
    assert e.info["heat"]["method"] == "geodesic"
    assert (e.part_labels[e.human_area] == 0).mean() > 0.95  # the heat sits on the handle
    # adding it again is refused; a wrong part name is refused with a clear message
    assert main(argv) == 2
    assert "already exists" in capsys.readouterr().err
    bad = [*argv[:-4], "--human-parts", "grip", "--id", "spatula-other"]
    assert main(bad) == 2
    assert "must be a non-empty subset" in capsys.readouterr().err


def test_db_add_missing_file(tmp_path, capsys):
    argv = ["db", "--root", str(tmp_path), "add", "--mesh", str(tmp_path / "none.ply"), "--labels",
            str(tmp_path / "none.npy"), "--parts", "a", "b", "--object", "x", "--task", "y", "--human-parts", "a"]
    assert main(argv) == 2
    assert "no such mesh file" in capsys.readouterr().err
