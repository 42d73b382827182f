"""After a failed grasp: do the next decision's candidates near the failed one fail again?

Eval's apeg episodes on the packaged cases of a level run one cycle as eval runs them
(``grasp_headroom.later_states``); at the second decision of the episodes whose first attempt
failed, each candidate's distance (m) to the failed grasp's position and the angle (degrees)
between their approach axes, against its outcome from a ``grasp_headroom.py --decision 2``
record of the same starts (``--outcomes``): the lift rate by distance band and the ranking AUC
of distance, angle and the generator's confidence (``grasp_headroom.ranking_auc``; > 0.5: the
farther / more turned candidate lifts more often). Says whether avoiding a failed spot would
help the re-grasp.

    python experiments/regrasp_distance.py --rounds 10 --outcomes runs/hr_d2/grasp_headroom.json \\
        --policy experiments/results/train_cpu_16env_30obj_severe_finetune_51/policy.msgpack
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np
from rich.table import Table

from apeg_mjx import reports
from apeg_mjx.env import FAILURE, SUCCESS
from apeg_mjx.io_utils import atomic_write_text

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from grasp_headroom import (  # noqa: E402
    choices,
    later_states,
    level_setup,
    ranking_auc,
    read_record,
    recorded_outcomes,
)

console = reports.console()
BANDS = (0.0, 0.01, 0.02, 0.04, 0.08, np.inf)  # m


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--level", default="moderate", choices=("moderate", "severe"))
    p.add_argument("--rounds", type=int, default=10)
    p.add_argument("--policy", default="shipped", help="apeg's policy.msgpack or 'shipped'")
    p.add_argument("--outcomes", required=True,
                   help="grasp_headroom.json of --decision 2 after apeg, same rounds and policy")
    p.add_argument("--seed", type=int, default=0, help="eval's noise seed")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    record = read_record(args.outcomes, [args.level])[args.level]
    if record.get("decision", 1) != 2 or record.get("after_method", "apeg") != "apeg":
        raise SystemExit(f"--outcomes {args.outcomes}: not a --decision 2 record after apeg")
    runner, actor, (rnd1, case1, prop1), _, _ = level_setup(args.level, args.rounds,
                                                            args.policy, args.seed)
    first, _, _ = choices(runner, actor, prop1)  # apeg's first grasp at each start
    at = {(int(r), int(c)): i for i, (r, c) in enumerate(zip(rnd1, case1))}
    rnd, case, prop, st = later_states(runner, actor, args.rounds, args.seed, 2, "apeg")
    state, cand, outcome, _ = recorded_outcomes(args.level, record, prop)
    mask = np.asarray(prop.mask)
    out = np.full(mask.shape, -1)
    out[state, cand] = outcome
    j = np.array([at[(int(r), int(c))] for r, c in zip(rnd, case)])
    i1 = np.arange(len(first))
    pos1, axis1 = np.asarray(prop1.pos)[i1, first][j], np.asarray(prop1.rot)[i1, first][j][..., 2]
    dist = np.linalg.norm(np.asarray(prop.pos) - pos1[:, None], axis=-1)
    cos = np.abs(np.einsum("nkd,nd->nk", np.asarray(prop.rot)[..., 2], axis1))
    angle = np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))
    failed = np.asarray(st.info["outcome"]) == FAILURE
    valid, lift = (out >= 0) & failed[:, None], out == SUCCESS
    bands = []
    for lo, hi in zip(BANDS[:-1], BANDS[1:]):
        m = valid & (dist >= lo) & (dist < hi)
        bands.append({"from_m": lo, "to_m": float(hi), "candidates": int(m.sum()),
                      "lift": float(lift[m].mean()) if m.any() else float("nan")})
    auc = {"distance": ranking_auc(dist, lift, valid), "angle": ranking_auc(angle, lift, valid),
           "confidence": ranking_auc(np.asarray(prop.score), lift, valid)}
    t = Table(title=f"{args.level}: second-decision candidates after a failed first "
                            f"grasp ({int(failed.sum())} states), by distance to it")
    for c in ("distance, m", "candidates", "lift"):
        t.add_column(c, justify="right")
    for b in bands:
        t.add_row(f"{b['from_m']:g}-{b['to_m']:g}", str(b["candidates"]), f"{b['lift']:.3f}")
    console.print(t)
    console.print(f"ranking AUC (lift): distance {auc['distance']:.2f}, approach-axis angle "
                  f"{auc['angle']:.2f}, confidence {auc['confidence']:.2f} (0.5 = chance)")
    if args.json:
        atomic_write_text(args.json, json.dumps({"level": args.level, "rounds": args.rounds,
                                                 "states": int(failed.sum()), "bands": bands,
                                                 "auc": auc}, indent=1))


if __name__ == "__main__":
    main()
