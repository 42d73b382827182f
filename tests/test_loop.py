"""The closed loop's multi-view baseline (``ClosedLoop.propose_scan``): its fused observation
is as noisy as any other, so an unchanged scene (after an infeasible pick) is seen anew."""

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
