"""What each attempt of an evaluation's episodes did, per method: where a grasp choice wins or
loses over an episode, not only at its first grasp.

Reads an ``eval`` episodes.csv (its "outcomes" column: ``metrics.ATTEMPT_LETTERS``, one letter
an attempt). Per method and attempt index k (1, 2, ...): the episodes that reached attempt k,
and the shares of those attempts that lifted the target (T), lifted another object (S), failed
(F), were infeasible (I) or found no grasp (N). Then, over the episodes both ``--method`` and
``--baseline`` ran (paired by round and case, the same start), the attempt at which the two
first differ and which of them did better there (T > S > F, I, N).

With ``--headroom HR/grasp_headroom.json`` (``grasp_headroom.py`` over the same cases and seed):
each episode's first attempt against the recorded outcome of the same pick at that start
(apeg: the policy's, the others: the confidence pick's), which says whether the episodes' first
grasps are the decisions the headroom measured.

    python experiments/attempts.py --episodes runs/eval/episodes.csv --level moderate
"""

from __future__ import annotations

import argparse
import collections
import json
import pathlib

from rich.table import Table

from apeg_mjx import reports
from apeg_mjx.env import NO_GRASP
from apeg_mjx.io_utils import atomic_write_text
from apeg_mjx.metrics import ATTEMPT_LETTERS, read_episodes

console = reports.console()
LETTERS = "TSFIN"
RANK = {"T": 2, "S": 1, "F": 0, "I": 0, "N": 0}  # how good an attempt is for the episode


def by_attempt(rows) -> dict:
    """method -> list over attempt k of {"episodes": n reaching it, letter: share}."""
    out = {}
    for m in sorted({r["method"] for r in rows}):
        seqs = [r["outcomes"] for r in rows if r["method"] == m]
        depth = max(len(s) for s in seqs)
        out[m] = []
        for k in range(depth):
            at = [s[k] for s in seqs if len(s) > k]
            c = collections.Counter(at)
            out[m].append({"episodes": len(at), **{x: c[x] / len(at) for x in LETTERS}})
    return out


def first_divergence(rows, method: str, baseline: str) -> dict:
    """Over paired episodes: how many never differ, and per attempt k where they first do, the
    count where ``method`` did better and where ``baseline`` did (``RANK``; equal rank of
    different letters, e.g. F vs I, counts as "even"; a sequence ending earlier loses nothing)."""
    seq = {(r["round"], r["case"], r["method"]): r["outcomes"] for r in rows}
    pairs = [(seq[(rd, c, method)], seq[(rd, c, baseline)])
             for rd, c, m in seq if m == method and (rd, c, baseline) in seq]
    out = {"pairs": len(pairs), "same": 0, "at": {}}
    for a, b in pairs:
        k = next((i for i in range(min(len(a), len(b))) if a[i] != b[i]), None)
        if k is None:
            out["same"] += 1
            continue
        d = out["at"].setdefault(k + 1, {"method": 0, "baseline": 0, "even": 0})
        diff = RANK[a[k]] - RANK[b[k]]
        d["method" if diff > 0 else "baseline" if diff < 0 else "even"] += 1
    return out


HEADROOM_PICK = {"apeg": "policy"}  # the headroom's pick each method makes; others: confidence


def first_vs_headroom(rows, headroom: dict) -> dict:
    """method -> {"starts", "agree", "episode": letter counts, "headroom": letter counts}: each
    episode's attempt at ``headroom``'s decision (one level of grasp_headroom.json: the first,
    or a later one of its "after_method"'s episodes) against the recorded outcome of the
    method's pick (``HEADROOM_PICK``) at that decision of the same (round, case)."""
    g = headroom["grasps"]
    k = headroom.get("decision", 1) - 1  # its attempt index; after it, only that method's
    after = headroom.get("after_method") if k else None
    letter = {(int(s), int(c)): "T" if t else ATTEMPT_LETTERS[int(o)]
              for s, c, o, t in zip(g["state"], g["candidate"], g["outcome"], g["target"])}
    start = {(int(r), int(c)): i for i, (r, c) in enumerate(zip(g["round"], g["case"]))}
    out = {}
    for r in rows:
        st = start.get((int(r["round"]), int(r["case"])))
        if st is None or len(r["outcomes"]) <= k or after not in (None, r["method"]):
            continue
        pick = g[HEADROOM_PICK.get(r["method"], "confidence")][st]
        h = letter.get((st, int(pick)), ATTEMPT_LETTERS[NO_GRASP])  # no candidate: no grasp
        d = out.setdefault(r["method"], {"starts": 0, "agree": 0,
                                         "episode": collections.Counter(),
                                         "headroom": collections.Counter()})
        e = r["outcomes"][k]
        d["starts"] += 1
        d["agree"] += int(e == h)
        d["episode"][e] += 1
        d["headroom"][h] += 1
    return {m: {**d, "episode": dict(d["episode"]), "headroom": dict(d["headroom"])}
            for m, d in out.items()}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", required=True, help="an eval episodes.csv (with outcomes)")
    p.add_argument("--level", default="moderate", choices=("moderate", "severe"))
    p.add_argument("--method", default="apeg")
    p.add_argument("--baseline", default="joint_confidence")
    p.add_argument("--headroom", default=None,
                   help="a grasp_headroom.json of the same cases: first attempts against it")
    p.add_argument("--json", default=None, help="also write the figures here")
    args = p.parse_args(argv)
    path = pathlib.Path(args.episodes)
    rows = [r for r in read_episodes(path, fields=None) if r["level"] == args.level]
    if not rows:
        raise SystemExit(f"{path}: no episodes at level {args.level!r}")
    if "outcomes" not in rows[0]:
        raise SystemExit(f"{path} has no 'outcomes' column (written by eval before it had one)")
    bad = {x for r in rows for x in r["outcomes"] if x not in ATTEMPT_LETTERS.values()}
    if bad:
        raise SystemExit(f"{path}: unknown attempt letters {sorted(bad)} (allowed: {LETTERS})")
    rates = by_attempt(rows)
    t = Table(title=f"{args.level}: what attempt k did (share of the episodes reaching it)")
    for c in ("method", "attempt", "episodes", *LETTERS):
        t.add_column(c, justify="right")
    for m, per in rates.items():
        for k, r in enumerate(per, 1):
            t.add_row(m, str(k), str(r["episodes"]), *(f"{r[x]:.2f}" for x in LETTERS))
    console.print(t)
    div = first_divergence(rows, args.method, args.baseline)
    t = Table(title=f"{args.method} vs {args.baseline}: the attempt where a paired episode "
                    f"first differs ({div['pairs']} pairs, {div['same']} never differ)")
    for c in ("attempt", f"{args.method} better", f"{args.baseline} better", "even"):
        t.add_column(c, justify="right")
    for k in sorted(div["at"]):
        d = div["at"][k]
        t.add_row(str(k), str(d["method"]), str(d["baseline"]), str(d["even"]))
    console.print(t)
    result = {"episodes": str(path), "level": args.level, "by_attempt": rates,
              "first_divergence": div}
    if args.headroom:
        hr = json.loads(pathlib.Path(args.headroom).read_text())
        if args.level not in hr:
            raise SystemExit(f"{args.headroom} has no level {args.level!r} (has {sorted(hr)})")
        vs = result["first_vs_headroom"] = first_vs_headroom(rows, hr[args.level])
        t = Table(title="the headroom's decision: the episode's attempt against the recorded "
                        "outcome of the same pick at the same start")
        for c in ("method", "starts", "same outcome", "episode T / F", "headroom T / F"):
            t.add_column(c, justify="right")
        for m, d in vs.items():
            t.add_row(m, str(d["starts"]), str(d["agree"]),
                      f"{d['episode'].get('T', 0)} / {d['episode'].get('F', 0)}",
                      f"{d['headroom'].get('T', 0)} / {d['headroom'].get('F', 0)}")
        console.print(t)
    if args.json:
        atomic_write_text(args.json, json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
