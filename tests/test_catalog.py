"""The object catalog: counts, vocabularies, mesh quality, fits, MuJoCo and MJX compilation."""

import json
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from apeg_mjx.scene_gen import catalog as cat_mod
from apeg_mjx.scene_gen import collision
from apeg_mjx.scene_gen.assets import object_asset
from apeg_mjx.scene_gen.catalog import model_mesh

VOCABULARY = (set(cat_mod.CLASSES) | set(cat_mod.COLOURS) | set(cat_mod.SHAPES)
              | set(cat_mod.FUNCTIONS))


def test_counts(catalog):
    assert len(catalog) >= 57
    labels = {m.label for m in catalog.models}
    keywords = set(catalog.keywords)
    assert len(keywords) >= 28
    assert labels <= keywords
    # Every keyword of each category matches at least one model, most match several.
    counts = {k: len(catalog.matching(k)) for k in keywords}
    assert min(counts.values()) >= 1
    assert sum(c >= 2 for c in counts.values()) > len(counts) / 2
    # All four VLG-style kinds are present: labels, classes, colour/shape, functions.
    for group in (cat_mod.CLASSES, cat_mod.SHAPES, cat_mod.FUNCTIONS):
        assert sum(1 for k in group if counts.get(k, 0) >= 1) >= 4
    assert sum(1 for k in cat_mod.COLOURS if counts.get(k, 0) >= 1) >= 8


def test_vocabulary_is_closed(catalog):
    for m in catalog.models:
        assert {m.object_class, m.colour, m.shape, *m.functions} <= VOCABULARY, m.name


def test_bad_model_field_is_named():
    bad = cat_mod.ObjectModel("x", "x", "fruit", "mauve", "round", (), 900.0, lambda: None)
    with pytest.raises(ValueError, match="colour 'mauve'"):
        cat_mod.validate_model(bad)


@pytest.mark.parametrize("name", [m.name for m in cat_mod.BUILTIN_MODELS])
def test_model_mesh_and_fit(name, catalog):
    model = catalog[name]
    mesh = model_mesh(model)
    assert mesh.is_watertight and mesh.volume > 0
    assert np.allclose(mesh.center_mass, 0.0, atol=1e-6)  # object frame at the centre of mass
    ext = np.sort(mesh.extents)
    assert 0.02 <= ext[-1] <= 0.25, ext
    asset = object_asset(model)
    assert 0.005 < asset.mass < 1.0
    assert np.isclose(asset.mass, mesh.volume * model.density)
    assert 1 <= len(asset.primitives) <= collision.MAX_PRIMITIVES
    assert asset.fit_iou >= collision.MIN_FIT_IOU, (name, asset.fit_iou)
    # Inertia is physical: positive principal moments obeying the triangle inequality.
    I = np.array(asset.full_inertia)
    M = np.array([[I[0], I[3], I[4]], [I[3], I[1], I[5]], [I[4], I[5], I[2]]])
    w = np.linalg.eigvalsh(M)
    assert w.min() > 0 and w[0] + w[1] >= w[2] * (1 - 1e-6)


def test_most_models_fit_the_gripper(catalog):
    """Most models have a side an 85 mm parallel gripper can close over."""
    graspable = [m for m in catalog.models if np.sort(model_mesh(m).extents)[0] <= 0.085]
    assert len(graspable) >= 0.9 * len(catalog)


def test_every_model_compiles_in_mujoco_and_mjx(catalog):
    from mujoco import mjx

    from apeg_mjx.scene_gen.scene import Scene, build_spec

    names = tuple(m.name for m in catalog.models)
    grid = [(0.3 * (i % 9), 0.3 * (i // 9), 0.2) for i in range(len(names))]
    poses = np.array([[*p, 1.0, 0.0, 0.0, 0.0] for p in grid])
    scene = Scene("Give me the banana", "banana", names, poses, (0,))
    model = build_spec(scene, catalog).compile()
    assert model.nbody == len(names) + 1
    mx = mjx.put_model(model)
    assert mx.ngeom == model.ngeom
    # The MJX variant without visual meshes holds only primitives (and the table plane).
    prim_model = build_spec(scene, catalog, visual_meshes=False).compile()
    assert {int(t) for t in prim_model.geom_type} <= {int(t) for t in (
        mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CAPSULE,
        mujoco.mjtGeom.mjGEOM_SPHERE)}
    mjx.put_model(prim_model)
    # MuJoCo's own mass from our explicit inertials equals the sum of the model masses.
    total = sum(object_asset(catalog[n]).mass for n in names)
    assert np.isclose(model.body_mass[1:].sum(), total)


def test_catalog_json_cli(catalog):
    out = subprocess.run([sys.executable, "-m", "apeg_mjx.scene_gen", "--catalog-json"],
                         capture_output=True, text=True, check=True)
    listing = json.loads(out.stdout)
    assert len(listing) == len(catalog)
    assert all({"name", "keywords", "fit_iou", "mass_kg"} <= set(e) for e in listing)
    assert {e["name"] for e in listing} == {m.name for m in catalog.models}
