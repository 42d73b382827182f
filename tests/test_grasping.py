"""Grasp candidates: stroke, collisions against the observed cloud, empty regions."""

import jax
import jax.numpy as jnp
import numpy as np

from apeg_mjx import grasping
from apeg_mjx.assets.ur5e_robotiq import FINGER_STROKE
from test_raycast import _observe

GEN = jax.jit(lambda r, rm, s, sm, c: grasping.generate_grasps(r, rm, s, sm, c))


def _box_scene(half=(0.02, 0.03, 0.025)):
    eye = np.array([0.0, 0.05, 0.5])
    pts, ok, _ = _observe([((0.0, 0.0, half[2]), half)], eye, (0, 0, 0), res=64)
    on_box = ok & (pts[:, 2] > 0.003)
    return pts, ok, on_box, eye


def _independent_collision(pos, R, width, scene):
    """numpy: does any scene point fall inside a finger or the palm of the open gripper?"""
    local = (scene - pos) @ R
    h = min(width, FINGER_STROKE) / 2
    fz = (-grasping.FINGER_LENGTH + 0.01, 0.01)
    inside = False
    for sign in (1, -1):
        y0 = sign * (h + grasping.FINGER_THICKNESS / 2)
        inside |= np.any((np.abs(local[:, 0]) <= grasping.FINGER_WIDTH / 2)
                         & (np.abs(local[:, 1] - y0) <= grasping.FINGER_THICKNESS / 2)
                         & (local[:, 2] >= fz[0]) & (local[:, 2] <= fz[1]))
    px, py, pz = grasping.PALM_HALF
    inside |= np.any((np.abs(local[:, 0]) <= px) & (np.abs(local[:, 1]) <= py)
                     & (np.abs(local[:, 2] + grasping.FINGER_LENGTH + pz) <= pz))
    return inside


def test_box_candidates_respect_stroke_and_observed_cloud():
    pts, ok, on_box, eye = _box_scene()
    pos, rot, width, score, mask = (np.asarray(x) for x in GEN(
        jnp.asarray(pts, jnp.float32), jnp.asarray(on_box), jnp.asarray(pts, jnp.float32),
        jnp.asarray(ok), jnp.asarray(eye, jnp.float32)))
    assert mask.sum() >= 4
    assert np.all(width[mask] <= FINGER_STROKE + 1e-6)
    for k in np.nonzero(mask)[0]:
        assert not _independent_collision(pos[k], rot[k], width[k], pts[ok]), k
        np.testing.assert_allclose(rot[k].T @ rot[k], np.eye(3), atol=1e-5)
    best = int(np.argmax(np.where(mask, score, -1)))
    assert rot[best][2, 2] < -0.95  # the top candidate approaches from above
    # It closes across the box: 40 or 60 mm, plus the 10 mm margin.
    assert min(abs(width[best] - 0.05), abs(width[best] - 0.07)) < 0.008
    assert np.linalg.norm(pos[best][:2]) < 0.015


def test_empty_and_tiny_regions_give_no_candidates():
    pts, ok, on_box, eye = _box_scene()
    for region in (np.zeros(len(pts), bool), on_box & (np.cumsum(on_box) <= 5)):
        out = GEN(jnp.asarray(pts, jnp.float32), jnp.asarray(region),
                  jnp.asarray(pts, jnp.float32), jnp.asarray(ok), jnp.asarray(eye, jnp.float32))
        pos, rot, width, score, mask = (np.asarray(x) for x in out)
        assert not mask.any() and np.all(score == 0)
        for x in (pos, rot, width, score):
            assert np.all(np.isfinite(x))


def test_fps_spreads_seeds():
    pts = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (500, 3)), jnp.float32)
    mask = jnp.ones(500, bool)
    idx = np.asarray(grasping.farthest_point_sampling(pts, mask, 8))
    sel = np.asarray(pts)[idx]
    d = np.linalg.norm(sel[:, None] - sel[None], axis=-1) + np.eye(8) * 9
    rand = np.asarray(pts)[:8]
    dr = np.linalg.norm(rand[:, None] - rand[None], axis=-1) + np.eye(8) * 9
    assert len(set(idx.tolist())) == 8 and d.min() > dr.min()
