"""The exemplar library: the bundled entries, heat maps, hashes, validation of new entries."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest

from database.exemplars import (
    DEFAULT_ROOT,
    ExemplarError,
    HeatSpec,
    add_exemplar,
    built_from,
    get_exemplar,
    human_heat_map,
    load_library,
    read_manifest,
    without_classes,
)
from tests.database.meshes import mesh_of


@pytest.fixture(scope="module")
def library():
    return {e.id: e for e in load_library()}


@pytest.fixture(scope="module")
def spoon():
    return mesh_of("spoon")


def test_bundled_library_is_the_papers_compact_set_and_one_entry_per_further_class(library):
    from database.shapes import CLASSES

    assert {"mug-drink", "hammer-hammer", "pan-cook", "bottle-drink"} <= set(library)
    assert {(e.object_class, e.task, tuple(e.human_parts)) for e in library.values()} >= {
        ("mug", "drink", ("handle",)), ("hammer", "hammer", ("handle",)),
        ("pan", "cook", ("handle",)), ("bottle", "drink", ("body",))}
    assert sorted(e.object_class for e in library.values()) == sorted(CLASSES)
    # every entry is tagged with the generator class it was built from, so a class can be left out
    assert all(built_from(e) == e.object_class for e in library.values())


def test_leaving_a_class_out_drops_its_entries_and_those_built_from_it(library):
    entries = list(library.values())
    kept = without_classes(entries, ["Mug", "hammer"])
    assert {e.id for e in entries} - {e.id for e in kept} == {"mug-drink", "hammer-hammer"}
    relabelled = replace(library["pan-cook"], object_class="wok")  # renamed, but built from a pan
    assert without_classes([relabelled], ["pan"]) == []


@pytest.mark.parametrize("entry_id", ["mug-drink", "hammer-hammer", "pan-cook", "bottle-drink"])
def test_entry_arrays_and_heat(library, entry_id):
    e = library[entry_id]
    n = len(e.vertices)
    assert e.vertices.dtype == np.float64 and e.faces.dtype == np.int64 and e.part_labels.shape == (n,)
    assert e.human_heat.dtype == np.float32 and e.human_heat.shape == (n,)
    assert e.human_heat.min() >= 0 and e.human_heat.max() == pytest.approx(1.0)
    np.testing.assert_array_equal(e.human_area, e.human_heat >= e.info["heat"]["threshold"])
    # peaked on the human part, where the grip centre is
    human = np.isin(e.part_labels, e.human_part_ids)
    assert np.mean(human[e.human_area]) > 0.95
    peak = int(np.argmax(e.human_heat))
    assert human[peak]
    np.testing.assert_allclose(e.vertices[peak], e.grip_centre, atol=0.01)
    assert 0.03 < e.human_area.mean() < 0.5
    # smooth: heat changes little along any edge
    a, b = e.faces[:, [0, 1, 2]].ravel(), e.faces[:, [1, 2, 0]].ravel()
    assert np.percentile(np.abs(e.human_heat[a] - e.human_heat[b]), 99) < 0.15
    assert set(e.part_centres()) == set(e.part_names)


def test_manifest_hashes_match(library):
    manifest = read_manifest()
    assert manifest["format_version"] == 1
    assert {m["id"]: m["content_hash"] for m in manifest["entries"]} == {
        i: e.content_hash for i, e in library.items()}


def test_tampered_entry_is_refused(tmp_path):
    root = tmp_path / "lib"
    shutil.copytree(DEFAULT_ROOT, root)
    meta_path = root / "mug-drink" / "exemplar.json"
    meta = json.loads(meta_path.read_text())
    meta["human_parts"] = ["body"]
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(ExemplarError, match="content hash mismatch"):
        load_library(root)
    with pytest.raises(ExemplarError, match="no exemplar 'teapot-pour'"):
        get_exemplar("teapot-pour", root)


def test_add_exemplar_is_usable_at_once(tmp_path, spoon):
    root = tmp_path / "lib"
    e = add_exemplar("spoon-eat", "spoon", "eat", spoon.vertices, spoon.faces, spoon.part_labels,
                     spoon.part_names, ["handle"], root=root, heat=HeatSpec(grip_fraction=0.4))
    assert e.info["heat"]["method"] == "geodesic"
    again = get_exemplar("spoon-eat", root)
    np.testing.assert_array_equal(again.human_heat, e.human_heat)
    first_hash = read_manifest(root)["library_hash"]
    add_exemplar("spoon-stir", "spoon", "stir", spoon.vertices, spoon.faces, spoon.part_labels,
                 spoon.part_names, ["handle"], root=root)
    assert [x.id for x in load_library(root)] == ["spoon-eat", "spoon-stir"]
    assert read_manifest(root)["library_hash"] != first_hash
    with pytest.raises(ExemplarError, match="already exists"):
        add_exemplar("spoon-eat", "spoon", "eat", spoon.vertices, spoon.faces, spoon.part_labels,
                     spoon.part_names, ["handle"], root=root)


@pytest.mark.parametrize(("change", "message"), [
    ({"entry_id": "Bad ID!"}, "must be lower-case"),
    ({"human_parts": ["blade"]}, "must be a non-empty subset"),
    ({"human_parts": ["handle", "bowl"]}, "nothing left to hold"),
    ({"part_names": ("handle",)}, r"must lie in \[0, 1\)"),
    ({"scale": 1000.0}, "millimetres"),
    ({"labels_cut": 1}, "one integer per vertex"),
    ({"nan": True}, "NaN"),
    ({"faces_shift": 10**6}, "out of range"),
])
def test_add_exemplar_validates(tmp_path, spoon, change, message):
    v = spoon.vertices * change.get("scale", 1.0)
    if change.get("nan"):
        v = v.copy()
        v[0, 0] = np.nan
    args = dict(entry_id="spoon-eat", object_class="spoon", task="eat", vertices=v,
                faces=spoon.faces + change.get("faces_shift", 0),
                part_labels=spoon.part_labels[change.get("labels_cut", 0):], part_names=spoon.part_names,
                human_parts=["handle"], root=tmp_path)
    args.update({k: val for k, val in change.items() if k in args})
    with pytest.raises(ExemplarError, match=message):
        add_exemplar(**args)
    assert not (tmp_path / "spoon-eat").exists()


def test_heat_falls_off_from_the_grip_centre(spoon):
    sigma = 0.02
    heat, centre, info = human_heat_map(spoon.vertices, spoon.faces, spoon.part_labels, [0], HeatSpec(sigma_m=sigma))
    assert info["method"] == "geodesic"
    d = np.linalg.norm(spoon.vertices - spoon.vertices[centre], axis=1)
    gauss = np.exp(-0.5 * (d / sigma) ** 2)
    # geodesic distance >= straight-line distance, so the heat stays under the Euclidean bump
    # (up to the heat method's few-percent distance error)
    assert np.all(heat <= gauss + 0.06)
    assert heat[d < 0.003].min() > 0.9
    assert heat[d > 3 * sigma].max() < 0.05
    # it fades fast off the human part: the bowl stays cold
    assert heat[spoon.part_labels == 1].max() < 0.2
