"""Grasp attempts/s and grasp-observe cycles/s of the env's physics backends, side by side.

On the committed evaluation cases (moderate: 20 objects, severe: 30), B envs each executing one
of ``grasp_steps.fixed_grasps`` (the generator's most confident candidates of every case at its
start view, the confidence pick first; repeated where B is larger than their count):

- grasp: ``vmap(env.step)`` (IK, kinematic moves with collision checks, approach, close, lift,
  hold, the move to the next view and its image) -> grasp attempts/s;
- cycle: that grasp, then ``loop.propose_envs`` on its states (perception, next best view,
  candidates), two programs called in turn as the loop does -> cycles/s;

for ``c`` (MuJoCo C, ``mujoco.batch.Batch``) at 1 thread and at every core (awake, and with
island sleeping at ``--c-sleep``), and for ``jax`` (MJX) or ``warp`` (MJX-Warp, awake and with
island sleeping) at the batch sizes given; with
compile seconds, the share of a cycle spent in MuJoCo C (host), the outcome counts (success /
failure / infeasible / no grasp) and the rate of outcomes (class and object lifted) equal to the
largest awake ``c`` row's on the same grasps. The
reference column is ``mj_step`` on one thread of this host on the same model.

Rows already in ``--json`` (same level, backend, threads and batch) are kept and not rerun, so
a long sweep continues over several calls. ``--compile-only`` compiles each row's three programs
and times nothing: run in the background with JAX's persistent cache
(``JAX_COMPILATION_CACHE_DIR``), it lets a later call time a program whose compilation outlasts
one call (MJX-JAX's grasp step on a GPU host). ``--merge FILE ...`` adds the rows of other
runs' json files (say, MJX-JAX's rows timed by a background process on the same host while
this one ran others) that ``--json`` lacks, and the table shows them all.

    python experiments/bench_backends.py                         # CPU: c at batch 8, jax at 2
    python experiments/bench_backends.py --levels moderate severe --c 1:32 16:1024 \
        --jax-batch 256 --warp-batch 256 --warp-sleep 0.03       # a 16-core GPU host
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import sys
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from rich.table import Table

from apeg_mjx import reports
from apeg_mjx.cases import DEFAULT_CASES
from apeg_mjx.env import EnvConfig
from apeg_mjx.io_utils import atomic_write_text
from apeg_mjx.loop import ClosedLoop
from apeg_mjx.physics import default_threads
from apeg_mjx.world import initial_qpos

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from grasp_steps import fixed_grasps  # noqa: E402

console = reports.console()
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


def time_backend(world, scenes, grasps, impl: str, threads: int, B: int, reps: int,
                 sleep_tolerance: float = 0.0, compile_only: bool = False) -> dict:
    """One row: ``impl`` at batch ``B``; with island sleeping where ``sleep_tolerance`` > 0.
    ``compile_only``: the three programs' compile seconds alone (reset runs, nothing else)."""
    case, act = grasps
    pick = np.arange(B) % len(case)
    case_b = jnp.asarray(case[pick])
    act_b = jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[pick]), act)
    sleep = {"sleep": True, "sleep_tolerance": sleep_tolerance} if sleep_tolerance else {}
    loop = ClosedLoop.build(world, scenes, EnvConfig(impl=impl, threads=threads, warp_envs=B,
                                                     **sleep))
    env = loop.env
    keys = jax.random.split(jax.random.PRNGKey(0), B)
    f_reset, reset_s = compiled(jax.jit(jax.vmap(env.reset_to)), keys, case_b)
    st = jax.block_until_ready(f_reset(keys, case_b))
    if compile_only:
        _, grasp_s = compiled(jax.jit(jax.vmap(env.step)), st, act_b)
        out_shape = jax.eval_shape(jax.vmap(env.step), st, act_b)
        _, prop_s = compiled(jax.jit(loop.propose_envs), out_shape, keys)
        return {"impl": env.impl, "batch": B, "device": str(jax.devices()[0].device_kind),
                "compile_s": {"reset": reset_s, "grasp": grasp_s, "propose": prop_s}}
    f_grasp, grasp_s = compiled(jax.jit(jax.vmap(env.step)), st, act_b)
    t0 = time.perf_counter()
    out = jax.block_until_ready(f_grasp(st, act_b))  # c: creates the Batch; warp: its graphs
    # MJX-JAX's compiled program has no first-run cost, and one of its grasps at 20 objects
    # takes minutes on a GPU: its first run is its first timed repetition.
    first = [time.perf_counter() - t0] if env.impl == "jax" else []
    f_prop, prop_s = compiled(jax.jit(loop.propose_envs), out, keys)
    jax.block_until_ready(f_prop(out, keys))
    h0 = getattr(env.physics, "host_seconds", None)
    s0 = getattr(env.physics, "host_steps", None)
    t0 = time.perf_counter()
    for _ in range(reps - len(first)):
        jax.block_until_ready(f_grasp(st, act_b))
    grasp_t = (time.perf_counter() - t0 + sum(first)) / reps
    host_t = (env.physics.host_seconds - h0) / reps if h0 is not None else None
    steps = (env.physics.host_steps - s0) / reps if s0 is not None else None
    t0 = time.perf_counter()
    for _ in range(reps):
        jax.block_until_ready(f_prop(out, keys))
    prop_t = (time.perf_counter() - t0) / reps
    outcome = np.asarray(out.info["outcome"])
    return {"impl": env.impl, "threads": threads if env.impl == "c" else None, "batch": B,
            "sleep_tolerance": sleep_tolerance,
            "device": str(jax.devices()[0].device_kind), "cpu_cores": os.cpu_count(),
            "compile_s": reset_s + grasp_s + prop_s, "grasps_per_s": B / grasp_t,
            "cycles_per_s": B / (grasp_t + prop_t),
            "host_share": None if host_t is None else host_t / (grasp_t + prop_t),
            # c: physics steps per grasp (the executed grasps' approach to hold, release and
            # settling) and steps/s per thread over the grasp step's wall time
            "steps_per_grasp": None if steps is None else steps / B,
            "steps_per_s_thread": None if steps is None else steps / (grasp_t * threads),
            "outcomes": np.bincount(outcome, minlength=4).tolist(),
            # every env's: env i ran fixed grasp i % len(case)
            "outcome": outcome.tolist(),
            "grasped": np.asarray(out.info["grasped"]).tolist(),
            "ref_steps_per_s": mj_step_rate(world, initial_qpos(world))}


def _results(row: dict) -> list[tuple[int, int]]:
    """(outcome class, lifted object) of each env of ``row``; env i ran fixed grasp i % n."""
    return list(zip(row["outcome"], row["grasped"]))


def agreement(row: dict, ref: dict) -> tuple[float, int]:
    """Share of ``row``'s envs whose outcome class and lifted object equal ``ref``'s on the same
    fixed grasp (``ref``'s first run of it: MuJoCo C is bit-identical over copies), and how many
    envs that is: every copy of a repeated grasp counts, so batches above the grasp count give
    the agreement with a resolution of 1 / batch."""
    n = row["fixed_grasps"]
    got, want = _results(row), _results(ref)[:n]
    pairs = [(g, want[i % n]) for i, g in enumerate(got) if i % n < len(want)]
    return float(np.mean([g == w for g, w in pairs])), len(pairs)


def copies_consistent(row: dict) -> float | None:
    """Share of the fixed grasps whose copies in ``row`` all have the same outcome class and
    lifted object (None where no grasp ran twice): below 1 where the backend's runs of one
    grasp differ (MuJoCo Warp's GPU contacts come in run-to-run order)."""
    n, got = row["fixed_grasps"], _results(row)
    if len(got) <= n:
        return None
    return float(np.mean([len(set(got[j::n])) == 1 for j in range(n)]))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--levels", nargs="+", default=["moderate"], choices=sorted(CASES))
    p.add_argument("--c", nargs="*", default=["1:8", "0:8"], metavar="THREADS:BATCH",
                   help="c backend runs, threads (0 = every core) and batch size each")
    p.add_argument("--jax-batch", type=int, nargs="*", default=[2],
                   help="MJX batch sizes (none: no MJX rows)")
    p.add_argument("--warp-batch", type=int, nargs="*", default=[],
                   help="MJX-Warp batch sizes (where warp imports)")
    p.add_argument("--warp-sleep", type=float, nargs="*", default=[], metavar="TOLERANCE",
                   help="also each warp batch with island sleeping at these sleep tolerances")
    p.add_argument("--warp-sleep-only", action="store_true",
                   help="warp rows only at the --warp-sleep tolerances (no awake warp row)")
    p.add_argument("--c-sleep", type=float, nargs="*", default=[], metavar="TOLERANCE",
                   help="also each c run with island sleeping at these sleep tolerances")
    p.add_argument("--per-case", type=int, default=40, help="fixed grasps per case (at most)")
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--json", default=None)
    p.add_argument("--merge", nargs="*", default=[], metavar="FILE",
                   help="add the rows of these json files that --json lacks (missing ones: none)")
    p.add_argument("--compile-only", action="store_true",
                   help="compile each row's programs (into the persistent cache), time nothing")
    args = p.parse_args(argv)
    if args.warp_sleep_only and not args.warp_sleep:
        p.error("--warp-sleep-only needs --warp-sleep TOLERANCE ...")
    from apeg_mjx.cases import load_cases

    console.print(f"jax {jax.__version__} {jax.devices()}, mujoco {mujoco.__version__}, "
                  f"{default_threads()} CPU threads, {platform.platform()}")
    rows = []
    if args.json and os.path.exists(args.json):
        with open(args.json) as f:
            rows = json.load(f)["rows"]
    key = lambda r: (r["level"], r["impl"], r["threads"], r["batch"],  # noqa: E731
                     r.get("sleep_tolerance", 0.0))
    for path in args.merge:  # a background run's file appears once its first row is done
        if os.path.exists(path):
            with open(path) as f:
                have = {key(q) for q in rows}
                rows += [q for q in json.load(f)["rows"] if key(q) not in have]
    if args.json and args.merge:
        atomic_write_text(args.json, json.dumps({"rows": rows}, indent=1))
    for level in args.levels:
        runs = [("c", int(t) or default_threads(), int(B), tol)
                for t, B in (r.split(":") for r in args.c) for tol in [0.0, *args.c_sleep]]
        runs += [("jax", None, B, 0.0) for B in args.jax_batch]
        warp_tols = args.warp_sleep if args.warp_sleep_only else [0.0, *args.warp_sleep]
        runs += [("warp", None, B, tol) for B in args.warp_batch for tol in warp_tols]
        runs = [r for r in runs if (level, *r) not in {key(q) for q in rows}]
        if not runs:
            continue
        scenes = load_cases(CASES[level])
        world, case, act, _ = fixed_grasps(scenes, args.per_case)
        console.print(f"{level}: {len(case)} fixed grasps on {len(scenes)} cases")
        for impl, threads, B, tol in runs:
            if args.compile_only:
                console.log({"level": level, **time_backend(
                    world, scenes, (case, act), impl, threads or 1, B, 0, tol, compile_only=True)})
                continue
            r = {"level": level, "objects": len(scenes[0].object_names), "fixed_grasps": len(case)}
            try:
                r.update(time_backend(world, scenes, (case, act), impl, threads or 1, B,
                                      args.reps, tol))
            except Exception as e:  # a row that does not fit the device is a result; go on
                if "RESOURCE_EXHAUSTED" not in str(e) and "out of memory" not in str(e).lower():
                    raise
                r.update(impl=impl, threads=threads if impl == "c" else None, batch=B,
                         sleep_tolerance=tol, device=str(jax.devices()[0].device_kind),
                         error="out of memory: " + str(e).splitlines()[0][:300])
            console.log({k: v for k, v in r.items() if k not in ("outcome", "grasped")})
            rows.append(r)
            if args.json:
                atomic_write_text(args.json, json.dumps({"rows": rows}, indent=1))
    if args.compile_only:
        return
    t = Table(title="Grasp physics backends: grasp attempts/s and grasp-observe cycles/s")
    for c in ("level", "objects", "device", "impl", "threads", "batch", "compile s", "grasps/s",
              "cycles/s", "cycles/s vs jax best", "C share of cycle", "S/F/I/N",
              "agree with c ref", "copies equal", "steps/grasp", "steps/s/thread",
              "mj_step/s (1 thread)"):
        t.add_column(c, justify="right")
    for r in rows:
        tol = r.get("sleep_tolerance", 0.0)
        name = r["impl"] + (f", sleep {tol:g}" if tol else "")
        if "error" in r:
            t.add_row(r["level"], str(r["objects"]), r["device"], name, str(r["threads"] or "-"),
                      str(r["batch"]), r["error"][:60])
            continue
        same = [q for q in rows if q["level"] == r["level"] and "error" not in q]
        jax_best = max([q["cycles_per_s"] for q in same if q["impl"] == "jax"] or [float("nan")])
        ref = max([q for q in same if q["impl"] == "c" and not q.get("sleep_tolerance")],
                  key=lambda q: q["batch"], default=None)
        t.add_row(r["level"], str(r["objects"]), r.get("device", "?"), name,
                  str(r["threads"] or "-"), str(r["batch"]), f"{r['compile_s']:.1f}",
                  f"{r['grasps_per_s']:.2f}", f"{r['cycles_per_s']:.2f}",
                  f"{r['cycles_per_s'] / jax_best:.1f}",
                  "-" if r["host_share"] is None else f"{r['host_share']:.2f}",
                  "/".join(map(str, r["outcomes"])),
                  "-" if ref is None else "{:.3f} of {}".format(*agreement(r, ref)),
                  "-" if copies_consistent(r) is None else f"{copies_consistent(r):.3f}",
                  "-" if r.get("steps_per_grasp") is None else f"{r['steps_per_grasp']:.0f}",
                  "-" if r.get("steps_per_s_thread") is None else f"{r['steps_per_s_thread']:.0f}",
                  f"{r['ref_steps_per_s']:.0f}")
    console.print(t)

if __name__ == "__main__":
    main()
