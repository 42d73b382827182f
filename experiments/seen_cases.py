"""The G-RL difference of an evaluation split by whether a case's arrangement was trained on.

A policy trained before the training and case seeds were made disjoint
(``cases.TRAIN_SCENE_SEEDS``) trained on the arrangements of scene seeds ``--train-seeds LO HI``
at one object count (and level); a packaged case of that level whose manifest seed lies in that
range is then an arrangement the policy has seen. This prints, per group of cases (seen in
training, not seen), ``metrics.paired_difference`` of ``--method`` minus ``--baseline`` over
``--episodes`` (an ``eval`` episodes.csv), with the episode counts.

    python experiments/seen_cases.py --episodes runs/eval/episodes.csv --level moderate \
        --train-seeds 0 32 --train-objects 20 --heldout-seeds 32 40
"""

from __future__ import annotations

import argparse
import json
import pathlib

from apeg_mjx import reports
from apeg_mjx.cases import DEFAULT_CASES
from apeg_mjx.metrics import paired_difference, read_episodes

console = reports.console()


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", required=True, help="an eval episodes.csv")
    p.add_argument("--level", default="moderate", choices=("moderate", "severe"))
    p.add_argument("--cases", default=str(DEFAULT_CASES), help="the cases folder eval ran")
    p.add_argument("--train-seeds", type=int, nargs=2, required=True, metavar=("LO", "HI"),
                   help="scene seeds [LO, HI) of the policy's training bank")
    p.add_argument("--train-objects", type=int, required=True,
                   help="objects per scene of the training bank (other counts: never seen)")
    p.add_argument("--heldout-seeds", type=int, nargs=2, default=None, metavar=("LO", "HI"),
                   help="scene seeds of train's held-out arrangements (reported apart)")
    p.add_argument("--method", default="apeg")
    p.add_argument("--baseline", default="joint_confidence")
    args = p.parse_args(argv)
    manifest = json.loads((pathlib.Path(args.cases) / args.level / "manifest.json").read_text())
    seed_of = {i: c["seed"] for i, c in enumerate(manifest["cases"])}
    rows = [r for r in read_episodes(pathlib.Path(args.episodes), fields=None)
            if r["level"] == args.level]

    same_kind = manifest["objects"] == args.train_objects

    def group(seed):
        if not same_kind:
            return "never seen"
        if args.train_seeds[0] <= seed < args.train_seeds[1]:
            return "trained on"
        if args.heldout_seeds and args.heldout_seeds[0] <= seed < args.heldout_seeds[1]:
            return "train's held-out"
        return "never seen"

    groups = {}
    for r in rows:
        groups.setdefault(group(seed_of[int(r["case"])]), []).append(r)
    t = reports_table(f"{args.method} - {args.baseline}, {args.level}, by case seen in training")
    for name in ("trained on", "train's held-out", "never seen"):
        if name not in groups:
            continue
        cases = sorted({int(r["case"]) for r in groups[name]})
        d = paired_difference(groups[name], args.method, args.baseline, args.level)
        t.add_row(name, str(len(cases)), str(d["pairs"]), reports.fmt_difference(d["TSR"]),
                  reports.fmt_difference(d["GSR"]))
    d = paired_difference(rows, args.method, args.baseline, args.level)
    t.add_row("all", str(len(seed_of)), str(d["pairs"]), reports.fmt_difference(d["TSR"]),
              reports.fmt_difference(d["GSR"]))
    console.print(t)
    if not same_kind:
        console.print(f"the cases hold {manifest['objects']} objects, the training bank "
                      f"{args.train_objects}: none was trained on")


def reports_table(title):
    from rich.table import Table

    t = Table(title=title)
    for c in ("cases", "count", "paired episodes", "TSR difference [95 %]",
              "GSR difference [95 %]"):
        t.add_column(c, justify="right")
    return t


if __name__ == "__main__":
    main()
