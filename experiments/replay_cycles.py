"""The evaluation's own episodes, cycle by cycle: which candidate each picks, and its outcome.

The level's ``LevelRunner`` (the same start and cycle programs as ``python -m apeg_mjx.eval``),
one round of one method on chosen case files, the episode keys as the evaluation makes them, so
an episode replays as it ran in the protocol (on the same kind of device: float32 results
differ between a CPU and a GPU, and so can the episodes). Per cycle and case: the picked
candidate's index, position (world, m) and confidence, the number of valid candidates, and the
env's outcome. Episodes are not stopped at their target here.

    python experiments/replay_cycles.py --level moderate --cases 4 5 --method scan6 --cycles 8
"""

from __future__ import annotations

import argparse
import pathlib
import time

import jax
import numpy as np

from apeg_mjx import reports
from apeg_mjx.cases import DEFAULT_CASES, LEVELS, load_cases
from apeg_mjx.env import OUTCOME_NAMES
from apeg_mjx.methods import METHODS
from apeg_mjx.protocol import EvalConfig, LevelRunner, episode_ids
from apeg_mjx.sharding import put

console = reports.console()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--level", default="moderate", choices=tuple(LEVELS))
    p.add_argument("--case-dir", default=str(DEFAULT_CASES))
    p.add_argument("--cases", type=int, nargs="+", default=[0], help="case indices of the level")
    p.add_argument("--method", default="scan6", choices=tuple(METHODS))
    p.add_argument("--round", type=int, default=0, help="the protocol round (episode keys)")
    p.add_argument("--cycles", type=int, default=3)
    p.add_argument("--policy", default="", help="actor file for apeg ('' = confidence pick)")
    args = p.parse_args(argv)
    scenes = load_cases(pathlib.Path(args.case_dir) / args.level)
    bad = [c for c in args.cases if not 0 <= c < len(scenes)]
    if bad:
        p.error(f"--cases {bad}: the {args.level} level has cases 0-{len(scenes) - 1}")
    if args.cycles < 1:
        p.error(f"--cycles {args.cycles}: at least 1")
    cfg = EvalConfig(policy=args.policy)
    runner = LevelRunner(scenes, cfg)
    n, m = len(args.cases), args.method
    ids = episode_ids(np.full(n, args.round), args.cases, len(scenes))
    nbv, use_policy, scan, cases, ids = put((
        np.full(n, METHODS[m][0], np.int32), np.full(n, METHODS[m][1] == "policy"),
        np.full(n, METHODS[m][2]), np.asarray(args.cases, np.int32), ids), runner.batch_sharding)
    console.print(f"jax {jax.__version__} {jax.devices()}, matmul precision "
                  f"{jax.config.jax_default_matmul_precision}")
    rng = jax.random.PRNGKey(cfg.seed)
    t0 = time.perf_counter()
    st, prop = runner.start(rng, ids, cases, nbv, scan)
    runner.prepare(st, prop)
    console.print(f"start: {time.perf_counter() - t0:.1f} s (with compile)")
    for k in range(args.cycles):
        score, mask = np.asarray(prop.score), np.asarray(prop.mask)
        pos = np.asarray(prop.pos)
        st, prop, a = runner.cycle(runner.actor, st, prop, jax.random.fold_in(rng, k + 1),
                                   ids, nbv, use_policy, scan)
        outcome, a = np.asarray(st.info["outcome"]), np.asarray(a)
        for e, c in enumerate(args.cases):
            j = int(a[e])
            console.print(f"cycle {k} case {c}: pick {j} at {np.round(pos[e, j], 4).tolist()} "
                          f"confidence {score[e, j]:.4f}, {int(mask[e].sum())} valid -> "
                          f"{OUTCOME_NAMES[int(outcome[e])]}")
        console.print(f"  {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
