"""Benchmark of the clutter-scene generator and of its scenes in MJX.

Measures, on this machine:

1. Scene build + settle: the wall time of ``generate_scene`` (sample, drop one at a time, settle,
   in MuJoCo C) for 20- and 30-object scenes over several seeds, after warming the per-process
   asset memo (``object_asset`` for every catalog model; its time is reported on its own, so the
   settle times exclude asset loading), and the time of ``scene_xml`` (MJCF build) of each scene.
1b. A scene bank (``scene_set``, the arrangements of one object set that train settles at
   set-up): ``--bank`` scenes in one process and in ``--bank-workers`` processes, checked equal.
2. coacd per concave catalog model: a cold run (``run_coacd``, no cache) and a cached lookup
   (``decompose``, which must hit the cache shipped with the package), and their ratio.
3. MJX on one 20- and one 30-object scene (seed 0, collision primitives only): ``put_model``
   time, the first call (compile) of a jitted ``vmap(mjx.step)`` over a batch of envs, the mean
   time per batched step and env-steps/s, beside MuJoCo C's ``mj_step`` on the same model.

No persistent JAX compilation cache is used: compile times are cold.

Run (from the repository root):

    python experiments/bench_scene_gen.py
    python experiments/bench_scene_gen.py --seeds 3 --coacd-models 5 --mjx-steps 50 --json out.json
    python experiments/bench_scene_gen.py --seeds 1 --skip-coacd --bank 40 --bank-objects 10
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx
from rich.table import Table

from apeg_mjx import reports
from apeg_mjx.io_utils import atomic_write_text
from apeg_mjx.scene_gen.assets import object_asset
from apeg_mjx.scene_gen.catalog import builtin_catalog, model_mesh
from apeg_mjx.scene_gen.decompose import CoacdParams, decompose, run_coacd
from apeg_mjx.scene_gen.scene import SceneConfig, build_spec, generate_scene, scene_set, scene_xml

SCENE_SIZES = (20, 30)
C_STEPS = 2000

# Wide tables when piped to a file (rich defaults to 80 columns there).
console = reports.console(150)


def timed(fn, *args, **kwargs):
    """(result, seconds) of one call."""
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0


def stats(xs) -> dict:
    return {"mean": statistics.fmean(xs), "min": min(xs), "max": max(xs), "n": len(xs)}


# --- environment ------------------------------------------------------------------------------

def disable_persistent_cache() -> None:
    """Make sure no persistent compilation cache is on (e.g. from JAX_COMPILATION_CACHE_DIR)."""
    try:
        jax.config.update("jax_enable_compilation_cache", False)
    except (AttributeError, KeyError, ValueError):
        pass


def environment() -> dict:
    return {
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jax_devices": [str(d) for d in jax.devices()],
        "mujoco": mujoco.__version__,
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
    }


def print_environment(env: dict) -> None:
    table = Table(title="Environment")
    table.add_column("item")
    table.add_column("value")
    for k, v in env.items():
        table.add_row(k, ", ".join(v) if isinstance(v, list) else str(v))
    console.print(table)


# --- 1. scene build + settle ------------------------------------------------------------------

def warm_assets() -> float:
    """Seconds to build (or load from the caches) every catalog model's asset."""
    t0 = time.perf_counter()
    for m in builtin_catalog().models:
        object_asset(m)
    return time.perf_counter() - t0


def bench_scenes(seeds: int) -> dict:
    """Per scene size: generate_scene and scene_xml times over ``seeds`` seeds."""
    out = {}
    for n in SCENE_SIZES:
        settle, xml = [], []
        for s in range(seeds):
            scene, dt = timed(generate_scene, SceneConfig(objects=n, seed=s))
            settle.append(dt)
            xml.append(timed(scene_xml, scene)[1])
            console.log(f"scene objects={n} seed={s}: settle {dt:.2f} s, "
                        f"'{scene.instruction}' ({len(scene.target_ids)} targets)")
        out[str(n)] = {"build_settle_s": stats(settle), "scene_xml_s": stats(xml),
                       "build_settle_runs_s": settle, "scene_xml_runs_s": xml}
    return out


def print_scenes(warmup_s: float, scenes: dict) -> None:
    table = Table(title=f"Scene build + settle (asset warm-up {warmup_s:.2f} s, excluded)")
    for col in ("objects", "seeds", "settle mean s", "min s", "max s",
                "scene_xml mean s", "min s", "max s"):
        table.add_column(col, justify="right")
    for n, r in scenes.items():
        a, b = r["build_settle_s"], r["scene_xml_s"]
        table.add_row(n, str(a["n"]), f"{a['mean']:.2f}", f"{a['min']:.2f}", f"{a['max']:.2f}",
                      f"{b['mean']:.3f}", f"{b['min']:.3f}", f"{b['max']:.3f}")
    console.print(table)


def bench_bank(count: int, objects: int, workers: int) -> dict:
    """``scene_set`` of ``count`` scenes in one process vs ``workers`` processes."""
    serial, one_s = timed(scene_set, objects, range(count), workers=1)
    parallel, many_s = timed(scene_set, objects, range(count), workers=workers)
    if serial != parallel:
        raise RuntimeError("scene_set gave other scenes in parallel than in one process")
    return {"scenes": count, "objects": objects, "workers": workers, "one_process_s": one_s,
            "workers_s": many_s, "speedup": one_s / many_s}


def print_bank(r: dict) -> None:
    table = Table(title="Scene bank (scene_set): one process vs a process pool, same scenes")
    for col in ("scenes", "objects", "workers", "1 process s", "pool s", "speedup"):
        table.add_column(col, justify="right")
    table.add_row(str(r["scenes"]), str(r["objects"]), str(r["workers"]),
                  f"{r['one_process_s']:.1f}", f"{r['workers_s']:.1f}", f"{r['speedup']:.2f}x")
    console.print(table)


# --- 2. coacd cold vs cached ------------------------------------------------------------------

def bench_coacd_model(model) -> dict:
    mesh = model_mesh(model)
    params = CoacdParams()
    parts, cold = timed(run_coacd, mesh, params)
    (cached_parts, from_cache), cached = timed(decompose, mesh, params)
    assert from_cache is True, f"{model.name}: decompose missed the shipped coacd cache"
    return {"name": model.name, "faces": int(len(mesh.faces)), "parts_cold": len(parts),
            "parts_cached": len(cached_parts), "cold_s": cold, "cached_s": cached,
            "speedup": cold / cached}


def bench_coacd(limit: int | None) -> dict:
    models = [m for m in builtin_catalog().models if m.concave][:limit]
    rows = []
    for m in models:
        rows.append(bench_coacd_model(m))
        r = rows[-1]
        console.log(f"coacd {r['name']}: cold {r['cold_s']:.2f} s, "
                    f"cached {1e3 * r['cached_s']:.2f} ms")
    cold = sum(r["cold_s"] for r in rows)
    cached = sum(r["cached_s"] for r in rows)
    return {"models": rows, "total_cold_s": cold, "total_cached_s": cached,
            "total_speedup": cold / cached if cached else None}


def print_coacd(res: dict) -> None:
    table = Table(title="coacd per concave model: cold run vs shipped cache")
    for col in ("model", "faces", "parts", "cold s", "cached ms", "speed-up"):
        table.add_column(col, justify="left" if col == "model" else "right")
    for r in res["models"]:
        parts = str(r["parts_cached"]) if r["parts_cold"] == r["parts_cached"] else \
            f"{r['parts_cached']} (cold {r['parts_cold']})"
        table.add_row(r["name"], str(r["faces"]), parts, f"{r['cold_s']:.2f}",
                      f"{1e3 * r['cached_s']:.2f}", f"{r['speedup']:.0f}x")
    if res["models"]:
        table.add_section()
        table.add_row(f"total ({len(res['models'])})", "", "", f"{res['total_cold_s']:.2f}",
                      f"{1e3 * res['total_cached_s']:.2f}", f"{res['total_speedup']:.0f}x")
    console.print(table)


# --- 3. MJX vs MuJoCo C -----------------------------------------------------------------------

def c_step_time(m: mujoco.MjModel, steps: int) -> tuple[float, int]:
    """(mean seconds per mj_step, ncon after mj_forward) on a fresh MjData."""
    data = mujoco.MjData(m)
    mujoco.mj_forward(m, data)
    ncon = int(data.ncon)
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(m, data)
    return (time.perf_counter() - t0) / steps, ncon


def mjx_times(m: mujoco.MjModel, num_envs: int, steps: int) -> dict:
    """put_model, first (compiling) batched step, and mean batched step time."""
    mx, put_s = timed(lambda: jax.block_until_ready(mjx.put_model(m)))
    data = mujoco.MjData(m)
    mujoco.mj_forward(m, data)
    d = mjx.put_data(m, data)
    db = jax.tree_util.tree_map(lambda x: jnp.stack([x] * num_envs), d)
    step = jax.jit(jax.vmap(mjx.step, in_axes=(None, 0)))
    db, first_s = timed(lambda: jax.block_until_ready(step(mx, db)))
    t0 = time.perf_counter()
    for _ in range(steps):
        db = step(mx, db)
    jax.block_until_ready(db)
    batch_s = (time.perf_counter() - t0) / steps
    finite = bool(np.all(np.isfinite(np.asarray(db.qpos))))
    return {"put_model_s": put_s, "first_call_s": first_s, "batched_step_s": batch_s,
            "env_steps_per_s": num_envs / batch_s, "qpos_finite": finite}


def bench_mjx(num_envs: int, steps: int, pair_limits) -> dict:
    """Per scene size and MJX broadphase limit (custom numeric max_geom_pairs; 0 = none)."""
    out = {}
    for n in SCENE_SIZES:
        scene = generate_scene(SceneConfig(objects=n, seed=0))
        for pairs in pair_limits:
            spec = build_spec(scene, visual_meshes=False)
            if pairs:
                spec.add_numeric(name="max_geom_pairs", data=[float(pairs)])
            m = spec.compile()
            c_s, ncon = c_step_time(m, C_STEPS)
            r = {"objects": n, "max_geom_pairs": pairs, "ngeom": int(m.ngeom),
                 "nbody": int(m.nbody), "ncon_c": ncon, "num_envs": num_envs,
                 "mjx_steps": steps, "c_steps": C_STEPS, "c_step_s": c_s}
            r.update(mjx_times(m, num_envs, steps))
            r["mjx_over_c_per_env_step"] = r["batched_step_s"] / (num_envs * c_s)
            console.log(f"mjx objects={n} max_geom_pairs={pairs}: first call "
                        f"{r['first_call_s']:.1f} s, step {1e3 * r['batched_step_s']:.1f} ms")
            out[f"{n}/{pairs}"] = r
    return out


def print_mjx(res: dict, num_envs: int) -> None:
    table = Table(title=f"MJX (vmap over {num_envs} envs) vs MuJoCo C, seed-0 scenes")
    for col in ("objects", "max_geom_pairs", "ngeom", "ncon (C)", "put_model s", "first call s",
                "batched step ms", "env-steps/s", "C step ms", "C steps/s", "MJX/C per env-step"):
        table.add_column(col, justify="right")
    for n, r in res.items():
        table.add_row(str(r["objects"]), str(r["max_geom_pairs"] or "none"), str(r["ngeom"]),
                      str(r["ncon_c"]), f"{r['put_model_s']:.3f}", f"{r['first_call_s']:.1f}",
                      f"{1e3 * r['batched_step_s']:.2f}",
                      f"{r['env_steps_per_s']:.1f}", f"{1e3 * r['c_step_s']:.3f}",
                      f"{1 / r['c_step_s']:.0f}", f"{r['mjx_over_c_per_env_step']:.1f}x")
    console.print(table)
    bad = [n for n, r in res.items() if not r["qpos_finite"]]
    if bad:
        console.print(f"[red]MJX state went non-finite for scenes with {bad} objects[/red]")


# --- main -------------------------------------------------------------------------------------

def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=3, help="seeds per scene size (default 3)")
    p.add_argument("--coacd-models", type=int, default=None,
                   help="time only the first N concave models (default all)")
    p.add_argument("--skip-coacd", action="store_true", help="skip the coacd benchmark")
    p.add_argument("--mjx-steps", type=int, default=50, help="batched MJX steps timed (default 50)")
    p.add_argument("--num-envs", type=int, default=2, help="MJX batch size (default 2)")
    p.add_argument("--max-geom-pairs", type=int, nargs="+", default=[0, 64],
                   help="MJX broadphase limits to compare, 0 = unlimited (default 0 64)")
    p.add_argument("--bank", type=int, default=40,
                   help="scenes in the scene-bank timing (0 = skip)")
    p.add_argument("--bank-objects", type=int, default=10, help="objects per bank scene")
    p.add_argument("--bank-workers", type=int, default=0, help="processes (0 = one per core)")
    p.add_argument("--json", default=None, metavar="PATH", help="also write the results as JSON")
    args = p.parse_args(argv)
    if args.bank < 0 or args.bank_objects < 1 or args.bank_workers < 0:
        p.error("--bank must be >= 0, --bank-objects >= 1, --bank-workers >= 0")
    if args.seeds < 1 or args.mjx_steps < 1 or args.num_envs < 1:
        p.error("--seeds, --mjx-steps and --num-envs must be at least 1")
    if args.coacd_models is not None and args.coacd_models < 0:
        p.error("--coacd-models must be >= 0")
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    disable_persistent_cache()
    results = {"args": vars(args), "environment": environment()}
    print_environment(results["environment"])

    warmup_s = warm_assets()
    results["asset_warmup_s"] = warmup_s
    results["scenes"] = bench_scenes(args.seeds)
    print_scenes(warmup_s, results["scenes"])
    if args.bank:
        results["bank"] = bench_bank(args.bank, args.bank_objects,
                                     args.bank_workers or os.cpu_count() or 1)
        print_bank(results["bank"])

    if not args.skip_coacd:
        results["coacd"] = bench_coacd(args.coacd_models)
        print_coacd(results["coacd"])

    results["mjx"] = bench_mjx(args.num_envs, args.mjx_steps, args.max_geom_pairs)
    print_mjx(results["mjx"], args.num_envs)

    if args.json:
        path = atomic_write_text(args.json, json.dumps(results, indent=2) + "\n")
        console.print(f"wrote {path}")
    return results


if __name__ == "__main__":
    main()
