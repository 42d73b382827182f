"""Grasp candidates: stroke, collisions against the observed cloud, empty regions."""

import jax
import jax.numpy as jnp
import numpy as np
from test_raycast import _observe

from apeg_mjx import grasping
from apeg_mjx.assets.ur5e_robotiq import FINGER_STROKE

GEN = jax.jit(lambda p, rm, v, c: grasping.generate_grasps(p, rm, v, c))


def _box_scene(half=(0.02, 0.03, 0.025)):
    eye = np.array([0.0, 0.05, 0.5])
    pts, ok, _ = _observe([((0.0, 0.0, half[2]), half)], eye, (0, 0, 0), res=64)
    on_box = ok & (pts[:, 2] > 0.003)
    return pts, ok, on_box, eye


def _independent_collision(pos, R, width, scene, margin=0.003):
    """numpy: does any scene point fall inside the open gripper's collision boxes?"""
    from apeg_mjx.assets.ur5e_robotiq import open_gripper_boxes

    local = (scene - pos) @ R
    for centres, halves in open_gripper_boxes().values():
        for c, h in zip(centres, halves):
            if np.any(np.all(np.abs(local - c) <= h + margin, axis=1)):
                return True
    return False


def test_open_gripper_boxes_hold_the_gripper_geometry():
    """Every corner of every collision geom of the open gripper (MuJoCo C, the pinch frame)
    lies in its box; the pads' inner faces are the 85 mm stroke apart."""
    import mujoco

    from apeg_mjx.assets import ur5e_robotiq as robot

    boxes = robot.open_gripper_boxes()
    m = robot.arm_model()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    site = m.site(robot.PINCH_SITE).id
    R, p = d.site_xmat[site].reshape(3, 3), d.site_xpos[site]
    first = m.body(robot.GRIPPER + "base_mount").id
    signs = np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T
    geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] >= first and m.geom_contype[g]]
    assert len(geoms) == 14
    for g in geoms:
        corners = d.geom_xpos[g] + (signs * m.geom_size[g]) @ d.geom_xmat[g].reshape(3, 3).T
        local = (corners - p) @ R
        assert any(np.all(np.abs(local - c) <= h + 1e-9)
                   for cs, hs in boxes.values() for c, h in zip(cs, hs)), m.geom(g).name
    half_gap = grasping.pad_slab()[1]
    assert abs(2 * half_gap - FINGER_STROKE) < 0.001


def test_box_candidates_respect_stroke_and_observed_cloud():
    pts, ok, on_box, eye = _box_scene()
    pos, rot, width, score, mask = (np.asarray(x) for x in GEN(
        jnp.asarray(pts, jnp.float32), jnp.asarray(on_box), jnp.asarray(ok),
        jnp.asarray(eye, jnp.float32)))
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
        out = GEN(jnp.asarray(pts, jnp.float32), jnp.asarray(region), jnp.asarray(ok),
                  jnp.asarray(eye, jnp.float32))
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


def _seg_of(pts, ok, boxes):
    """Object index per point: the box (centre, half) it lies on, -1 for the table or a miss."""
    seg = -np.ones(len(pts), np.int32)
    for i, (c, h) in enumerate(boxes):
        inside = np.all(np.abs(pts - np.asarray(c)) <= np.asarray(h) + 1e-4, axis=1)
        seg[ok & inside & (pts[:, 2] > 0.003)] = i
    return seg


def test_a_boxed_in_target_falls_back_to_clearing_a_neighbour():
    """A target walled in on all four sides has no collision-free grasp; the grasp module then
    grasps the neighbour with the most points near it (tier 1), never a far object."""
    from apeg_mjx.grounding import grasp_regions

    target = ((0.0, 0.0, 0.02), (0.02, 0.02, 0.02))
    walls = [((0.04, 0.0, 0.03), (0.012, 0.03, 0.03)), ((-0.04, 0.0, 0.03), (0.012, 0.03, 0.03)),
             ((0.0, 0.074, 0.025), (0.028, 0.012, 0.025)),
             ((0.0, -0.074, 0.025), (0.028, 0.012, 0.025))]
    far = ((0.2, 0.2, 0.02), (0.02, 0.02, 0.02))
    boxes = [target] + walls + [far]
    eye = np.array([0.0, 0.0, 0.5])
    pts, ok, _ = _observe(boxes, eye, (0, 0, 0), res=96)
    seg = _seg_of(pts, ok, boxes)
    scores = np.array([1.0, 0.1, 0.1, 0.1, 0.1, 0.1], np.float32)
    P, V = jnp.asarray(pts, jnp.float32), jnp.asarray(ok)
    objects, masks, tiers = jax.jit(lambda p, v, s, sc: grasp_regions(p, v, s, sc, 6, 0.08))(
        P, V, jnp.asarray(seg), jnp.asarray(scores))
    objects = np.asarray(objects)
    assert objects[0] == 0 and objects[1] == -1  # one target; nothing else matches
    assert objects[2] in (1, 2)  # the most visible wall, not the far box
    assert not np.asarray(masks)[1].any()
    alone = GEN(P, masks[0], V, jnp.asarray(eye, jnp.float32))[4]
    assert not np.asarray(alone).any()  # walled in: the target has no grasp of its own
    pick, pos, rot, width, score, mask = jax.jit(grasping.best_region)(
        P, V, masks, tiers, jnp.asarray(eye, jnp.float32))
    assert int(pick) == 2 and np.asarray(mask).any()
    wall = boxes[int(objects[2])]
    best = int(np.argmax(np.where(np.asarray(mask), np.asarray(score), -1)))
    assert np.all(np.abs(np.asarray(pos)[best][:2] - np.asarray(wall[0][:2]))
                  <= np.asarray(wall[1][:2]) + 0.01)  # the grasp is on that wall


def test_equally_relevant_targets_rank_by_visibility_then_grasp_confidence():
    """Two objects match the keyword: the target region is the more visible one, but the grasp
    goes to the one with the more confident candidate (both tier 0)."""
    from apeg_mjx.grounding import grasp_regions

    small = ((-0.08, 0.0, 0.015), (0.015, 0.015, 0.015))  # a cube the gripper closes on
    big = ((0.08, 0.0, 0.03), (0.06, 0.06, 0.03))  # wider than the stroke: edge grasps only
    boxes = [small, big]
    eye = np.array([0.0, 0.0, 0.5])
    pts, ok, _ = _observe(boxes, eye, (0, 0, 0), res=96)
    seg = _seg_of(pts, ok, boxes)
    assert (seg == 1).sum() > (seg == 0).sum()
    P, V = jnp.asarray(pts, jnp.float32), jnp.asarray(ok)
    objects, masks, tiers = grasp_regions(P, V, jnp.asarray(seg), jnp.ones(2, jnp.float32), 2,
                                          0.08)
    assert list(np.asarray(objects)[:2]) == [1, 0]  # the bigger, more visible one first
    pick, *_ = grasping.best_region(P, V, masks, tiers, jnp.asarray(eye, jnp.float32))
    gens = [GEN(P, masks[i], V, jnp.asarray(eye, jnp.float32)) for i in range(2)]
    best = [float(np.max(np.where(np.asarray(g[4]), np.asarray(g[3]), -1))) for g in gens]
    assert best[1] > best[0] + 0.1  # the cube's grasps beat the wide box's edge grasps
    assert int(pick) == 1


def test_no_candidate_closes_on_a_neighbours_points():
    """A thin wall 2 cm beside a box (inside the open stroke, clear of the fingers themselves):
    no proposed grasp may have the wall's observed points in the region the pads sweep, and
    a grasp closing across the wall is left out for that reason alone."""
    target = ((0.0, 0.0, 0.025), (0.015, 0.015, 0.025))
    wall = ((0.0, 0.036, 0.025), (0.03, 0.004, 0.025))
    eye = np.array([0.0, 0.0, 0.5])
    pts, ok, _ = _observe([target, wall], eye, (0, 0, 0), res=96)
    seg = _seg_of(pts, ok, [target, wall])
    pos, rot, width, score, mask = (np.asarray(x) for x in GEN(
        jnp.asarray(pts, jnp.float32), jnp.asarray(seg == 0), jnp.asarray(ok),
        jnp.asarray(eye, jnp.float32)))
    wall_pts = pts[ok & (seg == 1)]

    pad_x, pad_y, z0, z1 = grasping.pad_slab()

    def sweeps_wall(k):  # numpy: wall points between the open pads, over the pads' length
        local = (wall_pts - pos[k]) @ rot[k]
        return np.any((np.abs(local[:, 0]) <= pad_x) & (np.abs(local[:, 1]) <= pad_y)
                      & (local[:, 2] >= z0) & (local[:, 2] <= z1))

    assert mask.sum() >= 2  # grasps closing along the wall remain
    assert not any(sweeps_wall(k) for k in np.nonzero(mask)[0])
    # Top-down grasps closing across the wall (along y) would be free of finger and palm
    # collisions; they are invalid because the pads would close on the wall.
    across = [k for k in range(len(mask)) if rot[k][2, 2] < -0.99 and abs(rot[k][1, 1]) > 0.95
              and not _independent_collision(pos[k], rot[k], width[k], pts[ok])]
    assert across and all(sweeps_wall(k) and not mask[k] for k in across)
