"""Training throughput against batch size and device count: where one card saturates, and how
far sharding over several devices scales.

For each (devices, num_envs): the compiled training iteration (``Trainer.iterate``: every env's
grasp-observe cycle, replay insert, SAC updates) timed over ``--reps`` iterations after a first
one (timed apart: it is the warm-up iteration). All runs' programs are compiled first, ahead of
time and ``--compile-workers`` at a time, then executed one by one. Printed: env-steps/s (= grasp
cycles/s), its ratio to the first row's per-env rate scaled to the batch (1.0 = linear scaling),
and for several devices the scaling efficiency against one device at the same per-device batch.

    python experiments/bench_train.py --num-envs 2 4                      # CPU
    python experiments/bench_train.py --num-envs 64 256 1024 2048         # one GPU
    python experiments/bench_train.py --devices 1 2 4 --per-device 256    # several GPUs
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
from rich.table import Table

from apeg_mjx import reports
from apeg_mjx.aot import compile_concurrently, memory_gib
from apeg_mjx.io_utils import enable_jax_cache, write_benchmark_json
from apeg_mjx.sharding import make_mesh
from apeg_mjx.train import TRAIN, TrainConfig, Trainer

console = reports.console()


def make_trainer(num_envs: int, devices: int, objects: int, updates: int,
                 like: Trainer | None = None) -> Trainer:
    """``like``: a Trainer whose scenes and env this one shares (the sweep traces MJX once)."""
    cfg = TrainConfig(num_envs=num_envs, objects=objects, scenes=8, eval_scenes=1,
                      updates_per_iteration=updates, batch_size=max(32, num_envs),
                      replay_capacity=max(2048, 4 * num_envs), warmup_iterations=1,
                      out="/dev/null")
    return Trainer(cfg, mesh=make_mesh(devices), loop=like.loop if like else None)


def compile_trainers(trainers: dict, workers: int) -> dict:
    """``{run: compile seconds}``: every run's init and iterate compiled in one pool and put in
    place of its Trainer's jitted ones (``Trainer.compile_jobs`` / ``install``)."""
    jobs = {}
    for run, tr in trainers.items():
        jobs.update(tr.compile_jobs(heldout=False, tag=run))
    done = compile_concurrently(jobs, workers, console.log)
    return {run: sum(tr.install(done, tag=run).values()) for run, tr in trainers.items()}


def time_iterations(run, init, iterate, compile_s: float, reps: int, updates: int,
                    objects: int) -> dict:
    devices, num_envs = run
    mode = jnp.int32(TRAIN)
    carry = jax.block_until_ready(init(jax.random.PRNGKey(0)))
    t0 = time.perf_counter()
    carry, m, _ = jax.block_until_ready(iterate(carry, mode))
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(reps):
        carry, m, _ = iterate(carry, mode)
    jax.block_until_ready(carry)
    sec = (time.perf_counter() - t0) / reps
    mem = memory_gib(iterate) or {}  # iterate is the compiled program (Trainer.install)
    return {"devices": devices, "num_envs": num_envs, "objects": objects,
            "iterate_peak_gib": mem.get("peak"), "iterate_donated_gib": mem.get("donated"),
            "updates_per_iteration": updates, "compile_s": compile_s,
            "first_iteration_s": first, "iteration_s": sec, "env_steps_per_s": num_envs / sec,
            "grasp_successes": int(m["grasp_successes"]), "grasps": int(m["grasps"])}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--num-envs", type=int, nargs="+", default=[2, 4],
                   help="total envs per run (one device); ignored with --per-device")
    p.add_argument("--devices", type=int, nargs="+", default=[1])
    p.add_argument("--per-device", type=int, default=0,
                   help="envs per device: runs devices x per-device envs for each --devices")
    p.add_argument("--objects", type=int, default=6)
    p.add_argument("--updates", type=int, default=2, help="SAC updates per iteration")
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--compile-workers", type=int, default=1,
                   help="programs compiled at once (XLA frees the GIL; use the host's cores on "
                        "a GPU machine); 1 gives plain cold compile times")
    p.add_argument("--jax-cache", action="store_true",
                   help="use JAX's persistent compilation cache (apeg_mjx.io_utils): a second "
                        "call on the same machine skips the XLA compiles, and its compile "
                        "column then shows cache loads")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    if args.jax_cache:
        enable_jax_cache()
    if any(n < 1 for n in args.num_envs + args.devices) or args.per_device < 0:
        p.error("--num-envs, --devices must be >= 1 and --per-device >= 0")
    if args.reps < 1 or args.compile_workers < 1:
        p.error("--reps and --compile-workers must be >= 1")
    if max(args.devices) > jax.device_count():
        p.error(f"--devices {max(args.devices)}: only {jax.device_count()} devices visible")
    runs = ([(d, d * args.per_device) for d in args.devices] if args.per_device
            else [(args.devices[0], n) for n in args.num_envs])
    trainers = {}
    for d, n in runs:
        first = next(iter(trainers.values()), None)
        trainers[d, n] = make_trainer(n, d, args.objects, args.updates, like=first)
        console.log(f"set up {n} envs on {d} devices")
    compile_s = compile_trainers(trainers, args.compile_workers)
    rows = []
    for run in runs:  # executed one at a time: the timings do not share the device
        tr = trainers[run]
        rows.append(time_iterations(run, tr.init, tr.iterate, compile_s[run], args.reps,
                                    args.updates, args.objects))
        console.print(rows[-1])
        if args.json:  # after every run, so a run cut short keeps what it measured
            write_benchmark_json(args.json, rows)
    base = rows[0]
    t = Table(title=f"train iteration throughput, {jax.devices()[0].device_kind}, "
                    f"{args.objects} objects, {args.updates} updates/iteration")
    for col in ("devices", "envs", "compile s", "first iteration s", "iteration s", "env-steps/s",
                "vs linear from row 1", "scaling efficiency", "peak GiB (donated)"):
        t.add_column(col, justify="right")
    for r in rows:
        linear = base["env_steps_per_s"] * r["num_envs"] / base["num_envs"]
        eff = (r["env_steps_per_s"] / (base["env_steps_per_s"] * r["devices"] / base["devices"])
               if args.per_device else float("nan"))
        t.add_row(str(r["devices"]), str(r["num_envs"]), f"{r['compile_s']:.1f}",
                  f"{r['first_iteration_s']:.1f}",
                  f"{r['iteration_s']:.2f}", f"{r['env_steps_per_s']:.1f}",
                  f"{r['env_steps_per_s'] / linear:.2f}", f"{eff:.2f}",
                  "-" if r["iterate_peak_gib"] is None
                  else f"{r['iterate_peak_gib']:.2f} ({r['iterate_donated_gib']:.2f})")
    console.print(t)


if __name__ == "__main__":
    main()
