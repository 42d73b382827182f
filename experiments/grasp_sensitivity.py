"""How much of a grasp's outcome any critic can know: every candidate of the headroom record
executed again with its position moved by a few millimetres, and the outcomes compared.

The policy sees the scene through a noisy depth camera (about 1 mm at the start view's range);
its candidates' positions are uncertain by about that much. If a grasp's outcome changes when
the gripper lands ``s`` mm away, no critic working from such observations can rank candidates
by outcome better than the unmoved outcome predicts the moved one. Per level and ``--shift``:

- ``equal``: the share of grasps whose outcome (lifted / failed / infeasible) is the record's;
- ``lift kept`` / ``fail kept``: of the grasps that lifted (failed), the share that still do;
- ``ceiling AUC``: the within-start ranking AUC (as ``grasp_headroom.py`` computes it) of the
  unmoved outcome as a predictor of the moved one, the best a critic with exact knowledge of
  the unmoved outcome gets against this pose error (the policy's and confidence's AUC beside);
- ``oracle kept``: the oracle's first grasp (a target-lifting candidate where one exists, else
  a lifting one) moved: its target-lifted / lifted rate, against the unmoved oracle's.

Each grasp moves by exactly ``s`` mm in a random direction perpendicular to its approach axis
(fixed seed; the same directions for every shift). Reads ``grasp_headroom.json``, recomputes
the same starts (raises if the candidates differ from the record's), writes
``OUT/grasp_sensitivity.json`` and ``.md``.

    python experiments/grasp_sensitivity.py --headroom runs/hr10/grasp_headroom.json \\
        --shift 2 5 --out runs/sensitivity
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np
from rich.table import Table

from apeg_mjx import reports
from apeg_mjx.cases import DEFAULT_CASES, load_cases
from apeg_mjx.env import SUCCESS
from apeg_mjx.io_utils import atomic_write_text
from apeg_mjx.protocol import EvalConfig, LevelRunner

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from grasp_headroom import execute_all, ranking_auc, read_record, start_states  # noqa: E402

console = reports.console()


def sideways(rot, rng) -> np.ndarray:
    """(G, 3) unit vectors perpendicular to each grasp's approach axis (``rot[:, :, 2]``)."""
    approach = rot[:, :, 2]
    v = rng.normal(size=approach.shape)
    v -= np.sum(v * approach, -1, keepdims=True) * approach
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def oracle_pick(target, lift, valid):
    """Per start (N,): a target-lifting candidate where one exists, else a lifting one, else
    the first valid one."""
    key = np.where(valid, 2 * target + lift, -1)
    return np.argmax(key, 1)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--headroom", required=True, help="grasp_headroom.py's JSON")
    p.add_argument("--levels", nargs="+", default=["moderate", "severe"])
    p.add_argument("--shift", type=float, nargs="+", default=[2.0, 5.0], metavar="MM")
    p.add_argument("--seed", type=int, default=0, help="eval's noise seed the record was made with")
    p.add_argument("--out", default="runs/grasp_sensitivity")
    args = p.parse_args(argv)
    bad = [s for s in args.shift if not 0 < s <= 50]
    if bad:
        raise SystemExit(f"--shift {bad}: each must be in (0, 50] mm")
    record = read_record(args.headroom, args.levels)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results, md = {}, []
    for level in args.levels:
        rec = record[level]
        g = rec["grasps"]
        rounds = max(g["round"]) + 1
        runner = LevelRunner(load_cases(DEFAULT_CASES / level),
                             EvalConfig(levels=(level,), methods=("apeg",), rounds=rounds,
                                        impl="c", seed=args.seed))
        _, case, prop = start_states(runner, rounds, args.seed)
        mask = np.asarray(prop.mask)
        state, cand = np.nonzero(mask)
        if not (np.array_equal(state, g["state"]) and np.array_equal(cand, g["candidate"])):
            raise RuntimeError(f"{level}: the recomputed starts' candidates differ from "
                               f"{args.headroom}'s (another commit or seed made the record)")
        base = np.asarray(g["outcome"])
        base_lift, base_hit = base == SUCCESS, np.asarray(g["target"], bool)
        direction = sideways(np.asarray(prop.rot)[state, cand], np.random.default_rng(0))
        N, K = mask.shape

        def grid(v):
            a = np.zeros((N, K), bool)
            a[state, cand] = v
            return a

        lift0, hit0 = grid(base_lift), grid(base_hit)
        has = mask.any(1)
        rows_ = np.nonzero(has)[0]
        orc = oracle_pick(hit0, lift0, mask)[rows_]
        res = {"grasps": len(base), "starts": int(has.sum()),
               "policy_auc": rec["ranking_auc"]["policy_lift"],
               "confidence_auc": rec["ranking_auc"]["confidence_lift"],
               "oracle": {"target": float(hit0[rows_, orc].mean()),
                          "lift": float(lift0[rows_, orc].mean())}, "shifts": []}
        for mm in args.shift:
            t0 = time.perf_counter()
            _, _, moved, moved_hit = execute_all(runner, case, prop, direction * mm / 1000)
            lift1, hit1 = grid(moved == SUCCESS), grid(moved_hit)
            row = {"shift_mm": mm, "equal": float((moved == base).mean()),
                   "lift_kept": float((moved[base_lift] == SUCCESS).mean()),
                   "fail_kept": float((moved[base != SUCCESS] != SUCCESS).mean()),
                   "ceiling_auc": ranking_auc(lift0.astype(float), lift1, mask),
                   "oracle_moved": {"target": float(hit1[rows_, orc].mean()),
                                    "lift": float(lift1[rows_, orc].mean())},
                   "lifted": float((moved == SUCCESS).mean()),
                   "seconds": time.perf_counter() - t0}
            res["shifts"].append(row)
            console.log(f"{level} {mm:g} mm: equal {row['equal']:.3f} ({row['seconds']:.0f} s)")
            results[level] = res
            atomic_write_text(out / "grasp_sensitivity.json",
                              json.dumps(results, indent=1, default=float) + "\n")
        t = Table(title=f"{level}: {res['grasps']} grasps of {res['starts']} starts moved "
                        "sideways")
        cols = ("shift mm", "equal outcome", "lift kept", "fail kept", "lifted",
                "ceiling AUC", "oracle moved: target", "oracle moved: lift")
        for c in cols:
            t.add_column(c, justify="right")
        lines = []
        for r in res["shifts"]:
            cells = (f"{r['shift_mm']:g}", f"{r['equal']:.3f}", f"{r['lift_kept']:.3f}",
                     f"{r['fail_kept']:.3f}", f"{r['lifted']:.3f}", f"{r['ceiling_auc']:.3f}",
                     f"{r['oracle_moved']['target']:.3f}", f"{r['oracle_moved']['lift']:.3f}")
            t.add_row(*cells)
            lines.append("| " + " | ".join(cells) + " |")
        t.caption = (f"unmoved: lifted {base_lift.mean():.3f}; oracle target "
                     f"{res['oracle']['target']:.3f}, lift {res['oracle']['lift']:.3f}; "
                     f"ranking AUC (lift) of the policy {res['policy_auc']:.3f}, the confidence "
                     f"{res['confidence_auc']:.3f}")
        console.print(t)
        md += [f"## {level}", "", t.caption, "", "| " + " | ".join(cols) + " |",
               "|" + "---|" * len(cols), *lines, ""]
    atomic_write_text(out / "grasp_sensitivity.md", "\n".join(md) + "\n")


if __name__ == "__main__":
    main()
