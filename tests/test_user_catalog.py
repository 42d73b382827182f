"""A user's mesh folder through the same pipeline, and each bad-input error."""

import json

import numpy as np
import pytest
import trimesh

from apeg_mjx.scene_gen.assets import build_asset
from apeg_mjx.scene_gen.collision import MIN_FIT_IOU
from apeg_mjx.scene_gen.user_catalog import CatalogError, load_user_catalog


def _entry(file, name, **kw):
    e = {"file": file, "name": name, "label": name.split("_")[0], "class": "toy",
         "colour": "red", "shape": "cuboid"}
    e.update(kw)
    return e


def _folder(tmp_path, meshes, entries):
    for fname, mesh in meshes.items():
        if isinstance(mesh, bytes):
            (tmp_path / fname).write_bytes(mesh)
        else:
            mesh.export(tmp_path / fname)
    (tmp_path / "catalog.json").write_text(json.dumps({"models": entries}))
    return tmp_path


def test_user_folder_goes_through_the_pipeline(tmp_path, monkeypatch):
    monkeypatch.setenv("APEG_MJX_CACHE", str(tmp_path / "cache"))
    mm_box = trimesh.creation.box((40.0, 30.0, 20.0))  # millimetres
    ring = trimesh.creation.torus(0.03, 0.01, 24, 10)
    folder = _folder(tmp_path, {"block.stl": mm_box, "ring.ply": ring,
                                "can.obj": trimesh.creation.cylinder(0.03, 0.1)},
                     [_entry("block.stl", "block_mm", scale=0.001, keywords=["lego"]),
                      _entry("ring.ply", "ring_toy2", shape="ring", functions=["play"]),
                      _entry("can.obj", "can_user", **{"class": "container"}, shape="cylindrical",
                             functions=["drink"], density=900)])
    catalog = load_user_catalog(folder)
    assert [m.name for m in catalog.models] == ["block_mm", "ring_toy2", "can_user"]
    assert "lego" in catalog["block_mm"].keywords
    assert catalog["ring_toy2"].concave and not catalog["can_user"].concave
    block = build_asset(catalog["block_mm"])
    np.testing.assert_allclose(np.sort(block.extents), [0.02, 0.03, 0.04], atol=1e-9)
    for m in catalog.models:
        assert build_asset(m).fit_iou >= MIN_FIT_IOU
    from apeg_mjx.scene_gen.scene import SceneConfig, generate_scene

    scene = generate_scene(SceneConfig(objects=4, seed=0, instruction="Give me the lego",
                                       settle_seconds=0.5), catalog)
    assert scene.keyword == "lego" and scene.target_ids


def _open_tube():
    tube = trimesh.creation.cylinder(0.02, 0.08, sections=24)
    keep = np.abs(tube.face_normals[:, 2]) < 0.5  # drop both caps: two 24-edge holes
    return trimesh.Trimesh(tube.vertices, tube.faces[keep])


@pytest.mark.parametrize("meshes,entry,message", [
    ({"bad.obj": b"this is not a mesh\x00\x01"}, _entry("bad.obj", "bad"),
     "bad.obj.*(unreadable|empty)"),
    ({"empty.obj": b"# no faces\nv 0 0 0\n"}, _entry("empty.obj", "empty"), "empty.obj.*empty"),
    ({"tube.stl": _open_tube()}, _entry("tube.stl", "tube"), "tube.stl.*not watertight"),
    ({"huge.stl": trimesh.creation.box((2.0, 1.0, 1.0))}, _entry("huge.stl", "huge"),
     r"huge.stl.*absurd size.*\[0.01, 0.5\]"),
    ({"mm.stl": trimesh.creation.box((40.0, 30.0, 20.0))}, _entry("mm.stl", "mm"),
     "mm.stl.*absurd size.*0.001 for millimetres"),
    ({}, _entry("missing.obj", "missing"), "missing.obj: does not exist"),
    ({"b.stl": trimesh.creation.box((0.04, 0.03, 0.02))}, _entry("b.stl", "b", colour="mauve"),
     "models\\[0\\].*colour 'mauve'"),
    ({"b.stl": trimesh.creation.box((0.04, 0.03, 0.02))}, {"file": "b.stl"},
     "models\\[0\\]: missing fields \\['name'"),
    ({"b.txt": b"x"}, _entry("b.txt", "b"), "b.txt.*is not one of"),
])
def test_bad_input_is_named(tmp_path, meshes, entry, message):
    folder = _folder(tmp_path, meshes, [entry])
    with pytest.raises(CatalogError, match=message):
        load_user_catalog(folder)


def test_bad_metadata_file(tmp_path):
    with pytest.raises(CatalogError, match="catalog.json: metadata file not found"):
        load_user_catalog(tmp_path)
    (tmp_path / "catalog.json").write_text("{not json")
    with pytest.raises(CatalogError, match="not valid JSON"):
        load_user_catalog(tmp_path)


BOX = {"b.stl": trimesh.creation.box((0.04, 0.03, 0.02))}
NAN_OBJ = (b"v 0 0 0\nv 0.04 0 0\nv 0 0.04 0\nv nan 0 0.04\n"
           b"f 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")


@pytest.mark.parametrize("meshes,entry,message", [
    (BOX, _entry("b.stl", "b", keywords="ycb"), r"keywords must be a list of words.*'ycb'"),
    (BOX, _entry("b.stl", "b", functions="eat"), r"functions must be a list of words.*'eat'"),
    (BOX, _entry("b.stl", "b", concave="false"), r"concave must be true or false, got 'false'"),
    (BOX, _entry("b.stl", "#box"), r"name '#box' must be letters"),
    (BOX, _entry("b.stl", "b", density="heavy"), "scale and density must be numbers"),
    ({"n.obj": NAN_OBJ}, _entry("n.obj", "n"), r"n.obj: 1 vertices are not finite"),
])
def test_strings_where_lists_or_booleans_belong_and_bad_vertices_are_refused(
        tmp_path, meshes, entry, message):
    folder = _folder(tmp_path, meshes, [entry])
    with pytest.raises(CatalogError, match=message):
        load_user_catalog(folder)
