"""Time to trace and lower the training programs (before XLA compiles them), per batch size.

Tracing MJX in Python is a large part of every program's build time, and it is paid again for
every batch size and on every fresh machine. The env's helpers are nested jits (see
``GraspEnv.__init__``), traced once and reused; Trainers that share one loop (``Trainer(loop=)``)
share those traces across batch sizes. ``--no-share`` builds every Trainer on its own loop,
which is what a sweep cost before the loop could be shared.

    python experiments/bench_trace.py --num-envs 2 4 --objects 3
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
from rich.table import Table

from apeg_mjx import reports
from apeg_mjx.io_utils import write_benchmark_json
from apeg_mjx.train import TRAIN, TrainConfig, Trainer

console = reports.console()


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--num-envs", type=int, nargs="+", default=[2, 4])
    p.add_argument("--objects", type=int, default=3)
    p.add_argument("--no-share", action="store_true",
                   help="a fresh loop (world, env, nested jits) for every batch size")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    if any(n < 1 for n in args.num_envs) or args.objects < 1:
        p.error("--num-envs and --objects must be >= 1")
    rows, first = [], None
    for n in args.num_envs:
        cfg = TrainConfig(num_envs=n, objects=args.objects, scenes=2, eval_scenes=1,
                          batch_size=8, replay_capacity=max(64, n), out="/dev/null")
        t0 = time.perf_counter()
        # (Without ``loop=``, this also runs at commits before Trainer took one.)
        tr = (Trainer(cfg) if args.no_share or first is None
              else Trainer(cfg, loop=first.loop))
        first = first or tr
        setup = time.perf_counter() - t0
        t0 = time.perf_counter()
        init = tr.init.trace(jax.random.PRNGKey(0)).lower()
        t_init = time.perf_counter() - t0
        t0 = time.perf_counter()
        tr.iterate.trace(init.out_info, jnp.int32(TRAIN)).lower()
        t_iter = time.perf_counter() - t0
        rows.append({"num_envs": n, "objects": args.objects, "shared": not args.no_share,
                     "setup_s": setup, "init_lower_s": t_init, "iterate_lower_s": t_iter})
        console.print(rows[-1])
        if args.json:
            write_benchmark_json(args.json, rows)
    t = Table(title=f"trace + lower, {jax.devices()[0].device_kind}, {args.objects} objects, "
                    f"{'one loop per size' if args.no_share else 'one shared loop'}")
    for col in ("envs", "set-up s", "init trace+lower s", "iterate trace+lower s"):
        t.add_column(col, justify="right")
    for r in rows:
        t.add_row(str(r["num_envs"]), f"{r['setup_s']:.1f}", f"{r['init_lower_s']:.1f}",
                  f"{r['iterate_lower_s']:.1f}")
    console.print(t)


if __name__ == "__main__":
    main()
