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

from apeg_mjx import reports
from apeg_mjx.io_utils import atomic_write_text
from apeg_mjx.methods import METHODS

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from grasp_headroom import fastest_speeds, level_setup  # noqa: E402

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
    # apeg's runner: its networks are --policy's (a confidence method ignores them)
    runner, _, (rnd, case, _), st, _ = level_setup(args.level, args.rounds, args.policy,
                                                   args.seed, decision=args.decision,
                                                   after_method=args.method)
    lin, ang = fastest_speeds(runner.loop.env, st.data)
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
