"""Grasp attempts/s and grasp-observe cycles/s of the env's physics backends, side by side.

On the committed evaluation cases (moderate: 20 objects, severe: 30), B envs (case b mod 10),
each executing the generator's most confident candidate from the start view:

- grasp: ``vmap(env.step)`` (IK, kinematic moves with collision checks, approach, close, lift,
  hold, the move to the next view and its image) -> grasp attempts/s;
- cycle: one grasp-observe cycle of the loop, ``vmap(env.step)`` then ``vmap(loop.propose)``
  (perception, next best view, candidates) -> cycles/s;

for ``c`` (MuJoCo C, ``mujoco.batch.Batch``) at 1 thread and at every core, and for ``jax``
(MJX) at the batch sizes given; with compile seconds, the share of a cycle spent in MuJoCo C
(host) and the outcome counts (success / failure / infeasible / no grasp). The reference column
is ``mj_step`` on one thread of this host on the same model.

    python experiments/bench_backends.py                         # CPU: c at batch 8, jax at 2
    python experiments/bench_backends.py --levels moderate severe --c 1:32 16:256 16:1024 \
        --jax-batch 256                                          # a 16-core GPU host
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from rich.console import Console
from rich.table import Table

from apeg_mjx.cases import DEFAULT_CASES
from apeg_mjx.env import EnvConfig
from apeg_mjx.io_utils import atomic_write_text
from apeg_mjx.loop import ClosedLoop
from apeg_mjx.physics import default_threads
from apeg_mjx.world import build_world, initial_qpos

console = Console(width=int(os.environ.get("COLUMNS", 160)))
CASES = {lv: DEFAULT_CASES / lv for lv in ("moderate", "severe")}


def mj_step_rate(world, q, steps: int = 200) -> float:
    m, d = world.c_model, mujoco.MjData(world.c_model)
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(m, d)
    return steps / (time.perf_counter() - t0)


def compiled(fn, *args):
    t0 = time.perf_counter()
    c = fn.lower(*args).compile()
    return c, time.perf_counter() - t0


def time_backend(scenes, impl: str, threads: int, B: int, reps: int) -> dict:
    world = build_world(scenes[0])
    loop = ClosedLoop.build(world, scenes, EnvConfig(impl=impl, threads=threads))
    env, n = loop.env, len(scenes)
    keys = jax.random.split(jax.random.PRNGKey(0), B)
    cases = jnp.arange(B) % n

    def start(keys):
        st = jax.vmap(env.reset_to)(keys, cases)
        prop = jax.vmap(loop.propose)(st, keys)
        best = jnp.argmax(jnp.where(prop.mask, prop.score, -1.0), -1)
        return st, jax.vmap(loop.action)(prop, best)

    def cycle(st, act, keys):
        nxt = jax.vmap(env.step)(st, act)
        prop = jax.vmap(loop.propose)(nxt, keys)
        return nxt, prop

    f_start, start_s = compiled(jax.jit(start), keys)
    st, act = jax.block_until_ready(f_start(keys))
    f_grasp, grasp_s = compiled(jax.jit(jax.vmap(env.step)), st, act)
    f_cycle, cycle_s = compiled(jax.jit(cycle), st, act, keys)
    out = jax.block_until_ready(f_grasp(st, act))  # warm-up (Batch creation)
    jax.block_until_ready(f_cycle(st, act, keys))
    host = getattr(env.physics, "host_seconds", None)
    t0 = time.perf_counter()
    for _ in range(reps):
        jax.block_until_ready(f_grasp(st, act))
    grasp_t = (time.perf_counter() - t0) / reps
    h0 = getattr(env.physics, "host_seconds", 0.0)
    t0 = time.perf_counter()
    for _ in range(reps):
        jax.block_until_ready(f_cycle(st, act, keys))
    cycle_t = (time.perf_counter() - t0) / reps
    host_share = (env.physics.host_seconds - h0) / reps / cycle_t if host is not None else None
    outcomes = np.bincount(np.asarray(out.info["outcome"]), minlength=4)
    return {"impl": env.impl, "threads": threads if env.impl == "c" else None, "batch": B,
            "compile_s": start_s + grasp_s + cycle_s, "grasps_per_s": B / grasp_t,
            "cycles_per_s": B / cycle_t, "host_share": host_share,
            "outcomes": outcomes.tolist(), "ref_steps_per_s": mj_step_rate(
                world, initial_qpos(world))}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--levels", nargs="+", default=["moderate"], choices=sorted(CASES))
    p.add_argument("--c", nargs="*", default=["1:8", "0:8"], metavar="THREADS:BATCH",
                   help="c backend runs, threads (0 = every core) and batch size each")
    p.add_argument("--jax-batch", type=int, nargs="*", default=[2],
                   help="MJX batch sizes (none: no MJX rows)")
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    from apeg_mjx.cases import load_cases

    console.print(f"jax {jax.__version__} {jax.devices()}, mujoco {mujoco.__version__}, "
                  f"{default_threads()} CPU threads, {platform.platform()}")
    rows = []
    for level in args.levels:
        scenes = load_cases(CASES[level])
        runs = [("c", int(t), int(B)) for t, B in (r.split(":") for r in args.c)]
        runs += [("jax", 0, B) for B in args.jax_batch]
        for impl, threads, B in runs:
            r = {"level": level, "objects": len(scenes[0].object_names),
                 **time_backend(scenes, impl, threads or default_threads(), B, args.reps)}
            console.log(r)
            rows.append(r)
            if args.json:
                atomic_write_text(args.json, json.dumps({"device": str(jax.devices()),
                                                         "rows": rows}, indent=1))
    t = Table(title="Grasp physics backends: grasp attempts/s and grasp-observe cycles/s")
    for c in ("level", "objects", "impl", "threads", "batch", "compile s", "grasps/s",
              "cycles/s", "cycles/s vs jax best", "C share of cycle", "S/F/I/N",
              "mj_step/s (1 thread)"):
        t.add_column(c, justify="right")
    for r in rows:
        jax_best = max([q["cycles_per_s"] for q in rows if q["impl"] == "jax"
                        and q["level"] == r["level"]] or [float("nan")])
        t.add_row(r["level"], str(r["objects"]), r["impl"], str(r["threads"] or "-"),
                  str(r["batch"]), f"{r['compile_s']:.1f}", f"{r['grasps_per_s']:.2f}",
                  f"{r['cycles_per_s']:.2f}", f"{r['cycles_per_s'] / jax_best:.1f}",
                  "-" if r["host_share"] is None else f"{r['host_share']:.2f}",
                  "/".join(map(str, r["outcomes"])), f"{r['ref_steps_per_s']:.0f}")
    console.print(t)


if __name__ == "__main__":
    main()
