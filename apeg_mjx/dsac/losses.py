"""Discrete SAC (Christodoulou 2019) over K grasp candidates, every expectation an exact sum,
regularised toward a prior policy.

Shapes: a batch of B states, K candidate grasps each; ``mask`` (B, K) is True for real
candidates (K may vary per state), and every sum over actions runs over real ones only.

The regulariser of each action is ``log pi(a|s) - r(s, a)`` with ``r = log(K pi_0(a|s))``, the
prior policy pi_0's log-probability relative to uniform (``prior_logits`` give pi_0; none =
uniform, r = 0: the paper's entropy bonus exactly). Its optimal policy is
pi ~ pi_0 exp(Q / alpha): where the critic cannot tell candidates apart, the prior's ranking
stands; where it can, its values decide.

- V(s') = sum_a pi(a|s') [min(Q1', Q2')(s', a) - alpha (log pi(a|s') - r(s', a))]   (target critics)
- critic: sum_i mean_B (Q_i(s, a) - (r + gamma (1 - done) V(s')))^2; with every candidate's
  outcome known (``critic_loss``'s ``others``), also the candidates not taken, and optionally
  a within-state ranking term (``ranking_loss``)
- actor: mean_B sum_a pi(a|s) [alpha (log pi(a|s) - r(s, a)) - min(Q1, Q2)(s, a)]
- temperature: mean_B sum_a pi(a|s) [-log_alpha (log pi(a|s) - r(s, a) + H_target)], gradient on
  log_alpha (the usual parametrisation of alpha = exp(log_alpha)); H_target = -c log(1 / K) (the
  paper's c = 0.98; the agent's is ``DSACConfig.target_entropy_ratio``). It holds the policy's
  entropy relative to the prior, log K - KL(pi || pi_0), at H_target, i.e. KL(pi || pi_0) at
  (1 - c) log K; with the uniform prior that is the paper's entropy target exactly.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

TARGET_ENTROPY_SCALE = 0.98


def target_entropy(num_actions, ratio=TARGET_ENTROPY_SCALE) -> jax.Array:
    """-ratio log(1/K) = ratio log K nats for K candidates (the paper: ratio 0.98)."""
    return -ratio * jnp.log(1.0 / jnp.asarray(num_actions, jnp.float32))


def masked_log_softmax(logits, mask):
    """log pi over the real candidates; masked ones get probability exactly 0 (log = -inf)."""
    logits = jnp.where(mask, logits, -jnp.inf)
    return jax.nn.log_softmax(logits, axis=-1)


def _probs_and_logs(logits, mask):
    logp = masked_log_softmax(logits, mask)
    p = jnp.where(mask, jnp.exp(logp), 0.0)
    return p, jnp.where(mask, logp, 0.0)  # 0 * log 0 terms are 0, never NaN


def prior_relative(prior_logits, mask):
    """r = log(K pi_0) (B, K) over the real candidates, 0 on masked ones; 0 everywhere for
    ``prior_logits=None`` (a uniform prior)."""
    if prior_logits is None:
        return jnp.zeros(mask.shape, jnp.float32)
    logp0 = masked_log_softmax(prior_logits, mask)
    k = jnp.sum(mask, axis=-1, keepdims=True).astype(jnp.float32)
    return jnp.where(mask, logp0 + jnp.log(jnp.maximum(k, 1.0)), 0.0)


def soft_value(target_logits, q1_target, q2_target, mask, alpha, prior_logits=None):
    """V(s') (B,) from the policy and the target critics at the next states."""
    p, logp = _probs_and_logs(target_logits, mask)
    q = jnp.where(mask, jnp.minimum(q1_target, q2_target), 0.0)
    return jnp.sum(p * (q - alpha * (logp - prior_relative(prior_logits, mask))), axis=-1)


def ranking_loss(q, lifted, mask):
    """Within-state pairwise ranking of one critic's values (B, K): per state, the mean over
    pairs (j lifted, k real and not lifted) of softplus(Q_k - Q_j), i.e. the logistic loss of
    ranking each lifting candidate above each other one; then the mean over states that hold
    such a pair (0 where none does). Units: Q in reward units, so a gap of a few units is a
    confident order. Why: the argmax needs the order within a state, which the squared TD error
    leaves to a small difference between large values."""
    lose = mask & ~lifted
    pair = (lifted & mask)[:, :, None] & lose[:, None, :]
    gap = q[:, None, :] - q[:, :, None]  # [b, j, k] = Q_k - Q_j
    per_state = jnp.sum(jnp.where(pair, jax.nn.softplus(gap), 0.0), axis=(1, 2))
    n = jnp.sum(pair, axis=(1, 2))
    has = n > 0
    return jnp.sum(jnp.where(has, per_state / jnp.maximum(n, 1), 0.0)) / jnp.maximum(
        jnp.sum(has), 1)


def critic_loss(q1, q2, action, reward, done, next_value, gamma, others=None, rank_weight=0.0):
    """Sum over the twin critics of the mean squared TD error at the taken actions.

    ``others`` = (reward (B, K), done (B, K), value (B,), mask (B, K)): the outcomes of every
    candidate executed alone from the same states. The candidates not taken add their mean
    squared error to y = r + gamma (1 - done) V(s), the state's own soft value standing in
    for the state after them (exact for an infeasible grasp, which changes nothing; close
    for a failed one), the two terms weighted equally. With them, ``rank_weight`` > 0 adds
    that many times each critic's ``ranking_loss`` of lifting candidates (reward > 0; the
    taken one's from ``reward``) above the others of its state."""
    y = jax.lax.stop_gradient(reward + gamma * (1.0 - done) * next_value)
    q1a = jnp.take_along_axis(q1, action[:, None], axis=-1)[:, 0]
    q2a = jnp.take_along_axis(q2, action[:, None], axis=-1)[:, 0]
    loss = jnp.mean((q1a - y) ** 2) + jnp.mean((q2a - y) ** 2)
    if others is None:
        return loss
    r_all, d_all, value, mask = others
    y_all = jax.lax.stop_gradient(r_all + gamma * (1.0 - d_all) * value[:, None])
    w = mask & (jnp.arange(q1.shape[-1])[None, :] != action[:, None])
    err = jnp.where(w, (q1 - y_all) ** 2 + (q2 - y_all) ** 2, 0.0)
    loss = loss + jnp.sum(err) / jnp.maximum(jnp.sum(w), 1)
    if rank_weight:
        taken = jnp.arange(q1.shape[-1])[None, :] == action[:, None]
        lifted = jnp.where(taken, reward[:, None] > 0, r_all > 0)
        loss = loss + rank_weight * (ranking_loss(q1, lifted, mask)
                                     + ranking_loss(q2, lifted, mask))
    return loss


def actor_loss(logits, q1, q2, mask, alpha, prior_logits=None):
    p, logp = _probs_and_logs(logits, mask)
    q = jax.lax.stop_gradient(jnp.where(mask, jnp.minimum(q1, q2), 0.0))
    r = prior_relative(prior_logits, mask)
    return jnp.mean(jnp.sum(p * (alpha * (logp - r) - q), axis=-1))


def temperature_loss(log_alpha, logits, mask, ratio=TARGET_ENTROPY_SCALE, prior_logits=None):
    """Loss on log_alpha; H_target from each state's own number of real candidates. Its
    gradient is (log K - KL(pi || pi_0)) - H_target: alpha rises while the policy is further from
    the prior than (1 - ratio) log K nats and falls while it is closer. (A plain entropy target
    beside a prior regulariser has the prior as its fixed point: where the policy is sharper
    than the target, alpha rises, which pulls the policy back to the prior, never to the
    target's entropy.)"""
    p, logp = _probs_and_logs(jax.lax.stop_gradient(logits), mask)
    r = prior_relative(prior_logits, mask)
    h_target = target_entropy(jnp.sum(mask, axis=-1), ratio)
    return jnp.mean(jnp.sum(p * (-log_alpha * (logp - r + h_target[:, None])), axis=-1))


def kl_to_prior(logits, mask, prior_logits=None):
    """KL(pi || pi_0) per state (B,), nats, over the real candidates; what the temperature
    holds at (1 - ratio) log K."""
    p, logp = _probs_and_logs(logits, mask)
    k = jnp.maximum(jnp.sum(mask, axis=-1).astype(jnp.float32), 1.0)
    return jnp.sum(p * (logp - prior_relative(prior_logits, mask)), axis=-1) + jnp.log(k)


def entropy(logits, mask):
    p, logp = _probs_and_logs(logits, mask)
    return -jnp.sum(p * logp, axis=-1)
