"""MJX constraint-solver budget: grasp outcomes and grasp time against solver iterations.

Under ``vmap`` MJX's Newton solver runs until the slowest env of the batch converges (up to
``opt.iterations``), and every solver iteration runs all ``opt.ls_iterations`` line-search steps
(a scan whose skipped steps still compute under vmap). MuJoCo's defaults (100, 50) are sized
for one accurate C simulation, not for a batch. This runs the same grasps under several budgets:

- isolated: the top-scored candidate on 10 settled poses each of a 4 cm box and a soda can (the
  scenario of ``tests/test_grasp_physics.py``): how many are lifted;
- clutter: the top-scored candidate in moderate scenes (20 objects): outcomes, and how many
  agree with the default budget's outcomes;
with seconds per batched grasp (compiled; median of ``--reps`` calls).

    python experiments/bench_solver.py                       # CPU
    python experiments/bench_solver.py --clutter-envs 64     # a GPU
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
from rich.console import Console
from rich.table import Table

from apeg_mjx.env import FAILURE, INFEASIBLE, SUCCESS
from apeg_mjx.io_utils import write_benchmark_json
from apeg_mjx.scene_gen.scene import Scene, SceneConfig, generate_scene, isolated_scenes

console = Console(width=int(os.environ.get("COLUMNS", 160)))
ISOLATED = ("block_red", "can_soda")


def clutter_scenes(count: int, objects: int) -> list[Scene]:
    first = generate_scene(SceneConfig(seed=0, objects=objects))
    scenes = [first]
    for s in range(1, count):
        scenes.append(generate_scene(SceneConfig(seed=s, objects=objects),
                                     object_names=first.object_names))
    return scenes


def top_candidate_grasps(scenes, iterations: int, ls_iterations: int, reps: int):
    """Outcome and grasped object of every scene's top candidate, and seconds per batch."""
    from apeg_mjx.loop import ClosedLoop
    from apeg_mjx.world import build_world

    world = build_world(scenes[0], max_geom_pairs=64, solver_iterations=iterations,
                        ls_iterations=ls_iterations)
    loop = ClosedLoop.build(world, scenes)
    n = len(scenes)
    keys = jax.random.split(jax.random.PRNGKey(0), n)

    @jax.jit
    def plan(keys):
        state = jax.vmap(loop.env._reset_to)(keys, jnp.arange(n))
        prop = jax.vmap(loop.propose)(state, keys)
        best = jnp.argmax(jnp.where(prop.mask, prop.score, -1.0), -1)
        return state, jax.vmap(loop.action)(prop, best)

    grasp = jax.jit(jax.vmap(loop.env.step))
    state, action = jax.block_until_ready(plan(keys))
    t0 = time.perf_counter()
    out = jax.block_until_ready(grasp(state, action))
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(grasp(state, action))
        times.append(time.perf_counter() - t0)
    info = jax.device_get(out.info)
    return info["outcome"], info["grasped"], float(np.median(times)), compile_s


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--budgets", nargs="+", default=["100,50", "20,10", "10,6"],
                   help="solver budgets as ITERATIONS,LS_ITERATIONS; the first is the reference")
    p.add_argument("--seeds", type=int, default=10, help="isolated poses per object")
    p.add_argument("--clutter-envs", type=int, default=8)
    p.add_argument("--objects", type=int, default=20)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    budgets = []
    for b in args.budgets:
        try:
            it, ls = (int(v) for v in b.split(","))
        except ValueError:
            p.error(f"--budgets: {b!r} is not ITERATIONS,LS_ITERATIONS (two integers)")
        if it < 1 or ls < 1:
            p.error(f"--budgets: {b!r}: both counts must be >= 1")
        budgets.append((it, ls))

    iso = isolated_scenes(ISOLATED, args.seeds)
    clutter = clutter_scenes(args.clutter_envs, args.objects) if args.clutter_envs else []
    rows, reference = [], None
    for it, ls in budgets:
        outcome, grasped, sec, comp = top_candidate_grasps(iso, it, ls, args.reps)
        lifted = [int(np.sum((outcome[i * args.seeds:(i + 1) * args.seeds] == SUCCESS)
                             & (grasped[i * args.seeds:(i + 1) * args.seeds] == i)))
                  for i in range(len(ISOLATED))]
        console.print(f"budget ({it}, {ls}) isolated: box {lifted[0]}/{args.seeds}, can "
                      f"{lifted[1]}/{args.seeds} lifted, {sec:.2f} s per batch of {len(iso)}")
        if clutter:
            c_out, c_obj, c_sec, c_comp = top_candidate_grasps(clutter, it, ls, args.reps)
        else:  # --clutter-envs 0: isolated objects only
            c_out = c_obj = np.zeros(0, int)
            c_sec = c_comp = float("nan")
        key = np.stack([c_out, c_obj], -1)
        if reference is None:
            reference = key
        rows.append({
            "iterations": it, "ls_iterations": ls,
            "box_lifted": lifted[0], "can_lifted": lifted[1], "isolated_envs": len(iso),
            "isolated_grasp_s": sec, "isolated_compile_s": comp,
            "clutter_success": int(np.sum(c_out == SUCCESS)),
            "clutter_failure": int(np.sum(c_out == FAILURE)),
            "clutter_infeasible": int(np.sum(c_out == INFEASIBLE)),
            "clutter_agree_with_reference": int(np.sum(np.all(key == reference, -1))),
            "clutter_envs": len(clutter), "clutter_grasp_s": c_sec, "clutter_compile_s": c_comp,
        })
        console.print(rows[-1])

    t = Table(title=f"MJX solver budget, {jax.devices()[0].device_kind}, "
                    f"{args.objects}-object clutter x {args.clutter_envs}")
    for col in ("iterations, ls", "box lifted", "can lifted", "isolated s/grasp batch",
                "clutter S/F/I", "agree w/ ref", "clutter s/grasp batch", "speed-up vs ref"):
        t.add_column(col, justify="right")
    for r in rows:
        t.add_row(f"{r['iterations']}, {r['ls_iterations']}",
                  f"{r['box_lifted']}/{args.seeds}", f"{r['can_lifted']}/{args.seeds}",
                  f"{r['isolated_grasp_s']:.2f}",
                  f"{r['clutter_success']}/{r['clutter_failure']}/{r['clutter_infeasible']}",
                  f"{r['clutter_agree_with_reference']}/{r['clutter_envs']}",
                  f"{r['clutter_grasp_s']:.2f}",
                  f"{rows[0]['isolated_grasp_s'] / r['isolated_grasp_s']:.1f}x (isolated), "
                  f"{rows[0]['clutter_grasp_s'] / r['clutter_grasp_s']:.1f}x (clutter)")
    console.print(t)
    if args.json:
        write_benchmark_json(args.json, rows)


if __name__ == "__main__":
    main()
