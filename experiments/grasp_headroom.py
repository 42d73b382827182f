"""What a better grasp choice can add: every candidate of the start view executed, and the
picks of the policy, the confidence, a random candidate and an oracle scored on the outcomes.

On the packaged cases of each level (or ``--cases``, or ``--bank``: training arrangements of
the level's packaged objects, labels for a fit), for ``--rounds`` rounds, the start of each
case as eval's episodes see it (the same episode keys, so the same depth noise and candidates).
Every valid candidate is then executed alone from that start state on the ``c`` backend, so each
candidate's outcome (lifted / failed / infeasible, and whether the lifted object is the
instruction's target) is known. From those outcomes, per start state:

- ``policy``: the actor's argmax (``--policy``, default the shipped one);
- ``confidence``: the generator's most confident candidate (``joint_confidence``'s pick);
- ``random``: the mean over the valid candidates (a uniform pick, in expectation);
- ``oracle``: a target-lifting candidate if any, else a lifting one (what a perfect critic
  would pick at this decision);
- with ``--critic RUN/checkpoint.msgpack`` (the run that wrote ``--policy``): ``critic``, the
  argmax of its twin critics' min(Q1, Q2), and ``soft``, the argmax of prior logits + Q / alpha
  (the policy SAC's actor is fitted toward, ``dsac.losses``), which tell whether a gap between
  the actor's pick and the oracle's is the critics' or the actor's fit to them;
  ``--soft-alpha`` adds that soft policy's argmax at other temperatures. Each of these
  policies' KL to the prior (``kl_prior``, nats, mean over the starts, with the
  ``target_entropy_ratio`` that would hold it there, 1 - KL / log K) says what temperature
  target lets the actor pick as it does.

The first decision by default; ``--decision D`` measures the D-th instead, at the states where
eval's ``--after-method`` episodes make it (their first D - 1 cycles run as eval runs them;
episodes that lifted the target before are left out), and splits that decision's figures by the
outcome of the attempt before it (``by_previous``) and by whether the scene is at rest when the
camera looks (``by_motion``: every figure again on each subset, ``--at-rest``). Printed per
level: each pick's target success (first-grasp TSR), grasp success and infeasible rate, the
policy's agreement with the confidence pick, and policy - confidence as
``metrics.paired_difference`` computes eval's (pairs by (round, case), bootstrap over cases).
Also each candidate's outcome by its confidence rank, how the rest of a start's candidates are
ranked where the policy's pick lifted and where it failed (``after_pick``), and how well the
policy's logits and the confidence rank a start's candidates by outcome (pairwise, within each
start: 0.5 = chance). Writes ``OUT/grasp_headroom.json`` (every candidate's outcome) and
``OUT/grasp_headroom.md``.

    python experiments/grasp_headroom.py --levels moderate severe --rounds 2 --out runs/headroom
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np
from rich.table import Table

from apeg_mjx import reports
from apeg_mjx.cases import DEFAULT_CASES, load_cases
from apeg_mjx.checkpoint import load_tree
from apeg_mjx.dsac import losses
from apeg_mjx.dsac.agent import OBS_KEYS
from apeg_mjx.env import FAILURE, INFEASIBLE, SUCCESS
from apeg_mjx.io_utils import atomic_write_text
from apeg_mjx.loop import ClosedLoop
from apeg_mjx.methods import METHODS
from apeg_mjx.metrics import ATTEMPT_LETTERS, paired_difference
from apeg_mjx.protocol import EvalConfig, LevelRunner, episode_ids, episode_keys, load_policy

console = reports.console()
CHUNK = 32  # grasps per compiled call (the last chunk padded): one compile per level


def starter(loop, seed: int, nbv):
    """Eval's episode start, jitted: (episode ids (B,), cases (B,)) -> (env states,
    proposals), the keys ``episode_keys`` of ``seed``, the view rule ``nbv`` (B,)."""

    @jax.jit
    def start(ids, cases):
        keys = episode_keys(jax.random.PRNGKey(seed), ids)
        st = jax.vmap(loop.env.reset_to)(keys, cases)
        return st, jax.vmap(loop.propose)(st, keys, nbv)

    return start


def start_states(runner: LevelRunner, rounds: int, seed: int, loop=None):
    """Eval's ``apeg`` starts of every (round, case): (round (N,), case (N,), proposals), in
    batches of ``CHUNK`` starts (the last padded; all at once needs ~28 GB for 300 starts).
    ``loop``: a ``ClosedLoop`` over ``runner``'s env with another ``LoopConfig`` (default the
    runner's); the same keys as eval's (``episode_keys``), the single-view proposal of
    ``LevelRunner._start``."""
    loop = loop or runner.loop
    n = len(runner.scenes)
    rnd, case = np.divmod(np.arange(rounds * n), n)
    ids = episode_ids(rnd, case, n)
    start = starter(loop, seed, jnp.full(CHUNK, METHODS["apeg"][0], jnp.int32))
    N = len(ids)
    idx = np.concatenate([np.arange(N), np.full(-N % CHUNK, N - 1)]).astype(np.int32)
    parts = [jax.device_get(start(jnp.asarray(ids[idx[lo:lo + CHUNK]]),
                                  jnp.asarray(case[idx[lo:lo + CHUNK]], jnp.int32))[1])
             for lo in range(0, len(idx), CHUNK)]
    prop = jax.tree_util.tree_map(lambda *a: np.concatenate(a)[:N], *parts)
    return rnd, case, prop


def level_setup(level: str, rounds: int, policy: str, seed: int, threads: int = 0,
                observe: dict | None = None, decision: int = 1, after_method: str = "apeg",
                cases: str | None = None):
    """Eval's ``apeg`` runner of a level's packaged cases (or the case files in ``cases``,
    made by ``eval --make-cases``) on the ``c`` backend, its policy
    ``policy`` loaded, and the states measured: (runner, actor, (round (N,), case (N,),
    proposals), env states or None, the loop that made the proposals). ``decision`` 1: the
    starts (``start_states``); D > 1: the states ``after_method``'s episodes reach at their
    D-th decision (``later_states``).
    ``observe``: ``LoopConfig`` fields replaced for the returned proposals (another cloud; the
    same candidates), the cycles still run as eval's."""
    cfg = EvalConfig(levels=(level,), methods=("apeg",), rounds=rounds, impl="c",
                     threads=threads, policy=policy, seed=seed)
    runner = LevelRunner(load_cases(cases or DEFAULT_CASES / level), cfg)
    base = runner.loop
    loop = base if not observe else ClosedLoop(
        base.env, np.asarray(base.scores), dataclasses.replace(base.cfg, **observe), base.grid,
        base.grasp)
    rnd, case, prop = start_states(runner, rounds, seed, loop)
    actor = load_policy(cfg.policy_path, runner._actor_template(
        jax.tree_util.tree_map(lambda x: x[:1], prop)))
    if decision == 1:
        return runner, actor, (rnd, case, prop), None, loop
    rnd, case, prop, states = later_states(runner, actor, rounds, seed, decision, after_method,
                                           loop if observe else None)
    return runner, actor, (rnd, case, prop), states, loop


def later_states(runner: LevelRunner, actor, rounds: int, seed: int, decision: int,
                 method: str = "apeg", observe=None):
    """Eval's ``method`` episodes at their ``decision``-th grasp (2: after one cycle), every
    (round, case) that has not lifted its target before it: (round (M,), case (M,), proposals,
    env states), the same keys, views and choices as eval's cycles (``LevelRunner._cycle``;
    apeg: the ``actor``'s argmax, the other non-scanning methods: the confidence pick).
    ``observe``: a ``ClosedLoop`` over the same env with another ``LoopConfig`` whose proposals
    at those states (the same keys) are returned instead; the cycles still run as eval's."""
    loop, agent = runner.loop, runner.agent
    nbv_mode, choice, scan = METHODS[method]
    if scan:
        raise SystemExit(f"--after-method {method}: a scanning method's later starts are not "
                         "supported (its views are fused from a scan)")
    n = len(runner.scenes)
    rnd, case = np.divmod(np.arange(rounds * n), n)
    ids = episode_ids(rnd, case, n)
    nbv = jnp.full(CHUNK, nbv_mode, jnp.int32)
    rng = jax.random.PRNGKey(seed)
    start = starter(loop, seed, nbv)

    @jax.jit
    def cycle(st, prop, ids, k):
        obs = loop.policy_obs(prop)
        a = agent.greedy(actor, obs) if choice == "policy" else agent.most_confident(obs)
        nxt = jax.vmap(loop.env.step)(st, jax.vmap(loop.action)(prop, a))
        keys = episode_keys(jax.random.fold_in(rng, k + 1), ids)
        return nxt, jax.vmap(loop.propose)(nxt, keys, nbv)

    @jax.jit
    def reobserve(st, ids):  # the last cycle's keys
        keys = episode_keys(jax.random.fold_in(rng, decision - 1), ids)
        return jax.vmap(observe.propose)(st, keys, nbv)

    N = len(ids)
    idx = np.concatenate([np.arange(N), np.full(-N % CHUNK, N - 1)]).astype(np.int32)
    parts = []
    for lo in range(0, len(idx), CHUNK):
        ids_c = jnp.asarray(ids[idx[lo:lo + CHUNK]])
        st, prop = start(ids_c, jnp.asarray(case[idx[lo:lo + CHUNK]], jnp.int32))
        live = np.ones(CHUNK, bool)
        for k in range(decision - 1):
            st, prop = cycle(st, prop, ids_c, k)
            live &= ~np.asarray(jax.device_get(st.done))
        if observe is not None:
            prop = reobserve(st, ids_c)
        parts.append(jax.device_get((st, prop, live)))
        console.log(f"{min(lo + CHUNK, N)}/{N} episodes run to decision {decision}")
    st, prop, live = jax.tree_util.tree_map(lambda *a: np.concatenate(a)[:N], *parts)
    keep = lambda x: x[live]  # noqa: E731
    return (rnd[live], case[live], jax.tree_util.tree_map(keep, prop),
            jax.tree_util.tree_map(keep, st))


def read_record(path: str, levels) -> dict:
    """A ``grasp_headroom.json`` holding every one of ``levels``; a clear ``SystemExit``
    naming the file or the missing level otherwise (for the scripts that reuse its labels)."""
    try:
        record = json.loads(pathlib.Path(path).read_text())
    except (OSError, ValueError) as e:
        raise SystemExit(f"{path}: not a readable grasp_headroom.json ({e})") from e
    missing = [lv for lv in levels if lv not in record]
    if missing:
        raise SystemExit(f"--levels {missing}: not in {path} (it has {sorted(record)})")
    return record


def differing_starts(level: str, record: dict, prop) -> np.ndarray:
    """(S,) bool: the starts whose valid candidates in ``prop`` are not exactly those that
    ``record`` executed (another machine's floating point can change a start's candidates)."""
    g = record["grasps"]
    mask = np.asarray(prop.mask)
    executed = np.zeros_like(mask)
    state, cand = np.asarray(g["state"], int), np.asarray(g["candidate"], int)
    if state.size and (state.max() >= len(mask) or cand.max() >= mask.shape[1]):
        raise RuntimeError(f"{level}: the record's grasps index starts beyond these "
                           f"{len(mask)} (is --rounds the record's?)")
    executed[state, cand] = True
    return (executed != mask).any(1)


def recorded_outcomes(level: str, record: dict, prop, tolerate: float = 0.0):
    """(state (G,), candidate (G,), outcome (G,), target lifted (G,)) of one level's record
    (``read_record``'s), in ``execute_all``'s order, for the starts whose valid candidates in
    ``prop`` are exactly the record's executed ones (``differing_starts``); raises if more
    than the share ``tolerate`` of the starts are not (the record was made by another commit,
    seed or round count, so its outcomes are not these starts')."""
    g = record["grasps"]
    differ = differing_starts(level, record, prop)
    if differ.sum() > tolerate * len(differ):
        raise RuntimeError(f"{level}: the recomputed starts' candidates differ from the headroom "
                           f"record's in {int(differ.sum())} of {len(differ)} starts (another "
                           "commit, seed or --rounds made the record)")
    state, cand = np.asarray(g["state"], int), np.asarray(g["candidate"], int)
    keep = ~differ[state]
    order = np.lexsort((cand[keep], state[keep]))
    return (state[keep][order], cand[keep][order],
            np.asarray(g["outcome"], np.int32)[keep][order],
            np.asarray(g["target"], bool)[keep][order])


def outcomes_of(level, record, runner, case, prop, states):
    """Every valid candidate's outcome at every start (``execute_all``'s four arrays): from
    ``record`` where it executed exactly the start's candidates, executed here at the starts
    where it did not (their count is printed; more than half of them: not this record's
    starts, an error)."""
    if record is None:
        return execute_all(runner, case, prop, states=states)
    kept = recorded_outcomes(level, record, prop, tolerate=0.5)
    differ = differing_starts(level, record, prop)
    if not differ.any():
        return kept
    console.print(f"{level}: {int(differ.sum())} of {len(differ)} starts have other candidates "
                  "than the record's; executing those starts' candidates here")
    fresh = execute_all(runner, case, prop.replace(mask=prop.mask & jnp.asarray(differ)[:, None]),
                        states=states)
    both = [np.concatenate([np.asarray(a), np.asarray(b)]) for a, b in zip(kept, fresh)]
    order = np.lexsort((both[1], both[0]))
    return tuple(x[order] for x in both)


def execute_all(runner: LevelRunner, case, prop, offset=None, states=None):
    """Every valid candidate of every start executed alone from the case's start state (or
    from ``states``, one env state a start: ``later_states``'): (state index (G,), candidate
    (G,), outcome (G,), target lifted (G,)). ``offset`` (G, 3), world m: added to each grasp's
    position (a pose error of that size, for ``grasp_sensitivity.py``)."""
    loop, env = runner.loop, runner.loop.env
    state, cand = np.nonzero(np.asarray(prop.mask))
    acts = jax.vmap(loop.action)(jax.tree_util.tree_map(lambda x: x[state], prop),
                                 jnp.asarray(cand))
    if offset is not None:
        acts = acts.replace(pos=acts.pos + jnp.asarray(offset, acts.pos.dtype))

    @jax.jit
    def grasp(keys, cases, act):
        st = jax.vmap(env.reset_to)(keys, cases)
        return grasp_from(st, act)

    @jax.jit
    def grasp_from(st, act):
        out = jax.vmap(env.step)(st, act)
        return out.info["outcome"], out.metrics["target_success"] > 0

    G = len(state)
    pad = -G % CHUNK
    idx = np.concatenate([np.arange(G), np.full(pad, G - 1)]).astype(np.int32)
    outcome, target = np.zeros(G + pad, np.int32), np.zeros(G + pad, bool)
    keys = jax.random.split(jax.random.PRNGKey(1), CHUNK)
    for lo in range(0, G + pad, CHUNK):
        sl = idx[lo:lo + CHUNK]
        act = jax.tree_util.tree_map(lambda x: x[sl], acts)
        o, t = jax.device_get(
            grasp(keys, jnp.asarray(case[state[sl]], jnp.int32), act) if states is None
            else grasp_from(jax.tree_util.tree_map(lambda x: x[state[sl]], states), act))
        outcome[lo:lo + CHUNK], target[lo:lo + CHUNK] = o, t
        console.log(f"{min(lo + CHUNK, G)}/{G} grasps")
    return state, cand, outcome[:G], target[:G]


def choices(runner: LevelRunner, actor, prop):
    """(policy's argmax (N,), confidence pick (N,), policy logits (N, K)) over each start's
    valid candidates."""
    obs = runner.loop.policy_obs(prop)
    agent = runner.agent
    pick = jax.jit(lambda a, o: (agent.greedy(a, o), agent.most_confident(o),
                                 agent.logits(a, o)))
    pol, conf, logits = jax.device_get(pick(actor, obs))
    return np.asarray(pol), np.asarray(conf), np.asarray(logits)


def load_critic(runner: LevelRunner, path: str, prop, part: str = "critic"):
    """(critic parameters, alpha) of a train checkpoint's agent (``part``: ``critic``, or
    ``target_critic``, their Polyak average); its networks must be the ``--policy``'s (its
    ``config.json``), else ``load_tree`` names the mismatching array."""
    ex = runner.example_obs(prop)
    template = runner.agent.critic_net.init(jax.random.PRNGKey(0), *(ex[k] for k in OBS_KEYS))
    here = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    critic = load_tree(path, template, here, "--critic", prefix=f".agent.{part}")[0]
    log_alpha = load_tree(path, np.float32(0), here, "--critic", prefix=".agent.log_alpha")[0]
    return critic, float(np.exp(log_alpha))


def critic_values(runner: LevelRunner, critic, alpha: float, prop, alphas=()) -> dict:
    """Per start (N, K): ``critic`` = min(Q1, Q2), ``soft`` = prior logits + Q / alpha, and
    ``soft@a`` the same at each temperature a of ``alphas`` (what a lower entropy target
    would let the actor pick)."""
    obs = runner.loop.policy_obs(prop)
    q, prior = jax.device_get(jax.jit(lambda c, o: (jnp.minimum(*runner.agent.q(c, o)),
                                                    runner.agent.prior_logits(o)))(critic, obs))
    q, prior = np.asarray(q), np.asarray(prior)
    return {"critic": q, "soft": prior + q / alpha} | {f"soft@{a:g}": prior + q / a
                                                       for a in alphas}


def kl_to_prior_of(runner: LevelRunner, prop, scores: dict) -> dict:
    """Per policy softmax(scores[name]) over each start's valid candidates: its mean KL to
    the agent's prior (nats) and the ``DSACConfig.target_entropy_ratio`` that holds that KL,
    1 - mean KL / mean log K (``dsac.losses.temperature_loss``)."""
    obs = runner.loop.policy_obs(prop)
    prior, mask = jax.jit(runner.agent.prior_logits)(obs), obs["mask"]
    log_k = float(jnp.mean(jnp.log(jnp.maximum(jnp.sum(mask, axis=-1), 1))))
    out = {}
    for name, v in scores.items():
        kl = float(jnp.mean(losses.kl_to_prior(jnp.asarray(v, jnp.float32), mask, prior)))
        out[name] = {"kl": kl, "ratio": 1.0 - kl / log_k if log_k > 0 else float("nan")}
    return out


def ranking_pairs(values, good, valid):
    """Per start (N,): the pairs of a valid candidate with ``good`` outcome and one without,
    and how many of them the values order right (ties half)."""
    wins, pairs = np.zeros(len(values)), np.zeros(len(values))
    for i, (v, g, m) in enumerate(zip(values, good, valid)):
        d = v[m & g][:, None] - v[m & ~g][None, :]
        wins[i], pairs[i] = (d > 0).sum() + 0.5 * (d == 0).sum(), d.size
    return wins, pairs


def ranking_auc(values, good, valid) -> float:
    """How often, within one start, a candidate with ``good`` outcome got a higher value than
    a valid one without (ties half), pooled over the starts' pairs (``ranking_pairs``): 0.5 =
    no better than chance at telling a start's candidates apart, NaN where no start has both
    kinds."""
    wins, pairs = ranking_pairs(values, good, valid)
    return wins.sum() / pairs.sum() if pairs.sum() else float("nan")


def score(level, rnd, case, prop, pol, conf, logits, state, cand, outcome, target,
          values=None) -> dict:
    """Per-pick rates over the starts with a candidate, and policy - confidence (paired);
    ``values``: more scores (name: (N, K)) whose argmax over valid candidates is a pick too,
    each scored the same way and paired against the confidence pick."""
    mask = np.asarray(prop.mask)
    N, K = mask.shape
    out = np.full((N, K), -1)
    hit = np.zeros((N, K), bool)
    out[state, cand], hit[state, cand] = outcome, target
    has = mask.any(1)
    lift = out == SUCCESS
    rows, rates = [], {}
    values = values or {}
    picks = {"policy": pol, "confidence": conf}
    picks |= {n: np.argmax(np.where(mask, v, -np.inf), 1) for n, v in values.items()}
    for name, k in picks.items():
        i = np.arange(N)
        rates[name] = {"target": hit[i, k][has].mean(), "lift": lift[i, k][has].mean(),
                       "infeasible": (out[i, k] == INFEASIBLE)[has].mean()}
        rows += [{"level": level, "method": name, "round": int(rnd[j]), "case": int(case[j]),
                  "target_success": float(hit[j, k[j]]), "grasp_successes": float(lift[j, k[j]]),
                  "grasps": 1.0} for j in np.nonzero(has)[0]]
    valid = out >= 0
    per = lambda a: (a.sum(1)[has] / valid.sum(1)[has]).mean()  # noqa: E731
    rates["random"] = {"target": per(hit), "lift": per(lift), "infeasible": per(out == INFEASIBLE)}
    any_hit, any_lift = hit.any(1)[has], lift.any(1)[has]
    rates["oracle"] = {"target": any_hit.mean(), "lift": (any_hit | any_lift).mean(),
                       # starts whose every candidate is infeasible
                       "infeasible": (~((out == SUCCESS) | (out == FAILURE)).any(1))[has].mean()}
    diff = paired_difference(rows, "policy", "confidence", level)
    more = {n: paired_difference(rows, n, "confidence", level) for n in values}
    # outcome of each candidate by its confidence rank within its start
    sc = np.where(mask, np.asarray(prop.score), -np.inf)
    rank = np.argsort(np.argsort(-sc, axis=1), axis=1)
    by_rank = []
    for r in range(min(5, K)):
        m = valid & (rank == r)
        if m.sum():
            by_rank.append({"rank": r + 1, "grasps": int(m.sum()), "target": hit[m].mean(),
                            "lift": lift[m].mean(), "infeasible": (out[m] == INFEASIBLE).mean()})
    auc = {f"{name}_{what}": ranking_auc(v, good, valid)
           for name, v in (("policy", logits), ("confidence", np.asarray(prop.score)),
                           *values.items())
           for what, good in (("lift", lift), ("target", hit))}
    return {"starts": int(has.sum()), "candidates": int(valid.sum()), "ranking_auc": auc,
            "agreement": float((pol == conf)[has].mean()), "rates": rates,
            "policy_minus_confidence": diff, "by_rank": by_rank,
            "minus_confidence": more}


def fastest_speeds(env, data):
    """The fastest object's linear (m/s, ``GraspEnv.fastest_object_speed``: the env's own rest
    test) and angular (rad/s) speed per state of the batch ``data``: how still the scene is
    when the camera looks (free joints' velocities, world frame)."""
    lin = np.asarray(jax.jit(jax.vmap(env.fastest_object_speed))(data))
    qvel, vadr = np.asarray(data.qvel), np.asarray(env.object_vadr)
    ang = np.stack([np.linalg.norm(qvel[:, a + 3:a + 6], axis=1) for a in vadr], 1).max(1)
    return lin, ang


def score_groups(groups: dict, level, rnd, case, prop, pol, conf, logits, state, cand, outcome,
                 target, values=None) -> dict:
    """``score`` over each group of starts (name: start indices (M,)): the same picks, rates,
    ranking AUCs and paired differences on that subset alone; groups without a start left
    out."""
    values = values or {}
    out = {}
    for name, ids in groups.items():
        ids = np.asarray(ids, int)
        sel = np.isin(state, ids)
        if not sel.any():
            continue
        renum = np.full(len(pol), -1)
        renum[ids] = np.arange(len(ids))
        sub = lambda x: np.asarray(x)[ids]  # noqa: E731
        out[name] = score(level, rnd[ids], case[ids], jax.tree_util.tree_map(sub, prop),
                          pol[ids], conf[ids], logits[ids], renum[state[sel]], cand[sel],
                          outcome[sel], target[sel], {n: v[ids] for n, v in values.items()})
    return out


def ranking_after_pick(pick, state, cand, outcome, valid, values: dict) -> dict:
    """Within-start ranking AUC (lift) of the candidates other than ``pick`` (N,), per value
    (name: (N, K)), over the starts where the pick lifted an object and where it did not:
    whether a ranking that chose a failing grasp still orders the rest of that start (what a
    later decision after a failure inherits), or is less informative exactly there."""
    N, K = valid.shape
    out = np.full((N, K), -1)
    out[state, cand] = outcome
    lift = out == SUCCESS
    picked_lift = lift[np.arange(N), pick]
    rest = valid & (out >= 0) & (np.arange(K)[None, :] != pick[:, None])
    res = {}
    for name, m in (("pick lifted", picked_lift), ("pick failed", ~picked_lift & valid.any(1))):
        res[name] = {"starts": int(m.sum()), "candidates": int(rest[m].sum()),
                     "lift": float(lift[m][rest[m]].mean()) if rest[m].any() else float("nan")}
        res[name] |= {f"auc_{n}": ranking_auc(v[m], lift[m], rest[m]) for n, v in values.items()}
    return res


def by_previous(previous, state, cand, outcome, target, pol, conf) -> dict:
    """At a later decision, per outcome letter of the attempt before it (``previous`` (N,),
    ``env`` outcome codes of the states): the starts, their candidates' rates (target lifted,
    any lifted, infeasible), the policy's, the confidence's and the oracle's lift over those
    starts: whether what happened just before (an object removed, a failed grasp) changes how
    graspable and how well ranked the next candidates are."""
    lifts = outcome == SUCCESS
    picked = {(int(s), int(c)): bool(x) for s, c, x in zip(state, cand, lifts)}
    out = {}
    for code in np.unique(previous):
        ids = np.nonzero(previous == code)[0]
        m = np.isin(state, ids)
        if not m.any():
            continue
        starts = [i for i in ids if (state == i).any()]
        out[ATTEMPT_LETTERS[int(code)]] = {
            "starts": len(starts), "candidates": int(m.sum()),
            "target": float((lifts & target)[m].mean()), "lift": float(lifts[m].mean()),
            "infeasible": float((outcome[m] == INFEASIBLE).mean()),
            "policy_lift": float(np.mean([picked.get((i, int(pol[i])), False) for i in starts])),
            "confidence_lift": float(np.mean([picked.get((i, int(conf[i])), False)
                                              for i in starts])),
            "oracle_lift": float(np.mean([lifts[state == i].any() for i in starts]))}
    return out


def training_bank(level: str, seed: int, count: int, stratified: bool, folder) -> pathlib.Path:
    """``count`` settled training arrangements of ``level``'s packaged objects, train's bank of
    ``TrainConfig(seed=seed, object_set=level)`` (``train.bank_scenes``: its training seeds,
    above every case set's; read back from ``folder`` where it holds them), its training part
    copied to ``folder/cases`` as case files; returns that folder. ``SystemExit`` naming the
    flag where the count is outside train's range."""
    import shutil

    from apeg_mjx.cases import LEVELS
    from apeg_mjx.train import SCENES, bank_scenes
    from apeg_mjx.trainer import TrainConfig

    try:
        cfg = TrainConfig(objects=LEVELS[level], clutter=level, object_set=level, scenes=count,
                          eval_scenes=1, seed=seed, stratified=stratified, out=str(folder))
    except ValueError as e:
        raise SystemExit(f"--bank {seed} {count}: {e}") from e
    bank_scenes(cfg)
    cases = pathlib.Path(folder) / "cases"
    cases.mkdir(parents=True, exist_ok=True)
    for stale in cases.glob("case_*.txt"):  # an earlier count's
        stale.unlink()
    for k in range(count):
        shutil.copy(pathlib.Path(folder) / SCENES / f"case_{k:04d}.txt", cases)
    return cases


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--levels", nargs="+", default=["moderate"], choices=["moderate", "severe"])
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--policy", default="shipped", help="a policy.msgpack or 'shipped'")
    p.add_argument("--threads", type=int, default=0, help="c backend threads (0 = all)")
    p.add_argument("--seed", type=int, default=0, help="eval's noise seed")
    p.add_argument("--outcomes", metavar="JSON",
                   help="a grasp_headroom.json of the same starts (commit, seed, rounds): its "
                        "outcomes are reused instead of executing every candidate again (a "
                        "start whose candidates here are not the record's is executed anew)")
    p.add_argument("--critic", metavar="CHECKPOINT",
                   help="the checkpoint.msgpack of the run that wrote --policy: its critics' "
                        "argmax and the soft policy prior + Q / alpha are scored as picks too")
    p.add_argument("--target-critic", action="store_true",
                   help="with --critic, score the target critics (the critics' Polyak average, "
                   "what the TD targets use) instead of the critics")
    p.add_argument("--soft-alpha", type=float, nargs="*", default=[], metavar="ALPHA",
                   help="with --critic, also the soft policy's argmax at these temperatures")
    p.add_argument("--decision", type=int, default=1,
                   help="the episodes' decision measured: 1 the first grasp, 2 the one after "
                        "it (of the episodes that have not lifted the target yet), ...")
    p.add_argument("--after-method", default="apeg", choices=sorted(METHODS),
                   help="with --decision > 1: the method whose cycles lead there (apeg: the "
                        "--policy's argmax)")
    p.add_argument("--cases", metavar="DIR",
                   help="the case files of one level (eval --make-cases DIR/LEVEL) instead of "
                        "the packaged ones; with one --levels")
    p.add_argument("--bank", type=int, nargs=2, metavar=("SEED", "COUNT"),
                   help="instead of case files: COUNT training arrangements of the level's "
                        "packaged objects, drawn as train's bank with --seed SEED --object-set "
                        "LEVEL (its training seeds, none a case set's), settled on every core "
                        "into OUT/bank/ (read back there when it holds them); with one --levels")
    p.add_argument("--bank-stratified", action="store_true",
                   help="with --bank: a third of the arrangements in each occlusion stratum, as "
                        "train --stratified")
    p.add_argument("--at-rest", type=float, default=0.01, metavar="M/S",
                   help="with --decision > 1: a state whose fastest object is at most this "
                        "fast is at rest (by_motion splits the decision's figures by it)")
    p.add_argument("--out", default="runs/grasp_headroom")
    args = p.parse_args(argv)
    if not 1 <= args.decision <= 10:
        raise SystemExit(f"--decision {args.decision}: allowed 1 to 10 (eval's attempt limit)")
    if args.cases and len(args.levels) != 1:
        raise SystemExit(f"--cases {args.cases}: one level's case files; give one --levels, "
                         f"not {args.levels}")
    if args.bank:
        flag = f"--bank {' '.join(map(str, args.bank))}"
        if args.cases:
            raise SystemExit(f"{flag}: its arrangements replace the case files; drop --cases "
                             f"{args.cases}")
        if len(args.levels) != 1:
            raise SystemExit(f"{flag}: one level's arrangements; give one --levels, not "
                             f"{args.levels}")
        args.cases = str(training_bank(args.levels[0], *args.bank, args.bank_stratified,
                                       pathlib.Path(args.out) / "bank"))
    record = read_record(args.outcomes, args.levels) if args.outcomes else None
    for level in args.levels if record else ():
        made = (record[level].get("decision", 1), record[level].get("after_method", "apeg"))
        if made[0] != args.decision or (args.decision > 1 and made[1] != args.after_method):
            raise SystemExit(f"--outcomes {args.outcomes}: its {level} record is of decision "
                             f"{made[0]} after {made[1]}, not --decision {args.decision} "
                             f"--after-method {args.after_method}")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results, md = {}, []
    for level in args.levels:
        t0 = time.perf_counter()
        runner, actor, (rnd, case, prop), states, _ = level_setup(
            level, args.rounds, args.policy, args.seed, args.threads, decision=args.decision,
            after_method=args.after_method, cases=args.cases)
        pol, conf, logits = choices(runner, actor, prop)
        values = None
        if args.critic:
            critic, alpha = load_critic(runner, args.critic, prop,
                                        "target_critic" if args.target_critic else "critic")
            values = critic_values(runner, critic, alpha, prop, args.soft_alpha)
        state, cand, outcome, target = outcomes_of(
            level, record[level] if record else None, runner, case, prop, states)
        res = score(level, rnd, case, prop, pol, conf, logits, state, cand, outcome, target,
                    values)
        valid = np.asarray(prop.mask)
        policies = {n: v for n, v in (values or {}).items() if n != "critic"}  # Q: no policy
        res["kl_prior"] = kl_to_prior_of(runner, prop, {"policy": logits, **policies})
        res["after_pick"] = ranking_after_pick(
            pol, state, cand, outcome, valid,
            {"policy": logits, "confidence": np.asarray(prop.score), **(values or {})})
        if states is not None:
            res["by_previous"] = by_previous(np.asarray(states.info["outcome"]), state, cand,
                                             outcome, target, pol, conf)
            speed = fastest_speeds(runner.loop.env, states.data)[0]
            res["by_motion"] = score_groups(
                {"at rest": np.nonzero(speed <= args.at_rest)[0],
                 "moving": np.nonzero(speed > args.at_rest)[0]},
                level, rnd, case, prop, pol, conf, logits, state, cand, outcome, target, values)
            for r in res["by_motion"].values():
                r.pop("by_rank")
        res["seconds"] = time.perf_counter() - t0
        res["decision"], res["after_method"] = args.decision, args.after_method
        res["cases"] = args.cases
        if args.bank:
            res["bank"] = {"seed": args.bank[0], "count": args.bank[1],
                           "stratified": args.bank_stratified}
        res["grasps"] = {"state": state.tolist(), "candidate": cand.tolist(),
                         "outcome": outcome.tolist(), "target": target.tolist(),
                         "round": rnd.tolist(), "case": case.tolist(),
                         "policy": pol.tolist(), "confidence": conf.tolist()}
        results[level] = res
        atomic_write_text(out / "grasp_headroom.json",
                          json.dumps(results, indent=1, default=float) + "\n")
        which = ("the first decision" if args.decision == 1 else
                 f"decision {args.decision} of {args.after_method}'s episodes")
        t = Table(title=f"{level}: {which}, {res['starts']} starts ({args.rounds} "
                        f"rounds x {len(runner.scenes)} cases), {res['candidates']} candidates "
                        "executed; policy = confidence pick in "
                        f"{res['agreement']:.0%} of starts")
        for c in ("pick", "target lifted", "any object lifted", "infeasible"):
            t.add_column(c, justify="right")
        for name, r in res["rates"].items():
            t.add_row(name, f"{r['target']:.3f}", f"{r['lift']:.3f}", f"{r['infeasible']:.3f}")
        console.print(t)
        d = res["policy_minus_confidence"]
        at = "first grasp" if args.decision == 1 else f"grasp {args.decision}"
        line = (f"{level}: policy - confidence, {at}: target {d['TSR'][0]:+.3f} "
                f"[{d['TSR'][1]:+.3f}, {d['TSR'][2]:+.3f}], lift {d['GSR'][0]:+.3f} "
                f"[{d['GSR'][1]:+.3f}, {d['GSR'][2]:+.3f}] ({d['pairs']} pairs, "
                f"{d['clusters']} cases; {res['seconds']:.0f} s)")
        auc = res["ranking_auc"]
        line += ("; within a start, a lifting candidate ranked above a failing one by the "
                 f"policy {auc['policy_lift']:.2f}, by the confidence {auc['confidence_lift']:.2f} "
                 f"(target-lifting: {auc['policy_target']:.2f} / {auc['confidence_target']:.2f}; "
                 "0.5 = chance)")
        for n, dn in res["minus_confidence"].items():
            line += (f"\n{level}: {n} - confidence, {at}: target {dn['TSR'][0]:+.3f} "
                     f"[{dn['TSR'][1]:+.3f}, {dn['TSR'][2]:+.3f}], lift {dn['GSR'][0]:+.3f} "
                     f"[{dn['GSR'][1]:+.3f}, {dn['GSR'][2]:+.3f}]; ranking AUC lift "
                     f"{auc[n + '_lift']:.2f}, target {auc[n + '_target']:.2f}")
        line += f"\n{level}: KL to the prior (nats; the target_entropy_ratio that holds it): " + \
            ", ".join(f"{n} {k['kl']:.2f} ({k['ratio']:.2f})" for n, k in res["kl_prior"].items())
        console.print(line)
        rank = Table(title=f"{level}: each candidate's outcome by its confidence rank")
        for c in ("rank", "grasps", "target lifted", "any lifted", "infeasible"):
            rank.add_column(c, justify="right")
        for r in res["by_rank"]:
            rank.add_row(str(r["rank"]), str(r["grasps"]), f"{r['target']:.3f}",
                         f"{r['lift']:.3f}", f"{r['infeasible']:.3f}")
        console.print(rank)
        aft = Table(title=f"{level}: the rest of a start's candidates, ranked (AUC, lift), by "
                          "whether the policy's pick lifted")
        names = [k[4:] for k in next(iter(res["after_pick"].values())) if k.startswith("auc_")]
        for c in ("policy's pick", "starts", "other candidates", "their lift",
                  *(f"AUC {n}" for n in names)):
            aft.add_column(c, justify="right")
        for k, r in res["after_pick"].items():
            aft.add_row(k, str(r["starts"]), str(r["candidates"]), f"{r['lift']:.3f}",
                        *(f"{r['auc_' + n]:.2f}" for n in names))
        console.print(aft)
        if "by_previous" in res:
            prev = Table(title=f"{level}: grasp {args.decision} by the outcome of the attempt "
                               "before it (S: another object lifted, F: failed, I: infeasible)")
            for c in ("before", "starts", "candidates", "target lifted", "any lifted",
                      "infeasible", "policy's lift", "confidence's lift", "oracle's lift"):
                prev.add_column(c, justify="right")
            for k, r in res["by_previous"].items():
                prev.add_row(k, str(r["starts"]), str(r["candidates"]),
                             *(f"{r[c]:.3f}" for c in ("target", "lift", "infeasible",
                                                       "policy_lift", "confidence_lift",
                                                       "oracle_lift")))
            console.print(prev)
            mot = Table(title=f"{level}: grasp {args.decision} by how still the scene is when "
                              f"the camera looks (at rest: no object faster than "
                              f"{args.at_rest:g} m/s)")
            names = ["policy", *(values or {})]
            for c in ("scene", "starts", "candidates", "oracle's lift", "confidence's lift",
                      *(f"{n}'s lift" for n in names), "AUC lift: confidence",
                      *(f"AUC {n}" for n in names)):
                mot.add_column(c, justify="right")
            for k, r in res["by_motion"].items():
                ra, auc = r["rates"], r["ranking_auc"]
                mot.add_row(k, str(r["starts"]), str(r["candidates"]),
                            f"{ra['oracle']['lift']:.3f}", f"{ra['confidence']['lift']:.3f}",
                            *(f"{ra[n]['lift']:.3f}" for n in names),
                            f"{auc['confidence_lift']:.2f}",
                            *(f"{auc[n + '_lift']:.2f}" for n in names))
            console.print(mot)
        md += [f"## {level}", "", "| pick | target lifted | any lifted | infeasible |",
               "|---|---|---|---|"]
        md += [f"| {n} | {r['target']:.3f} | {r['lift']:.3f} | {r['infeasible']:.3f} |"
               for n, r in res["rates"].items()]
        md += ["", line, ""]
    atomic_write_text(out / "grasp_headroom.md", "\n".join(md) + "\n")


if __name__ == "__main__":
    main()
