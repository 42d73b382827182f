"""How still the scene is when the camera looks again: object speeds at a later decision.

Eval's ``--method`` episodes on the packaged cases of a level run ``--decision`` - 1 cycles as
eval runs them (``grasp_headroom.later_states``; episodes that lifted the target are left out);
at that state (after the env's release phase and the move to the next view) this prints, per
episode, the fastest object's linear (m/s) and angular (rad/s) speed, and the share of
episodes with an object faster than each of ``--thresholds`` m/s.

    python experiments/settle_speeds.py --rounds 1 --method joint_confidence
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

from apeg_mjx import reports
from apeg_mjx.cases import DEFAULT_CASES, load_cases
from apeg_mjx.io_utils import atomic_write_text
from apeg_mjx.methods import METHODS
from apeg_mjx.protocol import EvalConfig, LevelRunner, load_policy

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from grasp_headroom import later_states, start_states  # noqa: E402

console = reports.console()


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--level", default="moderate", choices=("moderate", "severe"))
    p.add_argument("--rounds", type=int, default=1)
    p.add_argument("--decision", type=int, default=2, help="the decision looked at (>= 2)")
    p.add_argument("--method", default="joint_confidence", choices=sorted(METHODS))
    p.add_argument("--policy", default="shipped", help="apeg's policy.msgpack or 'shipped'")
    p.add_argument("--seed", type=int, default=0, help="eval's noise seed")
    p.add_argument("--thresholds", type=float, nargs="+", default=[0.01, 0.05])
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    if not 2 <= args.decision <= 10:
        raise SystemExit(f"--decision {args.decision}: allowed 2 to 10")
    # apeg among the methods: the runner's networks are then --policy's (a confidence method
    # ignores them)
    cfg = EvalConfig(levels=(args.level,), methods=("apeg",), rounds=args.rounds,
                     impl="c", policy=args.policy, seed=args.seed)
    runner = LevelRunner(load_cases(DEFAULT_CASES / args.level), cfg)
    _, _, prop = start_states(runner, args.rounds, args.seed)
    actor = load_policy(cfg.policy_path, runner._actor_template(prop))
    rnd, case, _, st = later_states(runner, actor, args.rounds, args.seed, args.decision,
                                    args.method)
    qvel, vadr = np.asarray(st.data.qvel), np.asarray(runner.loop.env.object_vadr)
    lin = np.stack([np.linalg.norm(qvel[:, a:a + 3], axis=1) for a in vadr], 1).max(1)
    ang = np.stack([np.linalg.norm(qvel[:, a + 3:a + 6], axis=1) for a in vadr], 1).max(1)
    shares = {f"{t:g}": float((lin > t).mean()) for t in args.thresholds}
    console.print(f"{args.level}, decision {args.decision} of {args.method}'s episodes: "
                  f"{len(lin)} states; fastest object per state, m/s: "
                  f"{[round(float(v), 3) for v in lin]}; rad/s: "
                  f"{[round(float(v), 2) for v in ang]}")
    for t, sh in shares.items():
        console.print(f"an object faster than {t} m/s in {sh:.0%} of the states "
                      f"({int(round(sh * len(lin)))} of {len(lin)})")
    if args.json:
        atomic_write_text(args.json, json.dumps({
            "level": args.level, "decision": args.decision, "method": args.method,
            "round": rnd.tolist(), "case": case.tolist(), "linear": lin.tolist(),
            "angular": ang.tolist(), "share_faster_than": shares}, indent=1))


if __name__ == "__main__":
    main()
