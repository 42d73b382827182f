"""MJX physics settings: grasp outcomes and grasp time against the constraint solver's budget
and the broadphase limit ``max_geom_pairs``.

Under ``vmap`` MJX's Newton solver runs until the slowest env of the batch converges (up to
``opt.iterations``), and every solver iteration runs all ``opt.ls_iterations`` line-search steps
(a scan whose skipped steps still compute under vmap). MuJoCo's defaults (100, 50) are sized
for one accurate C simulation, not for a batch. This runs the same grasps under several budgets:

- isolated: the top-scored candidate on 10 settled poses each of a 4 cm box and a soda can (the
  scenario of ``tests/test_grasp_physics.py``): how many are lifted;
- clutter: the top-scored candidate in moderate scenes (20 objects): outcomes, and how many
  agree with the default budget's outcomes;
with seconds per batched grasp (compiled; median of ``--reps`` calls). ``max_geom_pairs``
keeps only the nearest candidate geom pairs per geom-type pair in MJX's broadphase; comparing
its clutter outcomes with an unlimited run (``10,6,0``) shows whether contacts are lost.

    python experiments/bench_solver.py                       # CPU
    python experiments/bench_solver.py --budgets 10,6,0 10,6,64 --seeds 0 --clutter-envs 64 \
        --compile-workers 4                                 # a GPU: the broadphase limit
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
from rich.table import Table

from apeg_mjx import reports
from apeg_mjx.aot import compile_concurrently
from apeg_mjx.env import FAILURE, INFEASIBLE, SUCCESS, EnvConfig
from apeg_mjx.io_utils import write_benchmark_json
from apeg_mjx.scene_gen.scene import Scene, isolated_scenes, scene_set

console = reports.console()
ISOLATED = ("block_red", "can_soda")
DEFAULT_PAIRS = 64  # the environment's broadphase limit (TrainConfig / EvalConfig default)


def clutter_scenes(count: int, objects: int) -> list[Scene]:
    return scene_set(objects, range(count), workers=min(os.cpu_count() or 1, 16))


def plan_grasps(scenes, iterations: int, ls_iterations: int, max_geom_pairs: int, key=()):
    """The batched grasp step and, lowered for it, every scene's top-candidate action.

    Returns ``(run, jobs)``: ``jobs`` maps ``(*key, "plan" | "grasp")`` to lowering functions
    for ``compile_concurrently``; ``run({"plan": ..., "grasp": ...}, reps)`` executes the
    compiled pair and returns (outcome, grasped object) per scene and seconds per grasp batch.
    """
    from apeg_mjx.loop import ClosedLoop
    from apeg_mjx.world import build_world

    world = build_world(scenes[0], max_geom_pairs=max_geom_pairs, solver_iterations=iterations,
                        ls_iterations=ls_iterations)
    loop = ClosedLoop.build(world, scenes, EnvConfig(impl="jax"))  # the MJX solver budget
    n = len(scenes)
    keys = jax.random.split(jax.random.PRNGKey(0), n)

    @jax.jit
    def plan(keys):
        state = jax.vmap(loop.env.reset_to)(keys, jnp.arange(n))
        prop = jax.vmap(loop.propose)(state, keys)
        best = jnp.argmax(jnp.where(prop.mask, prop.score, -1.0), -1)
        return state, jax.vmap(loop.action)(prop, best)

    grasp = jax.jit(jax.vmap(loop.env.step))
    jobs = {(*key, "plan"): lambda lowered: plan.lower(keys),
            (*key, "grasp"): lambda lowered: grasp.lower(*lowered[(*key, "plan")].out_info)}

    def run(compiled, reps: int):
        state, action = jax.block_until_ready(compiled["plan"](keys))
        times = []
        for _ in range(reps):
            t0 = time.perf_counter()
            out = jax.block_until_ready(compiled["grasp"](state, action))
            times.append(time.perf_counter() - t0)
        info = jax.device_get(out.info)
        return info["outcome"], info["grasped"], float(np.median(times))

    return run, jobs


def parse_setting(text: str, p: argparse.ArgumentParser) -> tuple[int, int, int]:
    try:
        vals = [int(v) for v in text.split(",")]
        if len(vals) not in (2, 3):
            raise ValueError
    except ValueError:
        p.error(f"--budgets: {text!r} is not ITERATIONS,LS_ITERATIONS[,MAX_GEOM_PAIRS] (integers)")
    it, ls, pairs = (vals + [DEFAULT_PAIRS])[:3]
    if it < 1 or ls < 1 or pairs < 0:
        p.error(f"--budgets: {text!r}: iterations must be >= 1, max_geom_pairs >= 0 (0 = none)")
    return it, ls, pairs


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--budgets", nargs="+", default=["100,50", "20,10", "10,6"],
                   help="physics settings ITERATIONS,LS_ITERATIONS[,MAX_GEOM_PAIRS]; the first "
                        "is the reference the others' clutter outcomes are compared with; "
                        f"MAX_GEOM_PAIRS defaults to {DEFAULT_PAIRS}, 0 = unlimited")
    p.add_argument("--seeds", type=int, default=10, help="isolated poses per object (0 = none)")
    p.add_argument("--clutter-envs", type=int, default=8)
    p.add_argument("--objects", type=int, default=20)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--compile-workers", type=int, default=1,
                   help="programs compiled at once (XLA frees the GIL; use the host's cores on "
                        "a GPU machine)")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    settings = [parse_setting(b, p) for b in args.budgets]
    if args.reps < 1 or args.compile_workers < 1 or args.seeds < 0 or args.clutter_envs < 0:
        p.error("--reps and --compile-workers must be >= 1, --seeds and --clutter-envs >= 0")
    if not (args.seeds or args.clutter_envs):
        p.error("--seeds 0 and --clutter-envs 0: nothing to run")

    groups = {}
    if args.seeds:
        groups["isolated"] = isolated_scenes(ISOLATED, args.seeds)
    if args.clutter_envs:
        groups["clutter"] = clutter_scenes(args.clutter_envs, args.objects)
    runners, jobs = {}, {}
    for setting in settings:
        for g, scenes in groups.items():
            runners[setting, g], js = plan_grasps(scenes, *setting, key=(setting, g))
            jobs.update(js)
    done = compile_concurrently(jobs, args.compile_workers, console.log)

    rows, reference = [], None
    for it, ls, pairs in settings:
        setting = (it, ls, pairs)
        row = {"iterations": it, "ls_iterations": ls, "max_geom_pairs": pairs}
        for g in groups:
            compiled = {k: done[setting, g, k][0] for k in ("plan", "grasp")}
            outcome, grasped, sec = runners[setting, g](compiled, args.reps)
            row[f"{g}_envs"] = len(groups[g])
            row[f"{g}_grasp_s"] = sec
            row[f"{g}_compile_s"] = done[setting, g, "grasp"][1]
            if g == "isolated":
                n = args.seeds
                row["box_lifted"], row["can_lifted"] = (
                    int(np.sum((outcome[i * n:(i + 1) * n] == SUCCESS)
                               & (grasped[i * n:(i + 1) * n] == i))) for i in range(len(ISOLATED)))
            else:
                key = np.stack([outcome, grasped], -1)
                reference = key if reference is None else reference
                row.update({"clutter_success": int(np.sum(outcome == SUCCESS)),
                            "clutter_failure": int(np.sum(outcome == FAILURE)),
                            "clutter_infeasible": int(np.sum(outcome == INFEASIBLE)),
                            "clutter_agree_with_reference":
                                int(np.sum(np.all(key == reference, -1)))})
        rows.append(row)
        console.print(row)
        if args.json:  # after every setting, so a run cut short keeps what it measured
            write_benchmark_json(args.json, rows)

    t = Table(title=f"MJX solver budget and broadphase limit, {jax.devices()[0].device_kind}, "
                    f"{args.objects}-object clutter x {args.clutter_envs}")
    for col in ("iterations, ls, pairs", "box lifted", "can lifted", "isolated s/grasp batch",
                "clutter S/F/I", "agree w/ ref", "clutter s/grasp batch", "speed-up vs ref"):
        t.add_column(col, justify="right")

    def get(r, k, fmt):
        return fmt(r[k]) if k in r else "-"

    for r in rows:
        speed = [f"{rows[0][f'{g}_grasp_s'] / r[f'{g}_grasp_s']:.1f}x ({g})" for g in groups]
        t.add_row(f"{r['iterations']}, {r['ls_iterations']}, {r['max_geom_pairs'] or 'none'}",
                  get(r, "box_lifted", lambda v: f"{v}/{args.seeds}"),
                  get(r, "can_lifted", lambda v: f"{v}/{args.seeds}"),
                  get(r, "isolated_grasp_s", "{:.2f}".format),
                  get(r, "clutter_success", lambda v: f"{v}/{r['clutter_failure']}/"
                                                      f"{r['clutter_infeasible']}"),
                  get(r, "clutter_agree_with_reference",
                      lambda v: f"{v}/{args.clutter_envs}"),
                  get(r, "clutter_grasp_s", "{:.2f}".format), ", ".join(speed))
    console.print(t)


if __name__ == "__main__":
    main()
