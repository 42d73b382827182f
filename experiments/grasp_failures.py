"""Why the evaluation's grasps fail: every executed grasp of its own cycles, classified.

Runs ``python -m apeg_mjx.eval``'s level programs (``LevelRunner`` / ``run_level``: the same
episodes, keys and stopping rule) on the committed cases with the ``c`` backend, which records
each grasp's simulated joint positions (``CPhysics.qpos_trace``); ``apeg_mjx.diagnosis``
classifies every executed grasp of an episode (up to the cycle its target is grasped): the
failure classes, the success classes, and successes that lifted a neighbour with or instead of
the aimed-at object. Prints a table per level (counts per class, per method), writes it to
``OUT/grasp_failures.md`` and the counts to ``OUT/grasp_failures.json``.

    python experiments/grasp_failures.py --levels moderate severe --rounds 1 --out runs/failures
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

from rich.table import Table

from apeg_mjx import reports
from apeg_mjx.cases import DEFAULT_CASES, LEVELS, load_cases
from apeg_mjx.diagnosis import COLUMNS, Breakdown, check_sums, grasp_success_rate
from apeg_mjx.io_utils import atomic_write_text
from apeg_mjx.methods import METHODS
from apeg_mjx.protocol import EvalConfig, LevelRunner, run_level

console = reports.console()


def markdown(level: str, counts: dict, objects: int, episodes: int) -> str:
    """The counts as a markdown table: a row per class, a column per method."""
    methods = list(counts)
    lines = [f"### {level} ({objects} objects, {episodes} episodes per method)", "",
             "| class | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    for k in COLUMNS:
        lines.append(f"| {k} | " + " | ".join(str(counts[m][k]) for m in methods) + " |")
    lines.append("| GSR | " + " | ".join(f"{grasp_success_rate(counts[m]):.3f}"
                                         for m in methods) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--levels", nargs="+", default=["moderate", "severe"], choices=tuple(LEVELS))
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=tuple(METHODS))
    p.add_argument("--rounds", type=int, default=1, help="protocol rounds (episode keys 0..)")
    p.add_argument("--cases", default=str(DEFAULT_CASES), help="folder of <level>/case_*.txt")
    p.add_argument("--threads", type=int, default=0, help="c backend threads (0 = all cores)")
    p.add_argument("--out", default="runs/grasp_failures")
    args = p.parse_args(argv)
    if not 1 <= args.rounds <= 100:
        p.error(f"--rounds {args.rounds}: allowed 1-100")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = EvalConfig(levels=tuple(args.levels), methods=tuple(args.methods), rounds=args.rounds,
                     cases=args.cases, impl="c", threads=args.threads, out=str(out))
    result, md = {}, []
    for level in args.levels:
        t0 = time.perf_counter()
        scenes = load_cases(pathlib.Path(args.cases) / level)
        runner = LevelRunner(scenes, cfg)
        bd = Breakdown(runner, cfg.methods)
        # every episode is recorded: the recorder's method index for every env of the batch
        rows = run_level(level, scenes, cfg, runner, set(), recorder=bd, log=console.log)
        check_sums(bd.counts)
        for m, c in bd.counts.items():  # the same grasps as eval's own episode metrics
            ours = (c["success"], c["executed"] + c["infeasible"])
            theirs = tuple(sum(int(r[k]) for r in rows if r["method"] == m)
                           for k in ("grasp_successes", "grasps"))
            if ours != theirs:
                raise RuntimeError(f"{level} {m}: classified (successes, grasps) {ours} but "
                                   f"eval's episodes count {theirs}")
        episodes = len(scenes) * args.rounds
        result[level] = {"objects": len(scenes[0].object_names), "episodes": episodes,
                         "seconds": time.perf_counter() - t0, "counts": bd.counts,
                         "grasps": bd.grasps}
        md.append(markdown(level, bd.counts, len(scenes[0].object_names), episodes))
        t = Table(title=f"Executed grasps by class, {level} ({episodes} episodes per method)")
        t.add_column("class")
        for m in bd.counts:
            t.add_column(m, justify="right")
        for k in COLUMNS:
            t.add_row(k, *(str(c[k]) for c in bd.counts.values()))
        t.add_row("GSR", *(f"{grasp_success_rate(c):.3f}" for c in bd.counts.values()))
        console.print(t)
        atomic_write_text(out / "grasp_failures.json", json.dumps(result, indent=1) + "\n")
        atomic_write_text(out / "grasp_failures.md", "\n".join(md))
    console.print(f"wrote {out}/grasp_failures.md and .json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
