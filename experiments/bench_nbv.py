"""Time per env-step of the active-perception module against batch size.

One env-step = depth -> world points -> heatmap -> surface / occlusion / semantic volumes
(eqs. 1-5, 7) -> joint gain of every candidate view (eq. 8) -> v* (eq. 9), jitted and vmapped
over a batch of observations. The observation is a real one: MuJoCo C's ``mj_multiRay`` depth
and segmentation of a settled 20-object scene from the wrist camera above the table, relevance
from the metadata grounder. Beside it: the paper's 0.071 s per step, and the plain numpy / loop
reference (tests/raycast_reference.py) on the same observation at batch 1.

    python experiments/bench_nbv.py                         # CPU: batches 1 4 16
    python experiments/bench_nbv.py --batch 1 16 64 256 1024   # a GPU
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from rich.table import Table

from apeg_mjx import raycast, reports
from apeg_mjx.assets import ur5e_robotiq as robot
from apeg_mjx.camera import render_depth_c
from apeg_mjx.grounding import MetadataGrounder
from apeg_mjx.ik import MinkIK, look_at
from apeg_mjx.io_utils import atomic_write_text
from apeg_mjx.perception import perception_step
from apeg_mjx.scene_gen.scene import SceneConfig, generate_scene
from apeg_mjx.views import ViewConfig, view_table
from apeg_mjx.world import build_world, initial_qpos

PAPER_SECONDS = 0.071
console = reports.console(150)


def observation(camera):
    """(depth (H, W), seg (H, W), K, cam_pos, cam_mat, scores, keyword) of a 20-object scene."""
    scene = generate_scene(SceneConfig(objects=20, seed=0))
    world = build_world(scene, camera)
    view = MinkIK(camera).solve(robot.CAMERA_SITE, [0, 0, 0.5], look_at([0, 0, 0.5], [0, 0, 0]),
                                robot.HOME_Q)
    depth, seg, p, R = render_depth_c(world, initial_qpos(world, view.q))
    scores = MetadataGrounder().scores(scene.keyword, scene.object_names)
    return depth, seg, camera.intrinsics, p, R, scores, scene.keyword


def reference_time(obs, views, rays, grid) -> float:
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))
    import raycast_reference as ref

    depth, seg, K, p, R, scores, _ = obs
    pts, valid = (np.asarray(x) for x in raycast.depth_to_points(
        jnp.asarray(depth), jnp.asarray(K), jnp.asarray(p), jnp.asarray(R)))
    h = np.where(seg.reshape(-1) >= 0, scores[np.maximum(seg.reshape(-1), 0)], 0.0)
    t0 = time.perf_counter()
    surface, occ, sem = ref.volumes(pts, valid, h, p, grid.origin, grid.shape, grid.voxel)
    for vp, vR in zip(views.positions, views.rotations):
        ref.gain(occ * sem, surface, vp, vR, rays, grid.origin, grid.shape, grid.voxel)
    return time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 4, 16])
    ap.add_argument("--gain-res", type=int, default=16, help="rays per candidate: res x res")
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--skip-reference", action="store_true")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_compilation_cache", False)
    camera, grid = robot.CameraConfig(), raycast.GridConfig()
    views = view_table(ViewConfig(), camera)
    rays = raycast.view_rays(args.gain_res, camera.fovy_deg)
    obs = observation(camera)
    console.print(f"jax {jax.__version__} {jax.devices()}; grid {grid.shape} = "
                  f"{int(np.prod(grid.shape))} voxels of {grid.voxel} m; image "
                  f"{camera.resolution}^2 rays; {len(views)} candidate views x "
                  f"{args.gain_res}^2 rays; keyword {obs[6]!r}")
    step = jax.jit(jax.vmap(lambda rng, d, s: perception_step(
        rng, d, s, jnp.asarray(obs[2]), jnp.asarray(obs[3], jnp.float32),
        jnp.asarray(obs[4], jnp.float32), jnp.asarray(obs[5]),
        jnp.asarray(views.positions, jnp.float32), jnp.asarray(views.rotations, jnp.float32),
        jnp.asarray(rays), grid)[:2]))
    rows = []
    for B in args.batch:
        keys = jax.random.split(jax.random.PRNGKey(0), B)
        depth = jnp.broadcast_to(jnp.asarray(obs[0]), (B,) + obs[0].shape)
        seg = jnp.broadcast_to(jnp.asarray(obs[1]), (B,) + obs[1].shape)
        t0 = time.perf_counter()
        best, gains = jax.block_until_ready(step(keys, depth, seg))
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        for _ in range(args.reps):
            out = step(keys, depth, seg)
        jax.block_until_ready(out)
        per_call = (time.perf_counter() - t0) / args.reps
        rows.append({"batch": B, "compile_s": compile_s, "call_s": per_call,
                     "per_env_step_s": per_call / B, "best_view": int(best[0]),
                     "max_gain": float(gains[0].max())})
        console.log(rows[-1])
    ref_s = None if args.skip_reference else reference_time(obs, views, rays, grid)
    t = Table(title="Active perception per env-step (volumes + gains over all candidates)")
    for c in ("batch", "compile s", "call s", "per env-step s", "vs paper 0.071 s",
              "vs numpy reference"):
        t.add_column(c, justify="right")
    for r in rows:
        t.add_row(str(r["batch"]), f"{r['compile_s']:.1f}", f"{r['call_s']:.4f}",
                  f"{r['per_env_step_s']:.2e}",
                  f"{PAPER_SECONDS / r['per_env_step_s']:.0f}x faster",
                  "-" if ref_s is None else f"{ref_s / r['per_env_step_s']:.0f}x faster")
    console.print(t)
    if ref_s is not None:
        console.print(f"numpy / loop reference, batch 1: {ref_s:.2f} s per env-step")
    if args.json:
        atomic_write_text(args.json, json.dumps({"args": vars(args), "device": str(jax.devices()),
                                                 "grid": grid.shape, "views": len(views),
                                                 "reference_s": ref_s, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
