"""Can the policy's inputs tell a start's lifting candidates from its failing ones? A supervised
fit on executed outcomes, scored on cases it was not fitted on.

Reads ``grasp_headroom.json`` (``experiments/grasp_headroom.py``: every valid candidate of eval's
``apeg`` starts executed alone, so each candidate's outcome is known) and recomputes the same
starts (the same keys; a ``--decision`` D record's: the states there of its episodes, which
``--policy`` must reproduce) with the policy's local cloud taken as each ``--cloud-radius`` says
(``LoopConfig.cloud_radius``: 0 = the grasp region's own points, as the shipped policy sees
them; r > 0 = every observed point within r of the region's centre, neighbours and table
included, the paper's "local point clouds around the target region"). Candidates do not depend
on the cloud, so every input sees the same candidates and outcomes.

For each input and ``--prior``, the actor's network (``GraspNet``, with the confidence as a
residual prior where ``--prior`` > 0) is fitted by binary cross-entropy to "an object was
lifted" on the valid candidates, in ``--folds`` folds by case: fitted on the other folds' cases,
scored on the fold's. Printed per level, pooled over folds, at each of ``--steps``: the within-
start ranking AUC of a lifting candidate over a failing one (0.5 = chance; the confidence's
beside it), and the first grasp that the fitted argmax would make (target lifted, any lifted),
against the confidence pick and the oracle; also the ranking of the hard starts' candidates
(those whose confidence pick failed, that pick left out: the starts a later decision inherits),
and with ``--train-share`` each fold fitted on a share of the other folds' cases (a learning
curve in arrangements), ``--more-headroom`` adding other case sets' records to every fit. The
scores at every step are printed, none selected on the held-out cases. Writes
``OUT/critic_fit.json`` and ``OUT/critic_fit.md``.

    python experiments/critic_fit.py --headroom runs/hr10/grasp_headroom.json --out runs/cfit
"""

from __future__ import annotations

import argparse
import functools
import itertools
import json
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
from rich.table import Table

from apeg_mjx import reports
from apeg_mjx.dsac.agent import OBS_KEYS
from apeg_mjx.dsac.networks import GEOMETRY_FEATURES, SHAPE_FEATURES, GraspNet, grasp_geometry
from apeg_mjx.env import SUCCESS
from apeg_mjx.io_utils import atomic_write_text
from apeg_mjx.metrics import paired_difference

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from grasp_headroom import level_setup, ranking_auc, ranking_pairs, read_record, recorded_outcomes  # noqa: E402

console = reports.console()


def labelled_starts(level: str, record: dict, radius: float, seed: int, points: int = 0,
                    geometry: bool = False, policy: str = "shipped"):
    """(policy observations (N, ...) as numpy, labels dict of (N, K) arrays, case (N,),
    proposals) of the headroom record's starts, the cloud as ``radius`` says (``points`` > 0:
    that many cloud points instead of the loop's), ``geometry``: the policy's input with
    ``LoopConfig.grasp_geometry``. A record of a later decision (``--decision`` D) is of the
    states eval's episodes of its ``after_method`` reach there, with ``policy`` the actor that
    made the record (``grasp_headroom.later_states``). Raises if the recomputed starts' valid
    candidates are not the record's executed ones."""
    rounds = max(record["grasps"]["round"]) + 1
    decision, after = record.get("decision", 1), record.get("after_method", "apeg")
    observe = {"cloud_radius": radius, "grasp_geometry": geometry} | (
        {"cloud_points": points} if points else {})
    _, _, (_, case, prop), _, loop = level_setup(level, rounds, policy, seed, observe=observe,
                                                 decision=decision, after_method=after,
                                                 cases=record.get("cases"))
    mask = np.asarray(prop.mask)
    state, cand, outcome, hit = recorded_outcomes(level, record, prop)
    lift, target = np.zeros(mask.shape, bool), np.zeros(mask.shape, bool)
    lift[state, cand] = outcome == SUCCESS
    target[state, cand] = hit
    obs = jax.device_get(jax.jit(loop.policy_obs)(prop))
    return ({k: np.asarray(obs[k]) for k in OBS_KEYS},
            {"lift": lift, "target": target, "valid": mask, "score": np.asarray(prop.score)},
            np.asarray(case), prop)


def labelled_set(level: str, record: dict, more: list, radius: float, seed: int,
                 points: int = 0, geometry: bool = False, policy: str = "shipped"):
    """``labelled_starts`` of ``record`` followed by those of each record of ``more`` (other
    case sets, their case numbers offset by 1000 a record): (observations, labels, case (N,),
    proposals, scored (N,) bool: the first record's starts, the only ones held out and
    scored; the others only join every fold's fit)."""
    parts = [labelled_starts(level, r, radius, seed, points, geometry, policy)
             for r in [record, *more]]
    cat = lambda *a: np.concatenate(a)  # noqa: E731
    obs = jax.tree_util.tree_map(cat, *(p[0] for p in parts))
    lab = jax.tree_util.tree_map(cat, *(p[1] for p in parts))
    case = cat(*(p[2] + 1000 * i for i, p in enumerate(parts)))
    prop = jax.tree_util.tree_map(lambda *a: cat(*map(np.asarray, a)), *(p[3] for p in parts))
    scored = cat(*(np.full(len(p[2]), i == 0) for i, p in enumerate(parts)))
    return obs, lab, case, prop, scored


def set_folds(case, has, scored, folds: int) -> np.ndarray:
    """``case_folds`` of the scored starts; -2 for the others with a candidate (fitted in every
    fold, never held out)."""
    fold = case_folds(case, has & scored, folds)
    fold[has & ~scored] = -2
    return fold


FEATURES = ("confidence", "most confident", "width", *GEOMETRY_FEATURES, "candidates")
# GEOMETRY_FEATURES' point counts again on the grasp region's own points alone: beside the
# counts on every point around it, they tell the object's own points in the gripper's way from
# its neighbours' and the table's.
OWN_FEATURES = tuple(f"own {name}" for name in GEOMETRY_FEATURES[3:])


def grasp_features(prop) -> np.ndarray:
    """(N, K, F) hand-made grasp features (``FEATURES``) of a batch of proposals: the
    confidence, whether it is the start's highest, the width, the grasp's geometry against
    its cloud (``dsac.networks.grasp_geometry``, what ``LoopConfig.grasp_geometry`` gives the
    policy; the cloud should hold the region's surroundings, ``cloud_radius`` > 0) and the
    start's candidate count."""
    pos, centre = np.asarray(prop.pos), np.asarray(prop.centre)
    geo = jax.vmap(grasp_geometry)(jnp.asarray(pos - centre[:, None]), jnp.asarray(prop.rot),
                                   jnp.asarray(prop.width), jnp.asarray(prop.cloud),
                                   jnp.asarray(prop.cloud_mask))
    score, mask = np.asarray(prop.score), np.asarray(prop.mask)
    sc = np.where(mask, score, -np.inf)
    top = sc == sc.max(1, keepdims=True)
    count = np.broadcast_to(mask.sum(1, keepdims=True), score.shape)
    return np.concatenate([np.stack([score, top, np.asarray(prop.width)], -1),
                           np.asarray(geo), np.log1p(count)[..., None]], -1).astype(np.float64)


def own_point_counts(prop) -> np.ndarray:
    """(N, K, 3) ``OWN_FEATURES`` of proposals whose cloud is the grasp region's own points
    (``cloud_radius`` 0): the last three of ``grasp_features``' geometry, on that cloud."""
    return grasp_features(prop)[..., [FEATURES.index(n) for n in GEOMETRY_FEATURES[3:]]]


def fit_logistic(X, y, l2: float = 1.0, iterations: int = 30):
    """Weights (F + 1,) of an L2-regularised logistic regression (Newton's method) on
    standardised features; returns a function giving logits of new rows."""
    mu, sd = X.mean(0), X.std(0) + 1e-9
    A = np.concatenate([(X - mu) / sd, np.ones((len(X), 1))], 1)
    w = np.zeros(A.shape[1])
    reg = np.full(A.shape[1], l2)
    reg[-1] = 0.0
    for _ in range(iterations):
        p = 1 / (1 + np.exp(-A @ w))
        grad = A.T @ (p - y) + reg * w
        hess = (A * (p * (1 - p))[:, None]).T @ A + np.diag(reg + 1e-9)
        w -= np.linalg.solve(hess, grad)
    return lambda Z: np.concatenate([(Z - mu) / sd, np.ones((len(Z), 1))], 1) @ w, w / np.r_[sd, 1]


def _mlp_logits(p, Z):
    return jnp.tanh(Z @ p["w1"] + p["b1"]) @ p["w2"] + p["b2"]


@functools.partial(jax.jit, static_argnames=("steps", "lr"))
def _fit_mlp_params(params, A, t, l2, steps: int, lr: float):
    """``fit_mlp``'s Adam loop, compiled once per width, row count and step budget (the same
    folds recur for every penalty and width)."""
    opt = optax.adam(lr)

    def loss(p):
        bce = optax.sigmoid_binary_cross_entropy(_mlp_logits(p, A), t).mean()
        return bce + l2 * (jnp.sum(p["w1"] ** 2) + jnp.sum(p["w2"] ** 2))

    def body(_, c):
        p, s = c
        upd, s = opt.update(jax.grad(loss)(p), s, p)
        return optax.apply_updates(p, upd), s

    return jax.lax.fori_loop(0, steps, body, (params, opt.init(params)))[0]


def fit_mlp(X, y, hidden: int, l2: float = 1e-3, steps: int = 3000, lr: float = 3e-3,
            seed: int = 0):
    """A one-hidden-layer (``hidden`` tanh units) logistic model on standardised features,
    fitted by full-batch Adam to the mean cross-entropy plus ``l2`` times the squared weights
    (biases free): the logistic fit's inputs with interactions between them. Returns a function
    giving logits of new rows, and None (no per-unit weights)."""
    mu, sd = X.mean(0), X.std(0) + 1e-9
    A, t = jnp.asarray((X - mu) / sd, jnp.float32), jnp.asarray(y, jnp.float32)
    k1, k2 = jax.random.split(jax.random.PRNGKey(seed))
    params = {"w1": jax.random.normal(k1, (X.shape[1], hidden)) / np.sqrt(X.shape[1]),
              "b1": jnp.zeros(hidden), "w2": jax.random.normal(k2, (hidden,)) / np.sqrt(hidden),
              "b2": jnp.zeros(())}
    params = _fit_mlp_params(params, A, t, jnp.float32(l2), steps=steps, lr=lr)
    return lambda Z: np.asarray(_mlp_logits(params, jnp.asarray((Z - mu) / sd, jnp.float32)),
                                np.float64), None


def model_comparison(X, lab, case, fold, scored, level: str, hidden: list[int],
                     l2s: list[float], shares: list[float]) -> list[dict]:
    """The logistic fit against ``fit_mlp`` at each width of ``hidden`` and weight penalty of
    ``l2s``, on the same folds by case (``fold``; -2: fitted in every fold) and features, each
    fold fitted on a share of its training cases (``shares``, ``training_cases``): held-out
    ranking AUC and its difference from the logistic fit's at that share with a 95 % interval
    over cases (``auc_difference``), the fitted argmax's first grasp minus the confidence
    pick's, and the AUC in sample (fitted on every start, scored on the same): does more
    capacity on these inputs rank candidates of arrangements it did not see better, or only
    those it saw, and does more data change that?"""
    has = lab["valid"].any(1)
    rows = np.nonzero(has & scored)[0]
    everything = lab["valid"] & has[:, None]
    models = [(0, 0.0)] + [(w, l2) for w in hidden for l2 in l2s]
    out = []
    for share in shares:
        base = None
        for width, l2 in models:
            fit = fit_logistic if width == 0 else (
                lambda A, y, w=width, l2=l2: fit_mlp(A, y, w, l2=l2, seed=0))
            held = np.zeros(lab["valid"].shape)
            for f in sorted(set(fold[rows])):
                starts = training_cases(np.nonzero(has & (fold != f))[0], case, share, seed=f)
                tr = np.isin(np.arange(len(has)), starts)[:, None] & everything
                te = np.nonzero(fold == f)[0]
                predict = fit(X[tr], lab["lift"][tr].astype(float))[0]
                held[te] = predict(X[te].reshape(-1, X.shape[-1])).reshape(len(te), -1)
            inside = float("nan")
            if share == 1.0:
                predict = fit(X[everything], lab["lift"][everything].astype(float))[0]
                inside = ranking_auc(predict(X[rows].reshape(-1, X.shape[-1])).reshape(
                    len(rows), -1), lab["lift"][rows], lab["valid"][rows])
            v = held[rows]
            base = v if width == 0 else base
            r = {"hidden": width, "l2": l2, "train_share": share,
                 "auc_lift": ranking_auc(v, lab["lift"][rows], lab["valid"][rows]),
                 "auc_lift_in_sample": inside,
                 "minus_logistic": auc_difference(v, base, lab["lift"][rows],
                                                  lab["valid"][rows], case[rows]),
                 "pick": pick_rates(v, lab, rows),
                 "minus_confidence": pick_vs_confidence(v, lab, rows, case[scored], level)}
            out.append(r)
            console.print(f"{level}: {model_line(r)}")
    return out


def model_line(r) -> str:
    """One ``model_comparison`` record in words."""
    d, m = r["minus_logistic"], r["minus_confidence"]["target"]
    name = "logistic" if r["hidden"] == 0 else f"MLP {r['hidden']} tanh, l2 {r['l2']:g}"
    inside = r["auc_lift_in_sample"]  # fitted on every start: only at the whole share
    return (f"{name}, {r['train_share']:g} of the training cases: held-out AUC lift "
            f"{r['auc_lift']:.3f} (minus the logistic's {d[0]:+.3f} [{d[1]:+.3f}, {d[2]:+.3f}])"
            + (f", in sample {inside:.3f}" if np.isfinite(inside) else "")
            + f"; first grasp target - confidence pick {m[0]:+.3f} [{m[1]:+.3f}, {m[2]:+.3f}]")


def fit_fold(obs, y, valid, train, test, prior: float, steps, batch: int, lr: float, seed: int,
             path: float = 0.0, encoder: bool = True):
    """Held-out logits (len(test), K) at each of ``steps`` of a BCE fit on the ``train``
    starts (minibatches of ``batch`` starts, Adam) of ``GraspNet`` with the given confidence
    ``prior``, ``feature_path`` gain and ``encoder``."""
    net = GraspNet(confidence_prior=prior if prior > 0 else None, feature_path=path,
                   encoder=encoder)
    rng = jax.random.PRNGKey(seed)
    params = net.init(rng, *(obs[k][0] for k in OBS_KEYS))
    opt = optax.adamw(lr, weight_decay=1e-4)
    opt_state = opt.init(params)

    def logits(p, o):
        return jax.vmap(lambda *x: net.apply(p, *x))(*(o[k] for k in OBS_KEYS))

    @jax.jit
    def step(p, s, o, yy, m):
        def loss(p):
            bce = optax.sigmoid_binary_cross_entropy(logits(p, o), yy)
            return jnp.sum(bce * m) / jnp.maximum(jnp.sum(m), 1)

        val, grad = jax.value_and_grad(loss)(p)
        upd, s = opt.update(grad, s, p)
        return optax.apply_updates(p, upd), s, val

    predict = jax.jit(logits)
    held = {k: v[test] for k, v in obs.items()}
    draw = np.random.default_rng(seed)
    out, losses = {}, []
    for i in range(max(steps) + 1):
        if i in steps:
            out[i] = np.asarray(predict(params, held))
        if i == max(steps):
            break
        b = draw.choice(train, size=min(batch, len(train)), replace=False)
        params, opt_state, val = step(params, opt_state, {k: v[b] for k, v in obs.items()},
                                      y[b].astype(np.float32), valid[b].astype(np.float32))
        losses.append(float(val))
    return out, losses


def hard_start_auc(values, lab, rows) -> float:
    """Ranking AUC (lift) over the starts whose confidence pick failed, its pick left out: how
    a fit orders the candidates of the starts that reach a later decision after a failure."""
    valid, lift = lab["valid"][rows], lab["lift"][rows]
    k = np.argmax(np.where(valid, lab["score"][rows], -np.inf), 1)
    hard = ~lift[np.arange(len(rows)), k]
    rest = valid & (np.arange(valid.shape[1])[None, :] != k[:, None])
    return ranking_auc(values[hard], lift[hard], rest[hard])


def training_cases(train, case, share: float, seed: int) -> np.ndarray:
    """The starts of ``train`` whose case is in a random ``share`` of its cases (at least one):
    a learning curve in the number of arrangements fitted on."""
    cases = np.unique(case[train])
    n = max(int(round(share * len(cases))), 1)
    keep = np.random.default_rng(seed).permutation(cases)[:n]
    return train[np.isin(case[train], keep)]


def case_folds(case, has, folds: int) -> np.ndarray:
    """(N,) fold of each start: its case's, cases dealt to folds in a fixed random order; -1
    for starts without a candidate."""
    cases = np.unique(case[has])
    fold_of = {c: i % folds for i, c in enumerate(np.random.default_rng(0).permutation(cases))}
    return np.array([fold_of.get(c, -1) if h else -1 for c, h in zip(case, has)])


def feature_fit(level, record, more, args, t):
    """The hand-made features' logistic regression, folds as the networks'; adds its row to
    ``t`` and returns its record. With other case sets (``more``), also fitted on every start
    of the first set and scored on each other set's (``transfer``: does the ranking carry to
    other objects?)."""
    _, lab, case, prop, scored = labelled_set(level, record, more, args.feature_radius,
                                              args.seed, policy=args.policy,
                                              points=args.feature_points)
    X, names = grasp_features(prop), FEATURES
    base = X
    if args.shape_features:  # each grasp against the region's own points (Proposal.shape)
        X = np.concatenate([X, np.asarray(prop.shape, np.float64)], -1)
        names = FEATURES + SHAPE_FEATURES
    without_own = X
    if args.own_features:  # the same starts and candidates, the cloud the region's own points
        own = labelled_set(level, record, more, 0.0, args.seed, policy=args.policy,
                           points=args.feature_points)[3]
        X = np.concatenate([X, own_point_counts(own)], -1)
        names = names + OWN_FEATURES
    has = lab["valid"].any(1)
    fold = set_folds(case, has, scored, args.folds)

    def held_out(X):  # each fold's starts valued by the fit on the other folds'
        held = np.zeros(lab["valid"].shape)
        for f in range(args.folds):
            tr = (fold != f)[:, None] & lab["valid"] & has[:, None]
            te = np.nonzero(fold == f)[0]
            predict, _ = fit_logistic(X[tr], lab["lift"][tr].astype(float))
            held[te] = predict(X[te].reshape(-1, X.shape[-1])).reshape(len(te), -1)
        return held

    held = held_out(X)
    rows = np.nonzero(has & scored)[0]
    everything = lab["valid"] & has[:, None]
    _, weights = fit_logistic(X[everything], lab["lift"][everything].astype(float))
    row = {"auc_lift": ranking_auc(held[rows], lab["lift"][rows], lab["valid"][rows]),
           "auc_target": ranking_auc(held[rows], lab["target"][rows], lab["valid"][rows]),
           "auc_lift_hard": hard_start_auc(held[rows], lab, rows),
           "pick": pick_rates(held[rows], lab, rows),
           "minus_confidence": pick_vs_confidence(held[rows], lab, rows, case[scored], level),
           "features": list(names),
           "weights_per_unit": dict(zip(names + ("bias",), weights.tolist())),
           "transfer": transfer(X, lab, case, has & scored)}
    if args.own_features:  # what the own-point counts add, held out, with its interval
        fewer = held_out(without_own)
        row["own_features"] = {
            "auc_lift_without": ranking_auc(fewer[rows], lab["lift"][rows], lab["valid"][rows]),
            "minus_without": auc_difference(held[rows], fewer[rows], lab["lift"][rows],
                                            lab["valid"][rows], case[rows])}
        d = row["own_features"]
        console.print(f"{level}: with the own-point counts held-out AUC lift "
                      f"{row['auc_lift']:.3f}, without {d['auc_lift_without']:.3f}: "
                      "{:+.3f} [{:+.3f}, {:+.3f}]".format(*d["minus_without"]))
    if args.feature_hidden:
        row["model_comparison"] = model_comparison(X, lab, case, fold, scored, level,
                                                   args.feature_hidden, args.feature_l2,
                                                   args.train_share)
    if args.shape_features:  # the same transfer without the shape inputs, beside it
        row["transfer_without_shape"] = transfer(base, lab, case, has & scored)
    if more:
        row["object_set_curve"] = object_set_curve(X, lab, case, level)
        if args.shape_features:
            row["object_set_curve_without_shape"] = object_set_curve(base, lab, case, level)
        for key in ("object_set_curve_without_shape", "object_set_curve"):
            shape = " + shape" if key == "object_set_curve" and args.shape_features else ""
            for r in row.get(key, []):
                first = r.get("first_grasp")
                console.print(f"{level}: features{shape} fitted on {r['sets_fitted']} other "
                              f"set(s), {transfer_line(r)}" + (
                                  "; first grasp - confidence pick: target {:+.3f} [{:+.3f}, "
                                  "{:+.3f}]".format(*first["target"]) if first else ""))
    t.add_row(f"features ({args.feature_radius:g})", "", "", "", "", "",
              f"{row['auc_lift']:.3f}", f"{row['auc_lift_hard']:.3f}", f"{row['auc_target']:.3f}",
              f"{row['pick'][0]:.3f}", f"{row['pick'][1]:.3f}",
              paired(row))
    d = row["minus_confidence"]
    console.print(f"{level}: feature fit - confidence pick, first grasp: target "
                  f"{d['target'][0]:+.3f} [{d['target'][1]:+.3f}, {d['target'][2]:+.3f}], lift "
                  f"{d['lift'][0]:+.3f} [{d['lift'][1]:+.3f}, {d['lift'][2]:+.3f}] "
                  f"({d['pairs']} starts, {d['cases']} cases)")
    for key in ("transfer_without_shape", "transfer"):
        shape = " + shape" if key == "transfer" and args.shape_features else ""
        for r in row.get(key, []):
            console.print(f"{level}: features{shape} fitted on the first set, {transfer_line(r)}")
    return row


def auc_difference(a, b, good, valid, case, draws: int = 2000, seed: int = 0):
    """Ranking AUC of values ``a`` minus that of ``b`` (``ranking_auc``, pooled pairs) with a
    95 % interval from resampling whole cases: (difference, low, high)."""
    (wa, n), (wb, _) = ranking_pairs(a, good, valid), ranking_pairs(b, good, valid)
    cases, at = np.unique(case, return_inverse=True)
    per = [np.bincount(at, x, len(cases)) for x in (wa, wb, n)]
    draw = np.random.default_rng(seed).integers(0, len(cases), (draws, len(cases)))
    sa, sb, sn = (x[draw].sum(1) for x in per)
    boot = (sa - sb) / np.maximum(sn, 1)
    return (float((wa.sum() - wb.sum()) / max(n.sum(), 1)),
            *map(float, np.percentile(boot, [2.5, 97.5])))


def scored_on(v, lab, case, rows, name) -> dict:
    """Values ``v`` (len(rows), K) ranking the ``rows`` starts' candidates: AUC overall and at
    the hard starts, the confidence's beside them, and the AUC minus the confidence's with a
    95 % interval over cases (``auc_difference``)."""
    conf = lab["score"][rows]
    return {"set": name, "starts": len(rows),
            "auc_lift": ranking_auc(v, lab["lift"][rows], lab["valid"][rows]),
            "auc_lift_hard": hard_start_auc(v, lab, rows),
            "confidence_auc_lift": ranking_auc(conf, lab["lift"][rows], lab["valid"][rows]),
            "confidence_auc_lift_hard": hard_start_auc(conf, lab, rows),
            "minus_confidence": auc_difference(v, conf, lab["lift"][rows],
                                               lab["valid"][rows], case[rows])}


def fitted_on(X, lab, starts):
    """``fit_logistic`` on the valid candidates of the ``starts`` (N,) bool; returns a function
    giving the logits (len(rows), K) of the starts ``rows``."""
    tr = starts[:, None] & lab["valid"]
    predict = fit_logistic(X[tr], lab["lift"][tr].astype(float))[0]
    return lambda rows: predict(X[rows].reshape(-1, X.shape[-1])).reshape(len(rows), -1)


def transfer(X, lab, case, fitted) -> list[dict]:
    """The logistic fit on the ``fitted`` starts' candidates, scored (``scored_on``) on each
    other case set's starts (``labelled_set``'s case offsets of 1000), then on all of them."""
    logits = fitted_on(X, lab, fitted)
    has = lab["valid"].any(1)
    sets = int(case.max()) // 1000
    groups = [(i, has & (case // 1000 == i)) for i in range(1, sets + 1)]
    groups += [("all", has & (case >= 1000))] if sets > 1 else []
    return [scored_on(logits(rows), lab, case, rows, name)
            for name, rows in ((n, np.nonzero(g)[0]) for n, g in groups)]


def object_set_curve(X, lab, case, level: str) -> list[dict]:
    """Each case set held out in turn (the first included), the logistic fit on 1, 2, ... of
    the others (the next ones after it, in order), scored on it (``scored_on``, with
    ``sets_fitted``): does a ranking fitted on more object sets carry to a new one? On the
    first set (its starts first in ``labelled_set``'s order) also the fitted argmax's first
    grasp minus the confidence pick's (``pick_vs_confidence``, ``first_grasp``)."""
    has = lab["valid"].any(1)
    sets = int(case.max()) // 1000 + 1
    out = []
    for held in range(sets):
        rows = np.nonzero(has & (case // 1000 == held))[0]
        others = [(held + j) % sets for j in range(1, sets)]
        for k in range(1, sets):
            v = fitted_on(X, lab, has & np.isin(case // 1000, others[:k]))(rows)
            row = scored_on(v, lab, case, rows, held) | {"sets_fitted": k}
            if held == 0:
                row["first_grasp"] = pick_vs_confidence(v, lab, rows, case[case < 1000], level)
            out.append(row)
    return out


def transfer_line(r) -> str:
    """One ``transfer`` record in words."""
    d = r["minus_confidence"]
    return (f"scored on set {r['set']} ({r['starts']} starts): AUC lift {r['auc_lift']:.3f} "
            f"(confidence {r['confidence_auc_lift']:.3f}; difference {d[0]:+.3f} [{d[1]:+.3f}, "
            f"{d[2]:+.3f}]), hard starts {r['auc_lift_hard']:.3f} "
            f"({r['confidence_auc_lift_hard']:.3f})")


def pick_vs_confidence(values, lab, rows, case, level: str) -> dict:
    """The argmax pick minus the confidence pick on the first grasp, paired by start and
    bootstrapped over cases as eval's comparisons (``metrics.paired_difference``): target
    ("TSR") and lift ("GSR") as (difference, low, high)."""
    n_cases = int(case.max()) + 1
    out = []
    for name, v in (("fit", values), ("confidence", lab["score"][rows])):
        k = np.argmax(np.where(lab["valid"][rows], v, -np.inf), 1)
        i = np.arange(len(rows))
        out += [{"level": level, "method": name, "round": int(r // n_cases), "case": int(case[r]),
                 "target_success": float(lab["target"][r, kk]),
                 "grasp_successes": float(lab["lift"][r, kk]), "grasps": 1.0}
                for r, kk in zip(rows, k[i])]
    d = paired_difference(out, "fit", "confidence", level)
    return {"target": d["TSR"], "lift": d["GSR"], "pairs": d["pairs"], "cases": d["clusters"]}


def paired(row) -> str:
    """'difference [low, high]' of a fit's first-grasp target success over the confidence
    pick's, where the row has it."""
    d = row.get("minus_confidence")
    return "{:+.3f} [{:+.3f}, {:+.3f}]".format(*d["target"]) if d else ""


def pick_rates(values, lab, rows):
    """First-grasp (target lifted, any lifted) of each row's argmax over its valid candidates."""
    v = np.where(lab["valid"][rows], values, -np.inf)
    k = np.argmax(v, 1)
    i = np.arange(len(rows))
    return float(lab["target"][rows][i, k].mean()), float(lab["lift"][rows][i, k].mean())


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--headroom", help="grasp_headroom.py's JSON (every candidate's outcome)",
                   default="experiments/results/grasp_headroom_shipped/grasp_headroom.json")
    p.add_argument("--levels", nargs="+", default=["moderate", "severe"])
    p.add_argument("--cloud-radius", type=float, nargs="+", default=[0.0, 0.1], metavar="M")
    p.add_argument("--prior", type=float, nargs="+", default=[10.0],
                   help="the actor's confidence prior weight (0 = none)")
    p.add_argument("--folds", type=int, default=4)
    p.add_argument("--steps", type=int, nargs="+", default=[0, 200, 600, 1500])
    p.add_argument("--batch", type=int, default=16, help="starts per minibatch")
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--seed", type=int, default=0, help="eval's noise seed the record was made with")
    p.add_argument("--policy", default="shipped",
                   help="the policy.msgpack the record was made with (its loop settings; for a "
                        "record of a later --decision, also the choices that led there)")
    p.add_argument("--features", action="store_true",
                   help="also fit a logistic regression on hand-made grasp features (FEATURES)")
    p.add_argument("--shape-features", action="store_true",
                   help="the feature fit also sees each grasp against its object's shape "
                        "(dsac.networks.SHAPE_FEATURES, from the region's own points)")
    p.add_argument("--own-features", action="store_true",
                   help="the feature fit also sees the geometry's point counts on the grasp "
                        "region's own points alone (OWN_FEATURES; the starts computed again "
                        "with cloud radius 0), and says what they add held out")
    p.add_argument("--feature-radius", type=float, default=0.1, metavar="M",
                   help="the features' cloud radius")
    p.add_argument("--feature-points", type=int, default=1024, help="the features' cloud points")
    p.add_argument("--grasp-geometry", action="store_true",
                   help="the networks see LoopConfig.grasp_geometry's grasp features")
    p.add_argument("--feature-path", type=float, nargs="+", default=[0.0], metavar="GAIN",
                   help="GraspNet.feature_path: a linear path from the grasp features to the "
                        "output with this gain (0 = none)")
    p.add_argument("--no-encoder", action="store_true",
                   help="GraspNet.encoder=False: only the feature path and the prior")
    p.add_argument("--more-headroom", nargs="*", default=[], metavar="JSON",
                   help="grasp_headroom.json records of other case sets (--cases): their starts "
                        "join every fold's fit and are never scored")
    p.add_argument("--train-share", type=float, nargs="+", default=[1.0], metavar="S",
                   help="fit each fold on this share of the other folds' cases (a learning "
                        "curve in arrangements)")
    p.add_argument("--feature-hidden", type=int, nargs="*", default=[], metavar="H",
                   help="with --features: also a one-hidden-layer fit of H tanh units each, "
                        "against the logistic one (held out and in sample; at each "
                        "--train-share)")
    p.add_argument("--feature-l2", type=float, nargs="+", default=[1e-3], metavar="L2",
                   help="the --feature-hidden fits' weight penalties (each one a fit)")
    p.add_argument("--skip-networks", action="store_true", help="only the feature fit")
    p.add_argument("--out", default="runs/critic_fit")
    args = p.parse_args(argv)
    if args.feature_hidden and not args.features:
        p.error("--feature-hidden fits the hand-made features: it needs --features")
    if args.own_features and not args.features:
        p.error("--own-features adds to the hand-made features: it needs --features")
    if any(h < 1 for h in args.feature_hidden):
        p.error(f"--feature-hidden {args.feature_hidden}: each width must be at least 1")
    if any(l2 < 0 for l2 in args.feature_l2):
        p.error(f"--feature-l2 {args.feature_l2}: a weight penalty is at least 0")
    record = read_record(args.headroom, args.levels)
    extra = [read_record(path, args.levels) for path in args.more_headroom]
    more = {lv: [r[lv] for r in extra] for lv in args.levels}
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    steps = sorted(set(args.steps))
    if args.skip_networks:  # the first radius's starts still give the confidence's row
        args.prior, args.cloud_radius = [], args.cloud_radius[:1]
    results, md = {}, []
    for level in args.levels:
        t = Table(title=f"{level}: fitted on the other folds' cases, scored on the held-out "
                        f"fold's ({args.folds} folds by case)"
                        + (", networks with the grasp geometry" if args.grasp_geometry else "")
                        + (", no encoder" if args.no_encoder else ""))
        for c in ("cloud radius m", "prior", "path", "cases fitted", "step", "train BCE",
                  "held-out AUC lift", "AUC lift, hard starts", "AUC target", "pick: target",
                  "pick: lift", "target - confidence pick"):
            t.add_column(c, justify="right")
        for radius in args.cloud_radius:
            t0 = time.perf_counter()
            obs, lab, case, _, scored = labelled_set(level, record[level], more[level], radius,
                                                     args.seed, policy=args.policy,
                                                     geometry=args.grasp_geometry)
            has = lab["valid"].any(1)
            fold = set_folds(case, has, scored, args.folds)
            if radius == args.cloud_radius[0]:
                conf = lab["score"]
                rows = np.nonzero(has & scored)[0]
                ref = {"confidence_auc_lift": ranking_auc(conf[rows], lab["lift"][rows],
                                                          lab["valid"][rows]),
                       "confidence_auc_target": ranking_auc(conf[rows], lab["target"][rows],
                                                            lab["valid"][rows]),
                       "confidence_pick": pick_rates(conf[rows], lab, rows),
                       "oracle_target": float(lab["target"][rows].any(1).mean()),
                       "oracle_lift": float((lab["lift"] | lab["target"])[rows].any(1).mean()),
                       "confidence_auc_lift_hard": hard_start_auc(conf[rows], lab, rows),
                       "starts": int(has.sum()), "candidates": int(lab["valid"].sum())}
                results[level] = {"reference": ref, "fits": []}
                t.add_row("confidence", "", "", "", "", "", f"{ref['confidence_auc_lift']:.3f}",
                          f"{ref['confidence_auc_lift_hard']:.3f}",
                          f"{ref['confidence_auc_target']:.3f}",
                          f"{ref['confidence_pick'][0]:.3f}", f"{ref['confidence_pick'][1]:.3f}")
            for prior, path, share in itertools.product(args.prior, args.feature_path,
                                                        args.train_share):
                held = {s: np.zeros(lab["valid"].shape, np.float32) for s in steps}
                train_loss, fitted_cases = [], []
                for f in range(args.folds):
                    tr, te = np.nonzero(has & (fold != f))[0], np.nonzero(has & (fold == f))[0]
                    tr = training_cases(tr, case, share, seed=f)
                    fitted_cases.append(len(np.unique(case[tr])))
                    vals, losses = fit_fold(obs, lab["lift"], lab["valid"], tr, te, prior, steps,
                                            args.batch, args.lr, seed=f, path=path,
                                            encoder=not args.no_encoder)
                    for s in steps:
                        held[s][te] = vals[s]
                    train_loss.append(losses)
                rows = np.nonzero(has & scored)[0]
                for s in steps:
                    v = held[s][rows]
                    tl = np.mean([ls[max(s - 50, 0):s] for ls in train_loss]) if s else float("nan")
                    row = {"cloud_radius": radius, "prior": prior, "step": s,
                           "feature_path": path, "encoder": not args.no_encoder,
                           "train_share": share, "train_cases": float(np.mean(fitted_cases)),
                           "auc_lift_hard": hard_start_auc(v, lab, rows),
                           "grasp_geometry": args.grasp_geometry, "train_bce": float(tl),
                           "auc_lift": ranking_auc(v, lab["lift"][rows], lab["valid"][rows]),
                           "auc_target": ranking_auc(v, lab["target"][rows], lab["valid"][rows]),
                           "pick": pick_rates(v, lab, rows),
                           "minus_confidence": pick_vs_confidence(v, lab, rows, case[scored],
                                                                  level)}
                    results[level]["fits"].append(row)
                    t.add_row(f"{radius:g}", f"{prior:g}", f"{path:g}",
                              f"{row['train_cases']:.1f}", str(s), f"{tl:.3f}",
                              f"{row['auc_lift']:.3f}", f"{row['auc_lift_hard']:.3f}",
                              f"{row['auc_target']:.3f}",
                              f"{row['pick'][0]:.3f}", f"{row['pick'][1]:.3f}", paired(row))
            console.log(f"{level} radius {radius:g}: {time.perf_counter() - t0:.0f} s")
            atomic_write_text(out / "critic_fit.json",
                              json.dumps(results, indent=1, default=float) + "\n")
        if args.features:
            results[level]["features"] = feature_fit(level, record[level], more[level], args, t)
            atomic_write_text(out / "critic_fit.json",
                              json.dumps(results, indent=1, default=float) + "\n")
        ref = results[level]["reference"]
        t.caption = (f"{ref['starts']} starts, {ref['candidates']} candidates; oracle: target "
                     f"{ref['oracle_target']:.3f}, lift {ref['oracle_lift']:.3f}")
        console.print(t)
        md += [f"## {level}", "", t.caption, "",
               "| cloud radius m | prior | path | cases fitted | step | train BCE | AUC lift | "
               "AUC lift, hard starts | AUC target | pick: target | pick: lift | "
               "target - confidence pick |",
               "|---|---|---|---|---|---|---|---|---|---|---|---|",
               f"| confidence | | | | | | {ref['confidence_auc_lift']:.3f} | "
               f"{ref['confidence_auc_lift_hard']:.3f} | "
               f"{ref['confidence_auc_target']:.3f} | {ref['confidence_pick'][0]:.3f} | "
               f"{ref['confidence_pick'][1]:.3f} | |"]
        md += [f"| {r['cloud_radius']:g} | {r['prior']:g} | {r.get('feature_path', 0):g} | "
               f"{r['train_cases']:.1f} | {r['step']} | {r['train_bce']:.3f} | "
               f"{r['auc_lift']:.3f} | {r['auc_lift_hard']:.3f} | {r['auc_target']:.3f} | "
               f"{r['pick'][0]:.3f} | {r['pick'][1]:.3f} | {paired(r)} |"
               for r in results[level]["fits"]]
        if args.features:
            r = results[level]["features"]
            md += [f"| features ({args.feature_radius:g} m, logistic) | | | | | | "
                   f"{r['auc_lift']:.3f} | {r['auc_lift_hard']:.3f} | "
                   f"{r['auc_target']:.3f} | {r['pick'][0]:.3f} | "
                   f"{r['pick'][1]:.3f} | {paired(r)} |", "",
                   "Feature fit - confidence pick (paired, bootstrap over cases): target "
                   "{:+.3f} [{:+.3f}, {:+.3f}], lift {:+.3f} [{:+.3f}, {:+.3f}]".format(
                       *r["minus_confidence"]["target"], *r["minus_confidence"]["lift"]), "",
                   "Feature weights (all starts, per unit): " + ", ".join(
                       f"{k} {v:+.3g}" for k, v in r["weights_per_unit"].items())]
            md += ["", *(model_line(x) for x in r.get("model_comparison", []))]
            md += ["", *(f"Fitted on the first set, {transfer_line(x)}" for x in r["transfer"])]
            md += ["", *(f"Without the shape inputs: {transfer_line(x)}"
                         for x in r.get("transfer_without_shape", []))]
            md += ["", *(f"Fitted on {x['sets_fitted']} other set(s), {transfer_line(x)}"
                         for x in r.get("object_set_curve", []))]
            md += ["", *(f"Without the shape inputs, fitted on {x['sets_fitted']} other set(s), "
                         f"{transfer_line(x)}"
                         for x in r.get("object_set_curve_without_shape", []))]
        md += [""]
    atomic_write_text(out / "critic_fit.md", "\n".join(md) + "\n")


if __name__ == "__main__":
    main()
