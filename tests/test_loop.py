"""The closed loop's multi-view baseline (``ClosedLoop.propose_scan``): its fused observation
is as noisy as any other, so an unchanged scene (after an infeasible pick) is seen anew; the
policy's cloud; proposals for large batches in turns (``map_envs``)."""

import jax
import jax.numpy as jnp
import numpy as np

from apeg_mjx.assets.ur5e_robotiq import CameraConfig
from apeg_mjx.methods import scan_views
from apeg_mjx.scene_gen.scene import isolated_scenes


def test_scan_proposal_is_noisy_and_follows_its_key():
    from apeg_mjx.loop import ClosedLoop
    from apeg_mjx.world import build_world

    scenes = isolated_scenes(("block_red",), 1)
    cam = CameraConfig(noise_a=0.0005, noise_b=0.0025)  # the evaluation's camera noise
    loop = ClosedLoop.build(build_world(scenes[0], cam), scenes)
    scan = jnp.asarray(scan_views(np.asarray(loop.view_pos), loop.start_view))

    @jax.jit
    def propose(keys):
        state = loop.env.reset_to(jax.random.PRNGKey(0), 0)
        return jax.vmap(lambda k: loop.propose_scan(state, scan, k))(keys)

    keys = jax.random.split(jax.random.PRNGKey(1), 2)
    prop = jax.device_get(propose(jnp.stack([keys[0], keys[1], keys[0]])))
    assert np.all(prop.view == int(scan[0]))  # the arm goes on from the first scan view
    assert np.all(prop.target == 0) and np.all(prop.cloud_mask.sum(-1) > 0)
    # Same key, same proposal; another key, other depth noise: other cloud points.
    np.testing.assert_array_equal(prop.cloud[0], prop.cloud[2])
    np.testing.assert_array_equal(prop.score[0], prop.score[2])
    moved = np.linalg.norm(prop.centre[0] - prop.centre[1])
    assert 0 < moved < 0.005, moved  # m: noise of about a millimetre, not another object


def test_cloud_radius_adds_the_surroundings_of_the_region_and_nothing_farther():
    """``LoopConfig.cloud_radius``: the policy's cloud gains the observed points (here the
    table's) within the radius of the region's centre; 0 keeps the region's own points."""
    from apeg_mjx.loop import ClosedLoop, LoopConfig
    from apeg_mjx.world import build_world

    scenes = isolated_scenes(("block_red",), 1)
    own = ClosedLoop.build(build_world(scenes[0]), scenes)
    wide = ClosedLoop(own.env, np.asarray(own.scores),
                      LoopConfig(cloud_radius=0.06, grasp_geometry=True, shape_features=True),
                      own.grid, own.grasp)

    @jax.jit
    def clouds():
        state = own.env.reset_to(jax.random.PRNGKey(0), 0)
        key = jax.random.PRNGKey(1)
        a, b = own.propose(state, key), wide.propose(state, key)
        return a, b, wide.policy_obs(jax.tree_util.tree_map(lambda x: x[None], b))

    a, b, obs = jax.device_get(clouds())
    np.testing.assert_allclose(a.centre, b.centre)  # the same region, the same grasps
    np.testing.assert_array_equal(a.pos, b.pos)
    pa, pb = a.cloud[a.cloud_mask], b.cloud[b.cloud_mask]
    reach = [np.linalg.norm(c[:, :2], axis=-1).max() for c in (pa, pb)]
    assert reach[1] > reach[0] + 0.01, reach  # a 4 cm block is narrower than its surroundings
    assert np.all(np.linalg.norm(pb, axis=-1) < 0.06 + 1e-6)
    # The table around the block lies below the block's lowest seen points (its sides stop a few
    # mm above the table: the depth camera sees them at a grazing angle).
    assert pb[:, 2].min() < pa[:, 2].min() - 0.004, (pb[:, 2].min(), pa[:, 2].min())
    # The geometry features (LoopConfig.grasp_geometry), then the shape features
    # (LoopConfig.shape_features, of the region's own points: the same whatever the cloud
    # radius) sit between width and confidence; a valid grasp of the block holds block points
    # between its pads.
    feat = obs["grasp_feat"][0][b.mask]
    assert feat.shape[-1] == wide.cfg.grasp_features == 12
    np.testing.assert_array_equal(a.shape, b.shape)
    np.testing.assert_array_equal(feat[:, 7:11], b.shape[b.mask])
    np.testing.assert_array_equal(feat[:, 0], b.width[b.mask])
    np.testing.assert_array_equal(feat[:, -1], b.score[b.mask])
    assert np.all(feat[:, 4] > 0) and np.all(np.abs(feat[:, 1]) <= 1)


def test_envs_mapped_in_turns_give_vmaps_values_with_a_smaller_peak():
    """``map_envs``: 7 envs in turns of at most 3 (padded to 9, strided over the batch) give
    what ``vmap`` and a loop of numpy give, env for env, with about 3 envs' intermediates."""
    from apeg_mjx.loop import map_envs

    w = np.random.default_rng(0).normal(size=(64, 4096)).astype(np.float32)

    def one(x, k):  # a (64, 4096) intermediate per env, sorted: XLA keeps it whole
        h = jnp.sort(jnp.tanh(x["a"][:, None] * jnp.asarray(w)), axis=1)
        return {"sum": h[:, -8:].sum(1) * x["b"], "draw": jax.random.uniform(k)}

    rng = np.random.default_rng(1)
    x = {"a": rng.normal(size=(7, 64)).astype(np.float32),
         "b": rng.normal(size=(7,)).astype(np.float32)}
    keys = jax.random.split(jax.random.PRNGKey(0), 7)
    turns, whole = jax.jit(map_envs(one, 3)), jax.jit(jax.vmap(one))
    a, b = jax.device_get(turns(x, keys)), jax.device_get(whole(x, keys))
    np.testing.assert_allclose(a["sum"], b["sum"], rtol=1e-6)
    np.testing.assert_array_equal(a["draw"], b["draw"])
    ref = np.sort(np.tanh(x["a"][:, :, None] * w), 2)[:, :, -8:].sum(2) * x["b"][:, None]
    np.testing.assert_allclose(a["sum"], ref, rtol=1e-4, atol=1e-3)
    assert jax.tree.map(np.shape, map_envs(one, 0)(x, keys)) == jax.tree.map(np.shape, b)
    peak = [f.lower(x, keys).compile().memory_analysis().temp_size_in_bytes
            for f in (turns, whole)]
    assert peak[0] < 0.6 * peak[1], peak  # 3 (of 7) envs' 1 MB intermediates at a time
