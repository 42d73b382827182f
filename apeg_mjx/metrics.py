"""Episode metrics of the closed loop (Sec. V-A), one definition for ``train`` and ``eval``.

TSR: the target was grasped within the attempt limit; AGM: grasp attempts (cycles) per
episode; GSR: successful grasps / executed grasps (infeasible ones included, no-grasp cycles
not); ACT: simulated motion time plus per-cycle compute time, s.
"""

from __future__ import annotations

import csv
import io
import pathlib

import numpy as np

from apeg_mjx.env import FAILURE, INFEASIBLE, NO_GRASP, SUCCESS
from apeg_mjx.io_utils import atomic_write_text

EPISODE_FIELDS = ("level", "round", "case", "method", "instruction", "keyword", "objects",
                  "initial_occlusion", "target_success", "attempts", "grasps",
                  "grasp_successes", "infeasible", "no_grasp", "motion_time_s", "compute_time_s",
                  "act_s", "outcomes")
# An episode's attempts in order, a letter each (``episode_metrics``' "outcomes"): the target
# lifted, another object lifted, a failed grasp, an infeasible one, no grasp.
ATTEMPT_LETTERS = {"target": "T", SUCCESS: "S", FAILURE: "F", INFEASIBLE: "I", NO_GRASP: "N"}


def episode_metrics(outcomes, targets, motion_times, compute_time_s: float, max_attempts: int):
    """One episode's metrics from its per-cycle log (stops at the first target or the limit).

    ``outcomes`` env outcome codes per cycle, ``targets`` whether that cycle grasped a target,
    ``motion_times`` simulated motion seconds per cycle; ``compute_time_s`` per cycle.
    "outcomes": the attempts in order as ``ATTEMPT_LETTERS`` (e.g. "FIST": a failure, an
    infeasible grasp, another object lifted, then the target).
    """
    n = 0
    success = False
    for k in range(min(len(outcomes), max_attempts)):
        n += 1
        if targets[k]:
            success = True
            break
    oc = np.asarray(outcomes[:n])
    motion = float(np.sum(motion_times[:n]))
    grasps = int(np.sum(oc != NO_GRASP))
    return {"target_success": int(success), "attempts": n, "grasps": grasps,
            "grasp_successes": int(np.sum(oc == SUCCESS)),
            "infeasible": int(np.sum(oc == INFEASIBLE)), "no_grasp": int(np.sum(oc == NO_GRASP)),
            "motion_time_s": motion, "compute_time_s": n * compute_time_s,
            "act_s": motion + n * compute_time_s,
            "outcomes": "".join(ATTEMPT_LETTERS["target" if targets[k] else int(oc[k])]
                                for k in range(n))}


def summarize(rows) -> dict:
    """(level, method) -> TSR / AGM / GSR / ACT as (mean, std) over rounds (GSR pools a
    round's grasps), the episode count and the executed grasps; ``rows`` as
    ``episode_metrics``' with ``level``, ``method`` and ``round``."""
    out = {}
    keys = sorted({(r["level"], r["method"]) for r in rows})
    for lv, m in keys:
        sel = [r for r in rows if r["level"] == lv and r["method"] == m]
        per_round = {}
        for r in sel:
            per_round.setdefault(int(r["round"]), []).append(r)

        def stat(fn):
            vals = [fn(v) for v in per_round.values()]
            return float(np.mean(vals)), float(np.std(vals))

        out[(lv, m)] = {
            "TSR": stat(lambda v: np.mean([float(r["target_success"]) for r in v])),
            "AGM": stat(lambda v: np.mean([float(r["attempts"]) for r in v])),
            "GSR": stat(lambda v: sum(float(r["grasp_successes"]) for r in v)
                        / max(sum(float(r["grasps"]) for r in v), 1)),
            "ACT": stat(lambda v: np.mean([float(r["act_s"]) for r in v])),
            "episodes": len(sel),
            "grasps": int(sum(int(r["grasps"]) for r in sel)),
        }
    return out


def paired_difference(rows, method: str, baseline: str, level: str, samples: int = 2000,
                      confidence: float = 0.95, seed: int = 0,
                      cluster: str | None = "case") -> dict:
    """``method`` minus ``baseline`` at ``level`` on the episodes both ran: TSR and GSR as
    (difference, low, high), the interval a paired percentile bootstrap (``samples``
    resamples, two-sided ``confidence``), ``pairs`` and ``clusters``.

    Episodes pair by (round, case): the same start, so the case-to-case spread, which dwarfs
    the methods' difference, cancels. TSR is the mean target success, GSR the pooled
    successes / grasps of the paired episodes. The bootstrap draws whole clusters of pairs,
    those sharing the row field ``cluster`` (eval: ``case``, the arrangement, whose rounds
    repeat it; train: ``scene``), so the interval holds the arrangement-to-arrangement
    spread; ``None`` draws single pairs. A difference is resolved where its interval excludes
    0. Raises ``ValueError`` where the two methods share no episode."""
    def by_pair(m):
        return {(int(r["round"]), int(r["case"])): r for r in rows
                if r["level"] == level and r["method"] == m}

    a, b = by_pair(method), by_pair(baseline)
    keys = sorted(set(a) & set(b))
    if not keys:
        raise ValueError(f"paired_difference: {method!r} and {baseline!r} share no (round, case) "
                         f"episode at level {level!r}")
    groups = [k if cluster is None else str(a[k][cluster]) for k in keys]
    names = sorted(set(groups), key=str)
    index = {g: i for i, g in enumerate(names)}
    member = np.array([index[g] for g in groups])
    # per cluster and method (0: method, 1: baseline): target successes, episodes, grasp
    # successes, grasps; a resample's statistic is a ratio of summed cluster totals
    tot = {f: np.zeros((len(names), 2)) for f in ("target_success", "grasp_successes", "grasps")}
    for i, k in enumerate(keys):
        for f in tot:
            tot[f][member[i]] += (float(a[k][f]), float(b[k][f]))
    count = np.bincount(member, minlength=len(names)).astype(float)
    idx = np.random.default_rng(seed).integers(0, len(names), (samples, len(names)))

    def tsr(sel):
        ok = tot["target_success"][sel].sum(-2)
        return (ok[..., 0] - ok[..., 1]) / count[sel].sum(-1)

    def gsr(sel):
        s, g = tot["grasp_successes"][sel].sum(-2), tot["grasps"][sel].sum(-2)
        r = s / np.maximum(g, 1)
        return r[..., 0] - r[..., 1]

    tail = 50 * (1 - confidence)
    out = {"pairs": len(keys), "clusters": len(names)}
    for name, fn in (("TSR", tsr), ("GSR", gsr)):
        low, high = np.percentile(fn(idx), [tail, 100 - tail])
        out[name] = (float(fn(np.arange(len(names)))), float(low), float(high))
    return out


def value_auc(values, outcomes) -> float:
    """How well ``values`` (a critic's, one per grasp) rank the executed grasps' ``outcomes``:
    the probability that a successful grasp got a higher value than a failed or infeasible one
    (ties count half; Mann-Whitney U / (n_success n_other)). 0.5: no better than chance; NaN
    where either kind is missing."""
    from scipy.stats import mannwhitneyu

    values, outcomes = np.asarray(values, float), np.asarray(outcomes)
    executed = outcomes != NO_GRASP
    win = values[executed & (outcomes == SUCCESS)]
    lose = values[executed & (outcomes != SUCCESS)]
    if len(win) == 0 or len(lose) == 0:
        return float("nan")
    return float(mannwhitneyu(win, lose).statistic / (len(win) * len(lose)))


def read_episodes(path: pathlib.Path, fields=EPISODE_FIELDS) -> list[dict]:
    """The episode rows of an ``episodes.csv`` (``fields`` columns: eval's ``EPISODE_FIELDS``
    unless given, any with None; none if the file does not exist); a file of other columns or
    with a bad row is a ``ValueError`` naming it."""
    if not path.exists():
        return []
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        if fields is not None and tuple(reader.fieldnames or ()) != tuple(fields):
            raise ValueError(f"{path} is not an episodes file of this version (columns "
                             f"{reader.fieldnames}, expected {list(fields)})")
        rows = list(reader)
    for n, r in enumerate(rows, 2):
        if None in r or any(r[k] in (None, "") for k in ("level", "round", "method")):
            raise ValueError(f"{path}, line {n}: a cut or malformed row")
    return rows


def write_episodes(path: pathlib.Path, rows, fields=EPISODE_FIELDS) -> None:
    """``rows`` as ``episodes.csv`` (``fields`` columns: eval's ``EPISODE_FIELDS`` unless
    given), atomically."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields)
    w.writeheader()
    for r in rows:
        w.writerow({k: r[k] for k in fields})
    atomic_write_text(path, buf.getvalue())
