"""Throughput of the batched MJX grasp environment (``impl="jax"``) against batch size, with
MuJoCo C beside it (the backends compared whole: bench_backends.py).

For 20- and 30-object seed-0 scenes with the robot, per batch size B (envs in one vmap):
- physics: ``jax.vmap(mjx.step)`` on the world model -> env-steps/s;
- depth: ``jax.vmap(env.observe)`` (one mjx.ray per pixel) -> depth images/s;
- grasp: ``jax.vmap(env.step)`` (IK, kinematic moves with collision checks, approach, close,
  lift and hold in MJX, the next view's image) -> grasp attempts/s;
each with its compile time (ahead of time, ``--compile-workers`` programs at once; with 1 the
plain cold compile time) and XLA's estimate of its device memory (arguments + outputs - donated
buffers + temporaries; the physics step donates its input state, and ``--memory-reference`` adds
the same step without donation, compiled for its memory estimate only). The reference line is
MuJoCo C on one CPU thread on the same model: ``mj_step`` steps/s, ``mj_multiRay`` images/s,
and grasp attempts/s estimated as 1 / (physics steps per grasp x mj_step time).

    python experiments/bench_env.py                                  # CPU: batches 2 and 8
    python experiments/bench_env.py --batch 256 1024 2048 --grasp-batch 256 1024   # a GPU
    python experiments/bench_env.py --objects 20:2048 30:2,256,2048 --grasp-batch 256
    python experiments/bench_env.py --objects 30:2048 --grasp-batch 2048 --memory-only  # sizing

No persistent compilation cache is used: compile times are cold.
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
from rich.table import Table

from apeg_mjx import reports
from apeg_mjx.aot import compile_concurrently, memory_gib, peak_gib
from apeg_mjx.assets import ur5e_robotiq as robot
from apeg_mjx.camera import RAY_GEOMGROUP
from apeg_mjx.env import EnvConfig, GraspAction, GraspEnv, scene_bank
from apeg_mjx.ik import MinkIK, look_at
from apeg_mjx.io_utils import atomic_write_text
from apeg_mjx.scene_gen.scene import SceneConfig, generate_scene
from apeg_mjx.world import build_world, initial_qpos

console = reports.console()


def timed(fn):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn())
    return out, time.perf_counter() - t0


def repeat_time(fn, x, reps: int, chain: bool):
    """Mean seconds per call of ``fn(x)`` over ``reps`` calls (already compiled), waiting for
    every output: with ``chain`` each call's output is the next call's input (a physics step),
    else the outputs are independent (an image)."""
    t0 = time.perf_counter()
    outs = []
    for _ in range(reps):
        y = fn(x)
        if chain:  # only the last state is kept: at 2048 envs one physics state is ~10 GB
            x = outs = y
        else:
            outs.append(y)
    jax.block_until_ready(outs)
    return (time.perf_counter() - t0) / reps


def c_reference(world, view_q, steps_per_grasp: int, c_steps: int = 300) -> dict:
    m = world.model
    d = mujoco.MjData(m)
    d.qpos[:] = initial_qpos(world, view_q)
    d.ctrl[:] = 0.0
    mujoco.mj_forward(m, d)
    t0 = time.perf_counter()
    for _ in range(c_steps):
        mujoco.mj_step(m, d)
    step_s = (time.perf_counter() - t0) / c_steps
    from apeg_mjx.camera import pixel_rays

    rays, _ = pixel_rays(world.camera)
    d.qpos[:] = initial_qpos(world, view_q)
    mujoco.mj_forward(m, d)
    R, p = d.cam_xmat[world.camera_id].reshape(3, 3), d.cam_xpos[world.camera_id]
    vec = (rays @ R.T).ravel()
    nray = len(rays)
    dist, gid = np.zeros(nray), np.zeros(nray, np.int32)
    t0 = time.perf_counter()
    for _ in range(20):
        mujoco.mj_multiRay(m, d, p, vec, np.array(RAY_GEOMGROUP, np.uint8), 1, -1, gid, dist,
                           None, nray, mujoco.mjMAXVAL)
    image_s = (time.perf_counter() - t0) / 20
    return {"c_step_s": step_s, "c_steps_per_s": 1 / step_s, "c_images_per_s": 1 / image_s,
            "c_grasps_per_s": 1 / (steps_per_grasp * step_s)}


def prepare_world(n_objects: int, batches, grasp_batches, pairs: int, view_q,
                  memory_reference: bool = False, render_chunks=(), env_chunks: int = 1) -> dict:
    """The seed-0 scene of ``n_objects`` with the robot: its env, MuJoCo C reference and the
    jobs (``{(n_objects, program, B): lower}``) of the programs to time."""
    scene = generate_scene(SceneConfig(objects=n_objects, seed=0))
    world = build_world(scene, max_geom_pairs=pairs)
    env = GraspEnv(world, *scene_bank(world, [scene]), EnvConfig(impl="jax",
                                                                render_chunks=env_chunks))
    cfg = env.cfg
    steps_per_grasp = sum(int(round(s / env.dt)) for s in (
        cfg.approach_seconds, cfg.close_seconds, cfg.lift_seconds, cfg.hold_seconds))
    ref = c_reference(world, view_q, steps_per_grasp)
    # The env's own jitted helpers: traced once for every batch size and program.
    # Donated, though jit passes the step only the inputs it reads (0.1 of 17 GiB at 30 objects x
    # 2048 envs): what keeps memory down is dropping the reset state first (time_world).
    phys = jax.jit(jax.vmap(env.physics.step), donate_argnums=0)
    phys_kept = jax.jit(jax.vmap(env.physics.step))  # --memory-reference only
    obs = jax.jit(jax.vmap(env.observe))
    obs_chunked = {k: jax.jit(jax.vmap(lambda d, k=k: env.observe(d, chunks=k)))
                   for k in render_chunks if k != env_chunks}
    reset = jax.jit(jax.vmap(env.reset))
    grasp = jax.jit(jax.vmap(env.step))
    # A top-down grasp on the object nearest the workspace centre, then back to the view.
    target = int(np.argmin(np.linalg.norm(scene.poses[:, :2], axis=1)))
    pos = scene.poses[target, :3] + np.array([0.0, 0.0, 0.01])
    R = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])

    def action(B):
        return GraspAction(pos=jnp.tile(jnp.asarray(pos, jnp.float32), (B, 1)),
                           rot=jnp.tile(jnp.asarray(R, jnp.float32), (B, 1, 1)),
                           width=jnp.full((B,), 0.085), execute=jnp.ones(B, bool),
                           view_q=jnp.tile(jnp.asarray(view_q, jnp.float32), (B, 1)))

    n = n_objects
    keys = {B: jax.random.split(jax.random.PRNGKey(0), B) for B in batches}
    jobs = {}
    for B in batches:  # the other programs take reset's output: lowered with its shapes
        jobs[n, "reset", B] = lambda lowered, B=B: reset.lower(keys[B])
        if B in grasp_batches:  # the longest compile: handed to the pool first
            jobs[n, "grasp", B] = lambda lowered, B=B: grasp.lower(
                lowered[n, "reset", B].out_info, action(B))
        jobs[n, "physics", B] = lambda lowered, B=B: phys.lower(
            lowered[n, "reset", B].out_info.data)
        jobs[n, "depth", B] = lambda lowered, B=B: obs.lower(lowered[n, "reset", B].out_info.data)
        for k, f in obs_chunked.items():
            jobs[n, f"depth_chunks{k}", B] = lambda lowered, B=B, f=f: f.lower(
                lowered[n, "reset", B].out_info.data)
        if memory_reference:
            jobs[n, "physics_kept", B] = lambda lowered, B=B: phys_kept.lower(
                lowered[n, "reset", B].out_info.data)
    return {"n": n, "world": world, "batches": batches, "grasp_batches": grasp_batches,
            "pairs": pairs, "ref": ref, "keys": keys, "action": action, "jobs": jobs,
            "steps_per_grasp": steps_per_grasp, "env_chunks": env_chunks}


def time_world(w: dict, done: dict, reps: int, workers: int, on_row=lambda rows: None) -> list:
    """One row per batch size of world ``w``, from its compiled programs in ``done``."""
    n, rows = w["n"], []
    for B in w["batches"]:
        (f_reset, _), (f_phys, phys_compile), (f_obs, obs_compile) = (
            done[n, k, B] for k in ("reset", "physics", "depth"))
        states, reset_s = timed(lambda: f_reset(w["keys"][B]))
        obs_s = repeat_time(f_obs, states.data, reps, chain=False)
        row = {"objects": n, "max_geom_pairs": w["pairs"], "batch": B,
               "ngeom": w["world"].model.ngeom, "compile_workers": workers, "reset_s": reset_s,
               "physics_compile_s": phys_compile, "physics_gib": peak_gib(f_phys),
               "depth_compile_s": obs_compile, "images_per_s": B / obs_s,
               "depth_gib": peak_gib(f_obs), "steps_per_grasp": w["steps_per_grasp"], **w["ref"]}
        row["depth_by_chunks"] = {w["env_chunks"]: {"images_per_s": row["images_per_s"],
                                      "compile_s": obs_compile, "gib": row["depth_gib"]}}
        for key, (f, sec) in done.items():
            if key[0] == n and key[2] == B and key[1].startswith("depth_chunks"):
                row["depth_by_chunks"][int(key[1][len("depth_chunks"):])] = {
                    "images_per_s": B / repeat_time(f, states.data, reps, chain=False),
                    "compile_s": sec, "gib": peak_gib(f)}
        if (n, "physics_kept", B) in done:
            row["physics_undonated_gib"] = peak_gib(done[n, "physics_kept", B][0])
        if B in w["grasp_batches"]:
            f_grasp, grasp_compile = done[n, "grasp", B]
            out, grasp_s = timed(lambda: f_grasp(states, w["action"](B)))
            outcomes = np.bincount(np.asarray(out.info["outcome"]), minlength=4)
            row.update({"grasp_compile_s": grasp_compile, "grasps_per_s": B / grasp_s,
                        "grasp_gib": peak_gib(f_grasp),
                        "outcomes_success_failure_infeasible": outcomes.tolist(),
                        "nonfinite": int(np.asarray(out.metrics["nonfinite"]).sum())})
        # Physics last: its first call donates (deletes) the reset state's data.
        data, states, out = states.data, None, None
        row["env_steps_per_s"] = B / repeat_time(f_phys, data, reps, chain=True)
        data = None  # frees a 2048-env state before the next batch's reset
        console.log(row)
        rows.append(row)
        on_row(rows)
    return rows


def parse_world(spec: str, batches) -> tuple[int, list[int]]:
    """``"30"`` -> (30, ``batches``); ``"20:2048"`` or ``"20:256,2048"`` -> its own batches."""
    try:
        n, _, own = spec.partition(":")
        return int(n), ([int(b) for b in own.split(",")] if own else list(batches))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--objects {spec!r}: expected N or N:B1,B2 (objects, then batch sizes)") from None


def print_rows(rows) -> None:
    t = Table(title="Batched MJX grasp env vs MuJoCo C (1 CPU thread), seed-0 scenes + robot")
    cols = ["objects", "pairs", "batch", "phys compile s", "env-steps/s", "x C", "phys GiB",
            "depth compile s", "images/s", "x C", "grasp compile s", "grasps/s", "x C",
            "grasp GiB", "S/F/I", "C steps/s", "C images/s", "C grasps/s"]

    def gib(r, k):
        return "-" if r.get(k) is None else f"{r[k]:.2f}"

    for c in cols:
        t.add_column(c, justify="right")
    for r in rows:
        g = "grasps_per_s" in r
        t.add_row(str(r["objects"]), str(r["max_geom_pairs"] or "none"), str(r["batch"]),
                  f"{r['physics_compile_s']:.1f}", f"{r['env_steps_per_s']:.0f}",
                  f"{r['env_steps_per_s'] / r['c_steps_per_s']:.2f}",
                  gib(r, "physics_gib") + (f" ({gib(r, 'physics_undonated_gib')} undonated)"
                                           if "physics_undonated_gib" in r else ""),
                  f"{r['depth_compile_s']:.1f}", f"{r['images_per_s']:.0f}",
                  f"{r['images_per_s'] / r['c_images_per_s']:.2f}",
                  f"{r['grasp_compile_s']:.1f}" if g else "-",
                  f"{r['grasps_per_s']:.2f}" if g else "-",
                  f"{r['grasps_per_s'] / r['c_grasps_per_s']:.2f}" if g else "-",
                  gib(r, "grasp_gib"),
                  "/".join(map(str, r["outcomes_success_failure_infeasible"])) if g else "-",
                  f"{r['c_steps_per_s']:.0f}", f"{r['c_images_per_s']:.0f}",
                  f"{r['c_grasps_per_s']:.2f}")
    console.print(t)


def print_chunks(rows) -> None:
    """Depth images/s and memory against ``--render-chunks`` (pixel blocks cast in turn)."""
    t = Table(title="Depth render in pixel blocks (EnvConfig.render_chunks)")
    for c in ("objects", "batch", "chunks", "images/s", "vs fewest chunks", "GiB", "compile s"):
        t.add_column(c, justify="right")
    for r in rows:
        one = r["depth_by_chunks"][min(r["depth_by_chunks"])]["images_per_s"]
        for k, v in sorted(r["depth_by_chunks"].items()):
            t.add_row(str(r["objects"]), str(r["batch"]), str(k), f"{v['images_per_s']:.0f}",
                      f"{v['images_per_s'] / one:.2f}",
                      "-" if v["gib"] is None else f"{v['gib']:.2f}", f"{v['compile_s']:.1f}")
    console.print(t)


def print_memory(done: dict, args, save) -> None:
    """One row per compiled program: XLA's device-memory estimate, and its parts, in GiB."""
    t = Table(title=f"XLA memory estimates on {jax.devices()[0].platform} (GiB), nothing run")
    for c in ("objects", "program", "batch", "arguments", "outputs", "donated", "temporaries",
              "peak", "compile s"):
        t.add_column(c, justify="right")
    rows = []
    parts = ("arguments", "outputs", "donated", "temporaries", "peak")
    for (n, prog, B), (compiled, seconds) in done.items():
        g = memory_gib(compiled) or dict.fromkeys(parts, float("nan"))
        rows.append({"objects": n, "program": prog, "batch": B, "compile_s": seconds,
                     **{f"{k}_gib": g[k] for k in parts}})
        t.add_row(str(n), prog, str(B), *(f"{g[k]:.3f}" for k in parts), f"{seconds:.1f}")
    console.print(t)
    save(rows)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--objects", nargs="+", default=["20", "30"],
                   help="objects per scene, each optionally with its own batch sizes: "
                        "20 30, or 20:2048 30:2,256,2048")
    p.add_argument("--batch", type=int, nargs="+", default=[2, 8],
                   help="batch sizes of the worlds that name none")
    p.add_argument("--grasp-batch", type=int, nargs="+", default=[2],
                   help="batch sizes at which the full grasp step is timed too")
    p.add_argument("--max-geom-pairs", type=int, default=64, help="MJX broadphase limit, 0 = none")
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--compile-workers", type=int, default=1,
                   help="programs compiled at once (XLA frees the GIL; use the host's cores on "
                        "a GPU machine); 1 gives plain cold compile times")
    p.add_argument("--memory-reference", action="store_true",
                   help="also compile the physics step without input donation, for its memory "
                        "estimate (not timed)")
    p.add_argument("--render-chunks", type=int, nargs="+", default=[],
                   help="also time the depth image cast in these many pixel blocks "
                        "(EnvConfig.render_chunks; --env-render-chunks is the main table's)")
    p.add_argument("--env-render-chunks", type=int, default=EnvConfig().render_chunks,
                   help="the env's own EnvConfig.render_chunks (reset, grasp and depth "
                        "programs); default: the package's")
    p.add_argument("--memory-only", action="store_true",
                   help="compile and print the memory estimates, run nothing (a batch too big "
                        "for this machine's memory can still be sized here)")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    try:
        worlds = [parse_world(s, args.batch) for s in args.objects]
    except argparse.ArgumentTypeError as e:
        p.error(str(e))
    all_batches = {b for _, bs in worlds for b in bs}
    if min(all_batches) < 1 or args.reps < 1 or args.compile_workers < 1 or min(
            args.render_chunks + [args.env_render_chunks]) < 1:
        p.error("batch sizes, --reps, --compile-workers and --render-chunks must be at least 1")
    if min(n for n, _ in worlds) < 1:
        p.error(f"--objects {args.objects}: each must be at least 1")
    if not set(args.grasp_batch) <= all_batches | {0}:
        p.error(f"--grasp-batch {args.grasp_batch}: each must also be a batch size of a world "
                f"({sorted(all_batches)}), or 0 for none")
    jax.config.update("jax_enable_compilation_cache", False)
    console.print(f"jax {jax.__version__} {jax.devices()}, mujoco {mujoco.__version__}, "
                  f"{os.cpu_count()} CPUs, {platform.platform()}")
    ik = MinkIK()
    view = ik.solve(robot.CAMERA_SITE, [0, 0, 0.5], look_at([0, 0, 0.5], [0, 0, 0]), robot.HOME_Q)
    rows = []

    def save(world_rows):  # after every row, so a run cut short keeps what it measured
        if args.json:
            atomic_write_text(args.json, json.dumps(
                {"args": vars(args), "device": str(jax.devices()), "rows": rows + world_rows},
                indent=1, default=float))

    # Every world's programs compile together (one pool), then they are timed one at a time.
    prepared = [prepare_world(n, bs, set(args.grasp_batch), args.max_geom_pairs, view.q,
                              args.memory_reference, args.render_chunks, args.env_render_chunks)
                for n, bs in worlds]
    done = compile_concurrently({k: v for w in prepared for k, v in w["jobs"].items()},
                                args.compile_workers, console.log)
    if args.memory_only:
        print_memory(done, args, save)
        return
    for w in prepared:
        rows += time_world(w, done, args.reps, args.compile_workers, save)
        print_rows(rows)
    if set(args.render_chunks) - {args.env_render_chunks}:
        print_chunks(rows)


if __name__ == "__main__":
    main()
