"""Occlusion / semantic volumes and view gains against a numpy loop reference and analytic
scenes."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from raycast_reference import gain as ref_gain
from raycast_reference import volumes as ref_volumes

from apeg_mjx import raycast
from apeg_mjx.ik import look_at

GRID = raycast.GridConfig()


def _observe(boxes, eye, target, res=48, fovy=58.0):
    """Points (P, 3) and validity that MuJoCo C's mj_ray sees of a table plane and boxes.

    ``boxes``: list of (centre, half size). The camera at ``eye`` looks at ``target``.
    """
    spec = mujoco.MjSpec()
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1, 1, 0.01])
    for c, h in boxes:
        spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, pos=list(c), size=list(h))
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    R = look_at(eye, target)
    rays = raycast.view_rays(res, fovy)
    pts, ok = [], []
    gid = np.zeros(1, np.int32)
    for r in rays:
        v = R @ r
        dist = mujoco.mj_ray(m, d, np.asarray(eye, float), v, None, 1, -1, gid)
        ok.append(dist >= 0)
        pts.append(np.asarray(eye) + max(dist, 0.0) * v)
    return np.array(pts), np.array(ok), R


def _volumes(points, valid, scores, eye, grid=GRID):
    f = jax.jit(lambda p, v, s, e: raycast.observation_volumes(p, v, s, e, grid))
    return [np.asarray(x) for x in f(jnp.asarray(points, jnp.float32), jnp.asarray(valid),
                                     jnp.asarray(scores, jnp.float32),
                                     jnp.asarray(eye, jnp.float32))]


def test_traverse_visits_each_crossed_voxel_once_in_order():
    from raycast_reference import ray_voxels

    g = raycast.GridConfig(origin=(0, 0, 0), size=(0.08, 0.06, 0.05), voxel=0.01)
    rng = np.random.default_rng(0)
    for _ in range(40):
        o = rng.uniform(-0.05, 0.13, 3)
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        cells, ok = jax.jit(lambda o, d: raycast.traverse(o, d, g))(jnp.asarray(o, jnp.float32),
                                                                    jnp.asarray(d, jnp.float32))
        ours = [tuple(int(v) for v in c) for c, k in zip(np.asarray(cells), np.asarray(ok)) if k]
        assert ours == ray_voxels(o, d, g.origin, g.shape, g.voxel)


def test_volumes_and_gains_match_the_numpy_reference():
    # Faces and the table plane lie mid-voxel, so float32 rounding cannot move a point's voxel.
    g = raycast.GridConfig(origin=(-0.1, -0.1, -0.01), size=(0.2, 0.2, 0.1), voxel=0.02)
    eye = np.array([-0.25, 0.05, 0.3])
    pts, ok, _ = _observe([((0.0, 0.0, 0.03), (0.03, 0.035, 0.03))], eye, (0, 0, 0), res=16)
    scores = np.linspace(0.1, 0.9, len(pts))
    labels, v_occ, v_sem, _ = _volumes(pts, ok, scores, eye, g)
    surface, occ, sem = ref_volumes(pts, ok, scores, eye, g.origin, g.shape, g.voxel)
    assert np.array_equal(labels == raycast.SURFACE, surface)
    assert np.array_equal(v_occ, occ)
    np.testing.assert_allclose(v_sem, sem, rtol=1e-6)
    assert occ.sum() > 10
    rays = raycast.view_rays(6, 50.0)
    for view in ([0.25, 0.0, 0.25], [0.0, -0.3, 0.2]):
        R = look_at(view, (0, 0, 0))
        ours = float(raycast.view_gain(jnp.asarray(v_occ * v_sem), jnp.asarray(surface),
                                       jnp.asarray(view, jnp.float32), jnp.asarray(R, jnp.float32),
                                       rays, g))
        ref = ref_gain(occ * sem, surface, np.asarray(view), R, rays, g.origin, g.shape, g.voxel)
        assert ours == pytest.approx(ref, rel=1e-5, abs=1e-6)


def test_box_seen_from_above_occludes_exactly_what_lies_below_it():
    eye = np.array([0.0, 0.0, 0.6])
    half = 0.05
    pts, ok, _ = _observe([((0.0, 0.0, 0.025), (half, half, 0.025))], eye, (0, 0, 0), res=96)
    labels, v_occ, _, _ = _volumes(pts, ok, np.zeros(len(pts)), eye)
    v = GRID.voxel
    centres = np.stack(np.meshgrid(*[GRID.origin[k] + v * (np.arange(n) + 0.5)
                                     for k, n in enumerate(GRID.shape)], indexing="ij"), -1)
    x, y, z = centres[..., 0], centres[..., 1], centres[..., 2]
    occluded = labels == raycast.OCCLUDED
    # Inside the footprint (less a voxel), under the top face: all occluded.
    under = (np.abs(x) < half - v) & (np.abs(y) < half - v) & (z < 0.05 - v)
    assert np.all(occluded[under])
    # Nothing occluded outside the footprint grown by a voxel, nor above the top.
    near = (np.abs(x) < half + v) & (np.abs(y) < half + v) & (z < 0.05 + v)
    assert not np.any(occluded & ~near)


def test_hidden_space_behind_a_wall_is_best_revealed_from_behind_it():
    eye = np.array([-0.35, 0.0, 0.2])
    wall = ((0.0, 0.0, 0.1), (0.01, 0.15, 0.1))
    pts, ok, _ = _observe([wall], eye, (0, 0, 0.05))
    labels, v_occ, _, _ = _volumes(pts, ok, np.zeros(len(pts)), eye)
    surface = jnp.asarray(labels == raycast.SURFACE)
    views = np.array([[-0.35, 0.0, 0.2], [0.35, 0.0, 0.2], [0.0, 0.38, 0.15]])
    mats = np.stack([look_at(p, (0, 0, 0.05)) for p in views])
    best, gains = raycast.best_view(jnp.asarray(v_occ), surface, jnp.asarray(views, jnp.float32),
                                    jnp.asarray(mats, jnp.float32), raycast.view_rays(16, 58.0),
                                    GRID)
    gains = np.asarray(gains)
    assert int(best) == 1, gains
    assert gains[0] < 0.05 * gains[1]  # the first view's rays stop at the wall


def test_a_view_of_free_space_has_zero_gain():
    eye = np.array([0.0, 0.0, 0.6])
    pts, ok, _ = _observe([], eye, (0, 0, 0))
    labels, v_occ, _, _ = _volumes(pts, ok, np.ones(len(pts)), eye)
    assert v_occ.sum() == 0
    gain = raycast.view_gain(jnp.asarray(v_occ), jnp.asarray(labels == raycast.SURFACE),
                             jnp.asarray([0.3, 0.0, 0.3]), jnp.asarray(look_at([0.3, 0, 0.3],
                                                                               (0, 0, 0))),
                             raycast.view_rays(16, 58.0), GRID)
    assert float(gain) == 0.0


def test_semantics_break_an_occlusion_tie_toward_the_relevant_object():
    """Two equal boxes left and right of the camera: equal occlusion, unequal relevance."""
    eye = np.array([0.0, 0.0, 0.5])
    boxes = [((0.0, -0.1, 0.04), (0.04, 0.04, 0.04)), ((0.0, 0.1, 0.04), (0.04, 0.04, 0.04))]
    pts, ok, _ = _observe(boxes, eye, (0, 0, 0), res=64)
    scores = np.where(pts[:, 1] < -0.05, 0.9, 0.1) * (pts[:, 2] > 0.005)
    labels, v_occ, v_sem, _ = _volumes(pts, ok, scores, eye)
    surface = jnp.asarray(labels == raycast.SURFACE)
    views = np.array([[0.0, -0.35, 0.2], [0.0, 0.35, 0.2]])
    mats = np.stack([look_at(p, (0, 0, 0.02)) for p in views])
    args = (surface, jnp.asarray(views, jnp.float32), jnp.asarray(mats, jnp.float32),
            raycast.view_rays(16, 58.0), GRID)
    _, occ_gain = raycast.best_view(jnp.asarray(v_occ), *args)
    best, os_gain = raycast.best_view(jnp.asarray(v_occ * v_sem), *args)
    occ_gain, os_gain = np.asarray(occ_gain), np.asarray(os_gain)
    assert abs(occ_gain[0] - occ_gain[1]) < 0.1 * occ_gain.max()  # geometry alone: a tie
    assert int(best) == 0 and os_gain[0] > 3 * os_gain[1]


def test_metadata_grounder_is_graded(catalog):
    from apeg_mjx.grounding import BASE_SCORE, MetadataGrounder

    g = MetadataGrounder(catalog)
    s = dict(zip(["pear", "banana", "mug_red", "hammer"],
                 g.scores("fruit", ["pear", "banana", "mug_red", "hammer"])))
    assert s["pear"] == s["banana"] == 1.0
    assert BASE_SCORE <= s["mug_red"] < 1.0 and BASE_SCORE <= s["hammer"] < 1.0
    s2 = g.scores("apple", ["pear", "hammer"])
    assert s2[0] > s2[1] > 0.0  # another fruit ranks above a tool for "apple"


def test_perception_step_on_a_rendered_observation():
    """depth -> points round trip, heatmap, target region and v* from the pipeline."""
    from apeg_mjx.grounding import target_region
    from apeg_mjx.perception import perception_step

    eye = np.array([0.0, 0.0, 0.5])
    boxes = [((0.0, -0.1, 0.04), (0.04, 0.04, 0.04)), ((0.0, 0.1, 0.04), (0.04, 0.04, 0.04))]
    res, fovy = 48, 58.0
    pts, ok, R = _observe(boxes, eye, (0, 0, 0), res=res, fovy=fovy)
    depth = ((pts - eye) @ R)[:, 2] * -1.0  # z-depth along the optical axis
    depth = np.where(ok, depth, 0.0).reshape(res, res)
    seg = np.where(pts[:, 2] > 0.005, np.where(pts[:, 1] < 0, 0, 1), -1).reshape(res, res)
    f = 0.5 * res / np.tan(np.radians(fovy) / 2)
    K = np.array([[f, 0, res / 2], [0, f, res / 2], [0, 0, 1.0]])
    scores = np.array([0.9, 0.2], np.float32)
    views = np.array([[0.0, -0.35, 0.2], [0.0, 0.35, 0.2]])
    mats = np.stack([look_at(p, (0, 0, 0.02)) for p in views])
    best, gains, vol = jax.jit(lambda *a: perception_step(*a, GRID))(
        jax.random.PRNGKey(0), jnp.asarray(depth, jnp.float32), jnp.asarray(seg), jnp.asarray(K),
        jnp.asarray(eye, jnp.float32), jnp.asarray(R, jnp.float32), jnp.asarray(scores),
        jnp.asarray(views, jnp.float32), jnp.asarray(mats, jnp.float32),
        jnp.asarray(raycast.view_rays(12, 58.0)))
    back = np.asarray(vol["points"])[ok]
    np.testing.assert_allclose(back, pts[ok], atol=1e-4)  # depth -> world points inverts the camera
    assert int(best) == 0
    obj, mask = target_region(vol["points"], vol["valid"], jnp.asarray(seg).reshape(-1),
                              jnp.asarray(scores), 2)
    assert int(obj) == 0 and np.all(np.asarray(vol["points"])[np.asarray(mask)][:, 1] < 0)


def test_next_best_view_modes():
    from apeg_mjx.perception import next_best_view

    eye = np.array([-0.35, 0.0, 0.2])
    pts, ok, _ = _observe([((0.0, 0.0, 0.1), (0.01, 0.15, 0.1))], eye, (0, 0, 0.05), res=32)
    scores = np.full(len(pts), 0.5)
    labels, v_occ, v_sem, _ = _volumes(pts, ok, scores, eye)
    vol = {"labels": jnp.asarray(labels), "v_occ": jnp.asarray(v_occ),
           "v_os": jnp.asarray(v_occ * v_sem)}
    views = np.array([[-0.35, 0.0, 0.2], [0.35, 0.0, 0.2], [0.0, 0.38, 0.15]])
    mats = np.stack([look_at(p, (0, 0, 0.05)) for p in views])
    args = (jnp.asarray(views, jnp.float32), jnp.asarray(mats, jnp.float32),
            raycast.view_rays(12, 58.0), GRID)
    b_joint, g_joint = next_best_view(jax.random.PRNGKey(0), vol, *args, mode="joint")
    b_occ, g_occ = next_best_view(jax.random.PRNGKey(0), vol, *args, mode="occlusion")
    assert int(b_joint) == int(b_occ) == 1
    # With a uniform relevance of 0.5 the joint gain is half the occlusion gain.
    np.testing.assert_allclose(np.asarray(g_joint), 0.5 * np.asarray(g_occ), rtol=1e-5)
    picks = {int(next_best_view(jax.random.PRNGKey(k), vol, *args, mode="random")[0])
             for k in range(20)}
    assert picks == {0, 1, 2}
    with pytest.raises(ValueError, match="mode='best'"):
        next_best_view(jax.random.PRNGKey(0), vol, *args, mode="best")
