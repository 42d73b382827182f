"""What MJX-Warp's island sleeping does to grasps: trees awake, outcomes, speed.

The fixed clutter grasps of ``grasp_steps.py`` (the first ``--grasps`` of them, at a level's
cases), executed alone from their start states on ``c`` (the reference), on ``warp`` with every
tree awake, and on ``warp`` with sleeping at each ``--tolerances`` value. Per run: the rate of
outcomes (class and object lifted) equal to the reference's and to warp-awake's, successes,
grasp attempts/s after the compile, and the trees awake per simulated step (mean and the share
of the scene's trees; the arm never sleeps).

    python experiments/warp_sleep.py --level severe --grasps 512 --tolerances 1e-3 1e-2

Sleeping needs a CUDA device (``EnvConfig.sleep``); on a CPU the script stops with that error.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import jax
import numpy as np
from rich.table import Table

from apeg_mjx import reports
from apeg_mjx.cases import DEFAULT_CASES, LEVELS, load_cases
from apeg_mjx.env import EnvConfig
from apeg_mjx.io_utils import atomic_write_text

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from grasp_steps import fixed_grasps, run_setting  # noqa: E402

console = reports.console()


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--level", default="moderate", choices=sorted(LEVELS))
    p.add_argument("--grasps", type=int, default=16, help="fixed grasps run (the first ones)")
    p.add_argument("--per-case", type=int, default=40, help="fixed grasps per case (at most)")
    p.add_argument("--tolerances", type=float, nargs="+", default=[1e-3],
                   help="sleep tolerances tried (MuJoCo's default 1e-3)")
    p.add_argument("--threads", type=int, default=0, help="c backend threads (0 = all)")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    for tol in args.tolerances:  # a refused setting stops here, before any grasp is simulated
        EnvConfig(impl="warp", sleep=True, sleep_tolerance=tol)
    scenes = load_cases(DEFAULT_CASES / args.level)
    world, case, act, _ = fixed_grasps(scenes, args.per_case)
    n = min(args.grasps, len(case))
    case, act = case[:n], jax.tree.map(lambda x: np.asarray(x)[:n], act)
    console.print(f"{n} fixed grasps on the {args.level} cases; jax {jax.__version__} "
                  f"{jax.devices()}; {world.c_model.ntree} trees a scene")
    runs = [("c", None), ("warp", None)] + [("warp", t) for t in args.tolerances]
    rows = []
    for impl, tol in runs:
        log = []

        def setup(env, log=log):
            if impl == "warp":
                env.physics.awake_log = log

        kw = {"sleep": True, "sleep_tolerance": tol} if tol else {}
        r = run_setting(world, scenes, case, act, impl, 0.0, 1.0, args.threads, setup=setup,
                        **kw)
        awake = np.concatenate(log) if log else np.zeros(0)
        # without sleeping Warp leaves its awake counts at 0: every tree is stepped
        r.update(sleep_tolerance=tol, awake_mean=float(awake.mean()) if tol else None)
        rows.append(r)
        console.log({k: v for k, v in r.items() if k not in ("outcome", "grasped")})
        if args.json:
            atomic_write_text(args.json, json.dumps({"level": args.level, "grasps": n,
                                                     "rows": rows}, indent=1))
    key = lambda r: list(zip(r["outcome"], r["grasped"]))  # noqa: E731
    ntree = world.c_model.ntree
    t = Table(title=f"MJX-Warp island sleeping: {n} fixed {args.level} grasps")
    for c in ("impl", "sleep tolerance", "timestep s", "agree with c", "agree with warp awake",
              "successes", "grasps/s", "trees awake per step"):
        t.add_column(c, justify="right")
    for r in rows:
        agree = [np.mean([a == b for a, b in zip(key(r), key(ref))]) for ref in rows[:2]]
        o = np.asarray(r["outcome"])
        awake = "all (no sleeping)" if r["awake_mean"] is None else (
            f"{r['awake_mean']:.1f} of {ntree} ({r['awake_mean'] / ntree:.0%})")
        t.add_row(r["impl"], "-" if r["sleep_tolerance"] is None else f"{r['sleep_tolerance']:g}",
                  f"{r['dt']:.3f}", f"{agree[0]:.3f}", f"{agree[1]:.3f}",
                  str(int((o == 0).sum())), f"{r['grasps_per_s']:.2f}", awake)
    console.print(t)


if __name__ == "__main__":
    main()
