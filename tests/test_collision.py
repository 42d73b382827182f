"""Primitive fits against analytic shapes and volumes."""

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

from apeg_mjx.scene_gen import collision


def _mc_volume(prim, n=200_000, seed=0):
    r = prim.rbound
    pts = np.random.default_rng(seed).uniform(-r, r, (n, 3)) + np.array(prim.pos)
    return prim.contains(pts).mean() * (2 * r) ** 3


def test_primitive_contains_matches_analytic_volume():
    q = trimesh.transformations.quaternion_from_euler(0.3, -0.5, 1.1)  # wxyz
    for prim in (collision.Primitive("box", (0.03, 0.01, 0.02), (0.1, 0, 0), tuple(q)),
                 collision.Primitive("capsule", (0.01, 0.03, 0.0), (0, 0.1, 0), tuple(q)),
                 collision.Primitive("sphere", (0.02, 0.0, 0.0), (0, 0, 0.1), (1, 0, 0, 0))):
        assert abs(_mc_volume(prim) / prim.volume - 1.0) < 0.02, prim.kind


def test_box_and_sphere_fit_themselves():
    box = trimesh.creation.box((0.08, 0.03, 0.05))
    box.apply_transform(trimesh.transformations.random_rotation_matrix(seed=1))
    prims = collision.fit_primitives(box, [box.vertices])
    assert [p.kind for p in prims] == ["box"]
    assert collision.fit_iou(box, prims) > 0.99
    ball = trimesh.creation.icosphere(3, 0.03)
    prims = collision.fit_primitives(ball, [ball.vertices])
    assert [p.kind for p in prims] == ["sphere"]
    assert collision.fit_iou(ball, prims) > 0.97


def test_long_cylinder_prefers_a_capsule():
    rod = trimesh.creation.capsule(height=0.12, radius=0.01)
    prims = collision.fit_primitives(rod, [rod.vertices])
    assert prims[0].kind == "capsule"
    assert collision.fit_iou(rod, prims) > 0.95


def test_split_convex_conserves_volume():
    pts = np.random.default_rng(0).normal(size=(200, 3))
    a, b = collision.split_convex(pts, np.array([0.3, 0.9, 0.1]) / np.linalg.norm([0.3, 0.9, 0.1]),
                                  np.array([0.1, 0.0, 0.0]))
    whole = ConvexHull(pts).volume
    assert np.isclose(ConvexHull(a).volume + ConvexHull(b).volume, whole, rtol=1e-9)


def test_refinement_improves_a_curved_part():
    """The banana's two coacd parts are curved; splitting them lifts the fit well above."""
    from apeg_mjx.scene_gen.assets import object_asset
    from apeg_mjx.scene_gen.catalog import builtin_catalog

    asset = object_asset(builtin_catalog()["banana"])
    parts = list(asset.parts)
    single = collision.fit_primitives(asset.mesh, parts, max_primitives=len(parts))
    refined = collision.fit_primitives(asset.mesh, parts)
    assert len(single) == len(parts) < len(refined) <= collision.MAX_PRIMITIVES
    assert collision.fit_iou(asset.mesh, refined) > collision.fit_iou(asset.mesh, single) + 0.08
