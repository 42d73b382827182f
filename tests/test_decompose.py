"""coacd decomposition and its on-disk cache."""

import numpy as np
import pytest
import trimesh

from apeg_mjx.scene_gen import decompose
from apeg_mjx.scene_gen.decompose import CoacdParams


@pytest.fixture
def l_shape():
    a = trimesh.creation.box((0.06, 0.02, 0.02))
    b = trimesh.creation.box((0.02, 0.02, 0.04))
    b.apply_translation((0.02, 0.0, 0.03))
    return trimesh.boolean.union([a, b], engine="manifold")


FAST = CoacdParams(resolution=400, mcts_iterations=30, max_convex_hull=4)


def test_cache_hit_on_second_run(l_shape, tmp_path, monkeypatch):
    monkeypatch.setenv("APEG_MJX_CACHE", str(tmp_path))
    parts, hit = decompose.decompose(l_shape, FAST)
    assert not hit and 2 <= len(parts) <= 4
    files = list((tmp_path / "coacd").glob("*.npz"))
    assert len(files) == 1
    # The second run must not decompose at all.
    def no_coacd(*a, **k):
        raise AssertionError("coacd ran on a cached mesh")
    monkeypatch.setattr(decompose, "run_coacd", no_coacd)
    again, hit = decompose.decompose(l_shape, FAST)
    assert hit and len(again) == len(parts)
    for p, q in zip(parts, again):
        np.testing.assert_array_equal(p, q)
    # The parts cover the L: their hulls' volumes add up to about the mesh volume.
    vol = sum(trimesh.convex.convex_hull(p).volume for p in parts)
    assert abs(vol / l_shape.volume - 1.0) < 0.15


def test_key_depends_on_mesh_and_parameters(l_shape):
    k = decompose.mesh_key(l_shape, FAST)
    assert k == decompose.mesh_key(l_shape.copy(), FAST)
    assert k != decompose.mesh_key(l_shape, CoacdParams(resolution=500, mcts_iterations=30,
                                                         max_convex_hull=4))
    moved = l_shape.copy()
    moved.apply_translation((0.001, 0, 0))
    assert k != decompose.mesh_key(moved, FAST)


def test_shipped_cache_covers_every_concave_model(catalog, tmp_path, monkeypatch):
    """A fresh install decomposes nothing: every concave model's parts ship with the package."""
    from apeg_mjx.scene_gen.catalog import model_mesh

    monkeypatch.setenv("APEG_MJX_CACHE", str(tmp_path))  # an empty user cache
    for m in catalog.models:
        if m.concave:
            assert decompose.cached_parts(model_mesh(m), CoacdParams()) is not None, m.name


def test_bad_parameters_are_named():
    with pytest.raises(ValueError, match="CoacdParams.threshold"):
        CoacdParams(threshold=5.0)
