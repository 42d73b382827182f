"""Which region the grasp module would grasp in each test case, seen from the start view.

For every case file of ``apeg_mjx/data/cases/<level>/`` the start view's depth and segmentation
are rendered with MuJoCo C (``camera.render_depth_c``) and fed to the same functions the closed
loop jits: ``grounding.grasp_regions`` (target, another matching object, the neighbour with the
most points near the target) and ``grasping.best_region``. Printed per case: each region's
object and visible points, the valid candidates of the target region alone (all the loop tried
before the fallbacks existed, then with ties between matching objects broken by index: an empty
one is a "no grasp" at that cycle) and of the chosen region. No physics: whether the grasps
succeed is what ``python -m apeg_mjx.eval`` measures.

    python experiments/grasp_regions.py --levels moderate severe \
        --json experiments/results/grasp_regions_cases.json
"""

from __future__ import annotations

import argparse
import functools
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
from rich.table import Table

from apeg_mjx import raycast, reports
from apeg_mjx.camera import render_depth_c
from apeg_mjx.cases import DEFAULT_CASES, LEVELS, load_cases
from apeg_mjx.grasping import GraspConfig, best_region, generate_grasps
from apeg_mjx.grounding import MetadataGrounder, grasp_regions
from apeg_mjx.io_utils import atomic_write_text
from apeg_mjx.loop import LoopConfig
from apeg_mjx.scene_gen.occlusion import target_occlusion
from apeg_mjx.views import ViewConfig, view_table
from apeg_mjx.world import build_world, initial_qpos

console = reports.console()


@functools.partial(jax.jit, static_argnames=("num_objects", "radius", "grasp"))
def propose(depth, seg, K, cam_pos, cam_mat, scores, num_objects: int, radius: float,
            grasp: GraspConfig):
    """The closed loop's grasp proposal (``ClosedLoop.candidates``' regions and pick) on one
    rendered view, jitted once per world size: (objects, masks, tiers, valid candidates of the
    target region alone, pick, pos, rot, score, mask)."""
    pts, valid = raycast.depth_to_points(depth, K, cam_pos, cam_mat)
    return propose_cloud(pts, valid, seg.reshape(-1), scores, cam_pos, num_objects, radius,
                         grasp)


@functools.partial(jax.jit, static_argnames=("num_objects", "radius", "grasp"))
def propose_cloud(pts, valid, seg_flat, scores, cam_pos, num_objects: int, radius: float,
                  grasp: GraspConfig):
    """``propose`` on world points (P, 3) with their object ids (P,); ``cam_pos`` (3,) or
    (P, 3) per point (``grasping.estimate_normals``)."""
    objects, masks, tiers = grasp_regions(pts, valid, seg_flat, scores, num_objects, radius)
    alone = generate_grasps(pts, masks[0], valid, cam_pos, grasp)[4]
    pick, pos, rot, _, score, mask = best_region(pts, valid, masks, tiers, cam_pos, grasp)
    return objects, masks, tiers, alone, pick, pos, rot, score, mask


def propose_at(world, qpos, scores, radius: float, grasp: GraspConfig):
    """``propose`` on MuJoCo C's render (``camera.render_depth_c``) of ``world`` at ``qpos``."""
    depth, seg, p, R = render_depth_c(world, qpos)
    f32 = functools.partial(jnp.asarray, dtype=jnp.float32)
    return propose(f32(depth), jnp.asarray(seg), f32(world.camera.intrinsics), f32(p), f32(R),
                   f32(scores), world.num_objects, radius, grasp)


def case_row(scene, radius: float, grasp: GraspConfig) -> dict:
    world = build_world(scene)
    views = view_table(ViewConfig(), world.camera)
    start = views.joints[int(np.argmax(views.positions[:, 2]))]  # the loop's start view
    scores = MetadataGrounder().scores(scene.keyword, scene.object_names)
    objects, masks, tiers, alone, pick, _, _, score, mask = propose_at(
        world, initial_qpos(world, start), scores, radius, grasp)
    names = [scene.object_names[int(o)] if o >= 0 else "-" for o in np.asarray(objects)]
    return {"keyword": scene.keyword, "targets": [scene.object_names[t] for t in scene.target_ids],
            "initial_occlusion": target_occlusion(scene),
            "regions": [{"object": n, "points": int(m.sum()), "tier": int(t)}
                        for n, m, t in zip(names, np.asarray(masks), np.asarray(tiers))],
            "target_only_valid": int(np.sum(alone)), "pick": int(pick),
            "picked_valid": int(np.sum(mask)),
            "picked_best_confidence": float(np.max(np.where(mask, score, 0.0)))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--levels", nargs="+", default=list(LEVELS), choices=tuple(LEVELS))
    p.add_argument("--cases", default=str(DEFAULT_CASES), help="folder of <level>/case_*.txt")
    p.add_argument("--json", default=None, help="write the rows here (atomic)")
    args = p.parse_args(argv)
    radius, grasp = LoopConfig().declutter_radius, GraspConfig()
    console.print(f"jax {jax.__version__} {jax.devices()}, declutter radius {radius} m")
    out = {}
    for level in args.levels:
        rows = [case_row(sc, radius, grasp) for sc in load_cases(pathlib.Path(args.cases) / level)]
        out[level] = rows
        t = Table(title=f"{level}: grasp regions at the start view (MuJoCo C render)")
        for c in ("case", "keyword", "occl.", "target (pts)", "2nd match (pts)",
                  "neighbour (pts)", "target-only valid", "picked", "valid", "best conf."):
            t.add_column(c, justify="right")
        for k, r in enumerate(rows):
            reg = [f"{g['object']} ({g['points']})" for g in r["regions"]]
            t.add_row(str(k), r["keyword"], f"{r['initial_occlusion']:.2f}", *reg,
                      str(r["target_only_valid"]), str(r["pick"]), str(r["picked_valid"]),
                      f"{r['picked_best_confidence']:.2f}")
        console.print(t)
        empty_before = sum(r["target_only_valid"] == 0 for r in rows)
        empty_after = sum(r["picked_valid"] == 0 for r in rows)
        console.print(f"{level}: no candidate at the start view in {empty_before}/{len(rows)} "
                      f"cases from the target region alone, {empty_after}/{len(rows)} with the "
                      f"fallbacks; the pick is another matching object in "
                      f"{sum(r['pick'] == 1 for r in rows)} and a neighbour in "
                      f"{sum(r['pick'] == 2 for r in rows)}")
    if args.json:
        atomic_write_text(args.json, json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
