"""Why grasps proposed from some views are infeasible: IK and the transit, per view elevation.

For each test case and each view of the view table, the view's depth and segmentation are
rendered with MuJoCo C (``camera.render_depth_c``) and the grasp module proposes as in the
closed loop (``grounding.grasp_regions``, ``grasping.best_region``); its most confident
candidate is then checked the way ``GraspEnv.step`` would execute it, without physics:

- ``unreachable``: the env's JAX IK (``ik.make_jax_ik``), seeded from the view's joints, misses
  the pre-grasp, grasp or lift pose;
- ``transit hit``: the straight joint path from the view to the pre-grasp puts an arm link into
  the scene or any robot geom into the table (``physics.robot_geom_masks``, deeper than
  ``EnvConfig.collision_depth``, at ``EnvConfig.collision_checks`` waypoints; MuJoCo C
  collision);
- ``approach hit``: the same test on the straight path from pre-grasp to grasp (the env
  simulates that part; objects do not move here);

and beside it the same candidate with the IK seeded from the start view (the highest) and the
transit through the start view (view -> start -> pre-grasp): the route the env takes since
``EnvConfig.via_start`` (default True), the direct one before. Rows are grouped by view
elevation.

    python experiments/infeasible_by_view.py --level moderate --cases 10 \
        --json experiments/results/infeasible_by_view_moderate.json

``--scan`` checks instead the scan6 baseline's first proposal in each case (the six scan views'
clouds fused), with its normals facing the scan cameras' mean position, as the loop proposes,
or the camera that saw each point, beside the start view's own proposal:

    python experiments/infeasible_by_view.py --scan --level moderate --cases 10 \
        --json experiments/results/infeasible_scan_moderate.json
"""

from __future__ import annotations

import argparse
import json
import pathlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from grasp_regions import propose_at, propose_cloud  # experiments/: the same jitted proposal
from rich.table import Table

from apeg_mjx import raycast, reports
from apeg_mjx.assets import ur5e_robotiq as robot
from apeg_mjx.camera import render_depth_c
from apeg_mjx.cases import DEFAULT_CASES, LEVELS, load_cases
from apeg_mjx.env import EnvConfig
from apeg_mjx.grasping import GraspConfig
from apeg_mjx.grounding import MetadataGrounder
from apeg_mjx.ik import make_jax_ik
from apeg_mjx.io_utils import atomic_write_text
from apeg_mjx.loop import LoopConfig
from apeg_mjx.methods import scan_views
from apeg_mjx.physics import robot_geom_masks
from apeg_mjx.views import ViewConfig, view_table
from apeg_mjx.world import build_world, initial_qpos

console = reports.console()


class PathCheck:
    """GraspEnv's collision rule for a kinematic arm move, on MuJoCo C (one world)."""

    def __init__(self, world, qpos, cfg: EnvConfig):
        self.world, self.cfg = world, cfg
        self.robot, self.arm, self.table = robot_geom_masks(world.model)
        self.data = mujoco.MjData(world.model)
        self.qpos = qpos.copy()

    def hits(self, q_from, q_to) -> bool:
        m, d = self.world.model, self.data
        for a in np.linspace(0.0, 1.0, self.cfg.collision_checks + 1)[1:]:
            d.qpos[:] = self.qpos
            d.qpos[self.world.arm_qadr] = q_from + a * (q_to - q_from)
            mujoco.mj_forward(m, d)
            c = d.contact[:d.ncon]
            g1, g2 = c.geom[:, 0], c.geom[:, 1]
            deep = c.dist < -self.cfg.collision_depth
            bad = (self.robot[g1] ^ self.robot[g2]) & (self.arm[g1] | self.arm[g2]
                                                       | self.table[g1] | self.table[g2])
            if np.any(deep & bad):
                return True
        return False


def check_candidate(check: PathCheck, ik, cfg: EnvConfig, pos, rot, q_view, q_start) -> dict:
    """One grasp (world pos (3,) m, rot (3, 3)) from the arm at ``q_view``, checked with the IK
    seeded from the view and from the start view, as ``GraspEnv.step`` would execute it."""
    g_pos, g_rot = np.asarray(pos, np.float64), np.asarray(rot, np.float64)
    pre = g_pos - cfg.approach_distance * g_rot[:, 2]
    lift = g_pos + np.array([0.0, 0.0, cfg.lift_height])
    targets = jnp.asarray(np.stack([pre, g_pos, lift]), jnp.float32)
    row = {}
    for name, seed in (("view", q_view), ("start", q_start)):
        qs, oks = ik(jnp.asarray(seed, jnp.float32), targets, jnp.asarray(g_rot, jnp.float32))
        qs = np.asarray(qs, np.float64)
        row[f"reachable_{name}_seed"] = bool(np.all(np.asarray(oks)))
        row[f"approach_hit_{name}_seed"] = check.hits(qs[0], qs[1])
        if name == "view":
            row["transit_hit"] = check.hits(q_view, qs[0])
        else:
            row["transit_hit_via_start"] = (check.hits(q_view, q_start)
                                            or check.hits(q_start, qs[0]))
    row["tilt_deg"] = float(np.degrees(np.arccos(np.clip(-g_rot[2, 2], -1.0, 1.0))))
    return row


def case_rows(scene, ik, cfg: EnvConfig, radius: float, views) -> list[dict]:
    world = build_world(scene)
    qpos = initial_qpos(world)
    check = PathCheck(world, qpos, cfg)
    scores = MetadataGrounder().scores(scene.keyword, scene.object_names)
    start = int(np.argmax(views.positions[:, 2]))
    q_start = views.joints[start]
    rows = []
    for v in range(len(views)):
        q_view = views.joints[v]
        q = qpos.copy()
        q[world.arm_qadr] = q_view
        *_, pos, rot, score, mask = propose_at(world, q, scores, radius, GraspConfig())
        rel = views.positions[v] - np.asarray(ViewConfig().centre)
        row = {"view": v, "elevation_deg": float(np.degrees(np.arcsin(rel[2] / np.linalg.norm(
            rel)))), "candidate": bool(np.any(mask))}
        if row["candidate"]:
            k = int(np.argmax(np.where(mask, score, -1.0)))
            row.update(check_candidate(check, ik, cfg, pos[k], rot[k], q_view, q_start))
        rows.append(row)
    return rows


SCAN_NORMALS = ("start view alone", "scan, mean camera", "scan, per-point camera")


def scan_rows(scene, ik, cfg: EnvConfig, radius: float, views) -> list[dict]:
    """The scan6 baseline's first proposal (``ClosedLoop.propose_scan``: the clouds of the
    ``methods.scan_views`` fused), its normals turned toward the scan cameras' mean position (as
    the loop does) or toward the camera that saw each point, beside the start view's own
    proposal; each most confident candidate checked as ``GraspEnv.step`` executes it."""
    world = build_world(scene)
    qpos = initial_qpos(world)
    check = PathCheck(world, qpos, cfg)
    scores = jnp.asarray(MetadataGrounder().scores(scene.keyword, scene.object_names),
                         jnp.float32)
    start = int(np.argmax(views.positions[:, 2]))
    q_start = views.joints[start]
    scan = scan_views(views.positions, start)
    K = jnp.asarray(world.camera.intrinsics, jnp.float32)
    pts, valid, seg, cams, positions = [], [], [], [], []
    for v in scan:
        q = qpos.copy()
        q[world.arm_qadr] = views.joints[v]
        depth, sg, cp, cm = render_depth_c(world, q)
        pv, ok = raycast.depth_to_points(jnp.asarray(depth, jnp.float32), K,
                                         jnp.asarray(cp, jnp.float32), jnp.asarray(cm, jnp.float32))
        pts.append(pv), valid.append(ok), seg.append(jnp.asarray(sg).reshape(-1))
        cams.append(jnp.broadcast_to(jnp.asarray(cp, jnp.float32), pv.shape))
        positions.append(cp)
    pts, valid, seg, cams = (jnp.concatenate(x) for x in (pts, valid, seg, cams))
    mean_cam = jnp.asarray(np.mean(positions, 0), jnp.float32)  # what propose_scan uses
    q0 = qpos.copy()
    q0[world.arm_qadr] = q_start
    proposals = {SCAN_NORMALS[0]: propose_at(world, q0, scores, radius, GraspConfig())}
    for name, cam in ((SCAN_NORMALS[1], mean_cam), (SCAN_NORMALS[2], cams)):
        proposals[name] = propose_cloud(pts, valid, seg, scores, cam, world.num_objects, radius,
                                        GraspConfig())
    rows = []
    for name, (*_, pos, rot, score, mask) in proposals.items():
        row = {"normals": name, "candidate": bool(np.any(mask)), "valid": int(np.sum(mask))}
        if row["candidate"]:
            k = int(np.argmax(np.where(mask, score, -1.0)))
            row.update(check_candidate(check, ik, cfg, pos[k], rot[k], q_start, q_start))
        rows.append(row)
    return rows


def _share(rows, pred) -> str:
    n = len(rows)
    return f"{sum(bool(pred(r)) for r in rows) / n:.2f}" if n else "-"


def scan_main(args, scenes, ik, cfg: EnvConfig, views) -> int:
    rows = []
    for k, sc in enumerate(scenes):
        for r in scan_rows(sc, ik, cfg, LoopConfig().declutter_radius, views):
            rows.append({"case": k, **r})
        console.print(f"case {k}: start view and scan proposals checked")
    t = Table(title=f"{args.level}, {len(scenes)} cases: the most confident candidate at the first "
              "cycle, from the start view, the start route (no physics)")
    for c in ("proposal", "cases", "with a candidate", "valid (mean)", "tilt deg (mean)",
              "unreachable", "transit hit", "approach hit", "infeasible"):
        t.add_column(c, justify="right")
    summary = []
    for name in SCAN_NORMALS:
        sel = [r for r in rows if r["normals"] == name]
        cand = [r for r in sel if r["candidate"]]
        # GraspEnv's rule on its route (start -> pre-grasp -> grasp), IK from the start joints.
        bad = _share(cand, lambda r: (not r["reachable_start_seed"]) or r["transit_hit_via_start"]
                     or r["approach_hit_start_seed"])
        summary.append({"proposal": name, "cases": len(sel), "with_candidate": len(cand),
                        "infeasible": bad})
        t.add_row(name, str(len(sel)), str(len(cand)),
                  f"{np.mean([r['valid'] for r in sel]):.1f}",
                  f"{np.mean([r['tilt_deg'] for r in cand]):.1f}" if cand else "-",
                  _share(cand, lambda r: not r["reachable_start_seed"]),
                  _share(cand, lambda r: r["transit_hit_via_start"]),
                  _share(cand, lambda r: r["approach_hit_start_seed"]), bad)
    console.print(t)
    if args.json:
        atomic_write_text(args.json, json.dumps({"rows": rows, "summary": summary}, indent=1)
                          + "\n")
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--level", default="moderate", choices=tuple(LEVELS))
    p.add_argument("--cases", type=int, default=10, help="the first N case files of the level")
    p.add_argument("--case-dir", default=str(DEFAULT_CASES))
    p.add_argument("--json", default=None, help="write the rows here (atomic)")
    p.add_argument("--scan", action="store_true",
                   help="the scan6 baseline's fused proposal per case instead of every view's")
    args = p.parse_args(argv)
    cfg = EnvConfig()
    views = view_table(ViewConfig(), robot.CameraConfig())
    solve = make_jax_ik(robot.CameraConfig(), robot.PINCH_SITE)
    ik = jax.jit(jax.vmap(lambda q0, x, r: solve(q0, x, r)[:2], in_axes=(None, 0, None)))
    scenes = load_cases(pathlib.Path(args.case_dir) / args.level)[:args.cases]
    if args.scan:
        return scan_main(args, scenes, ik, cfg, views)
    rows = []
    for k, sc in enumerate(scenes):
        for r in case_rows(sc, ik, cfg, LoopConfig().declutter_radius, views):
            rows.append({"case": k, **r})
        console.print(f"case {k}: {len(views)} views checked")
    bins = [(30, 45), (45, 60), (60, 75), (75, 91)]
    t = Table(title=f"{args.level}, {len(scenes)} cases x {len(views)} views: the most confident "
              "candidate of each view, checked as GraspEnv.step would execute it (no physics)")
    for c in ("elevation deg", "views", "with a candidate", "tilt deg (mean)", "unreachable",
              "transit hit", "approach hit", "infeasible", "unreachable (start seed)",
              "transit hit via start", "infeasible via start"):
        t.add_column(c, justify="right")

    def infeasible(r, seed="view"):
        transit = r["transit_hit"] if seed == "view" else r["transit_hit_via_start"]
        return (not r[f"reachable_{seed}_seed"]) or transit or r[f"approach_hit_{seed}_seed"]

    summary = []
    for lo, hi in bins + [(0, 91)]:
        sel = [r for r in rows if lo <= r["elevation_deg"] < hi]
        cand = [r for r in sel if r["candidate"]]
        line = {"elevation": [lo, hi], "views": len(sel), "with_candidate": len(cand),
                "infeasible": _share(cand, infeasible),
                "infeasible_via_start": _share(cand, lambda r: infeasible(r, "start"))}
        summary.append(line)
        t.add_row("all" if (lo, hi) == (0, 91) else f"{lo}-{min(hi, 90)}", str(len(sel)),
                  str(len(cand)),
                  f"{np.mean([r['tilt_deg'] for r in cand]):.1f}" if cand else "-",
                  _share(cand, lambda r: not r["reachable_view_seed"]),
                  _share(cand, lambda r: r["transit_hit"]),
                  _share(cand, lambda r: r["approach_hit_view_seed"]), line["infeasible"],
                  _share(cand, lambda r: not r["reachable_start_seed"]),
                  _share(cand, lambda r: r["transit_hit_via_start"]),
                  line["infeasible_via_start"])
    console.print(t)
    if args.json:
        atomic_write_text(args.json, json.dumps({"rows": rows, "summary": summary}, indent=1)
                          + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
