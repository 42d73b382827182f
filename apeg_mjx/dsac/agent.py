"""The discrete-SAC agent over grasp candidates: parameters, one jittable update, acting.

Observations are dicts of batched arrays with the keys of ``networks.GraspNet``'s inputs:
``cloud`` (B, N, 3), ``cloud_mask`` (B, N), ``grasp_pts`` (B, K, P, 3), ``grasp_feat``
(B, K, F), ``mask`` (B, K). ``grasp_feat[..., -1]`` is the generator's confidence score: the
epsilon-greedy warm-up picks its maximum, and the prior policy that SAC is regularised toward is
its softmax (``DSACConfig.confidence_prior``).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax
from flax import struct

from apeg_mjx.config import check_range, field
from apeg_mjx.dsac import losses
from apeg_mjx.dsac.networks import GraspNet, TwinQ

OBS_KEYS = ("cloud", "cloud_mask", "grasp_pts", "grasp_feat", "mask")


@dataclasses.dataclass(frozen=True)
class DSACConfig:
    gamma: float = field(0.9, "discount per grasp-observe cycle")
    learning_rate: float = field(3e-4, "Adam step size of the actor and critics")
    alpha_learning_rate: float = field(3e-3, "Adam step size of log alpha: with a steady "
                                       "gradient alpha changes by about this share an update")
    tau: float = field(0.005, "Polyak rate of the target critics")
    init_alpha: float = field(0.1, "initial temperature")
    target_entropy_ratio: float = field(0.8, "the temperature's target for the policy's "
                                        "entropy relative to the prior, as a share of log K "
                                        "(K a state's real candidates): KL(pi || pi_0) held at "
                                        "(1 - ratio) log K")
    confidence_prior: float = field(10.0, "the prior policy softmax(w x confidence) that SAC "
                                    "regularises toward, and the actor's starting point "
                                    "(0: uniform, the paper's entropy bonus)")
    feature_path: float = field(0.0, "gain of a linear path from the state-standardised grasp "
                                "features to the actor's and critics' outputs "
                                "(networks.standardise_features; 0: none)")
    encoder: bool = field(True, "the point-cloud encoders and transformer; off: actor and "
                          "critics linear in the grasp features (needs --feature-path)")
    rank_weight: float = field(0.0, "weight of a within-state ranking term of the critics: "
                               "each lifting candidate's value above each other candidate's "
                               "of the same state (logistic, losses.ranking_loss); needs "
                               "--all-candidates; 0: the squared TD error alone")

    def __post_init__(self):
        check_range("DSACConfig.gamma", self.gamma, 0.0, 1.0)
        check_range("DSACConfig.learning_rate", self.learning_rate, 1e-6, 1.0)
        check_range("DSACConfig.alpha_learning_rate", self.alpha_learning_rate, 1e-6, 1.0)
        check_range("DSACConfig.tau", self.tau, 0.0, 1.0)
        check_range("DSACConfig.init_alpha", self.init_alpha, 1e-4, 10.0)
        check_range("DSACConfig.target_entropy_ratio", self.target_entropy_ratio, 0.0, 1.0)
        check_range("DSACConfig.confidence_prior", self.confidence_prior, 0.0, 1000.0)
        check_range("DSACConfig.feature_path", self.feature_path, 0.0, 1000.0)
        check_range("DSACConfig.rank_weight", self.rank_weight, 0.0, 1000.0)
        if not self.encoder and self.feature_path == 0:
            raise ValueError("DSACConfig.encoder=False (--no-encoder) leaves the networks no "
                             "input but the confidence: set feature_path > 0 (--feature-path)")


@struct.dataclass
class AgentState:
    actor: dict
    critic: dict
    target_critic: dict
    log_alpha: jax.Array
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    alpha_opt: optax.OptState
    step: jax.Array


def _inputs(obs):
    return tuple(obs[k] for k in OBS_KEYS)


class DSAC:
    """Networks, optimisers and the update of discrete SAC (formulas in ``losses``)."""

    def __init__(self, cfg: DSACConfig = DSACConfig()):
        self.cfg = cfg
        self.actor_net = GraspNet(confidence_prior=cfg.confidence_prior,
                                  feature_path=cfg.feature_path, encoder=cfg.encoder)
        self.critic_net = TwinQ(feature_path=cfg.feature_path, encoder=cfg.encoder)
        self.opt = optax.adam(cfg.learning_rate)
        self.alpha_opt = optax.adam(cfg.alpha_learning_rate)

    def prior_logits(self, obs):
        """The prior policy's logits (B, K): ``confidence_prior`` x the generator's confidence."""
        return self.cfg.confidence_prior * obs["grasp_feat"][..., -1]

    def logits(self, params, obs):
        return jax.vmap(lambda *x: self.actor_net.apply(params, *x))(*_inputs(obs))

    def q(self, params, obs):
        return jax.vmap(lambda *x: self.critic_net.apply(params, *x))(*_inputs(obs))

    def init(self, rng, obs) -> AgentState:
        """Parameters from one unbatched example observation."""
        ra, rc = jax.random.split(rng)
        example = _inputs(obs)
        actor = self.actor_net.init(ra, *example)
        critic = self.critic_net.init(rc, *example)
        log_alpha = jnp.log(jnp.asarray(self.cfg.init_alpha, jnp.float32))
        return AgentState(actor, critic, critic, log_alpha, self.opt.init(actor),
                          self.opt.init(critic), self.alpha_opt.init(log_alpha),
                          jnp.zeros((), jnp.int32))

    def update(self, st: AgentState, batch) -> tuple[AgentState, dict]:
        """One gradient step of critics, actor and temperature, then Polyak targets."""
        cfg, alpha = self.cfg, jnp.exp(st.log_alpha)
        obs, nxt = batch["obs"], batch["next_obs"]
        next_logits = self.logits(st.actor, nxt)
        tq1, tq2 = self.q(st.target_critic, nxt)
        v_next = losses.soft_value(next_logits, tq1, tq2, nxt["mask"], alpha,
                                   self.prior_logits(nxt))

        others = None
        if "all_reward" in batch:  # every candidate's outcome (TrainConfig.all_candidates)
            tq1s, tq2s = self.q(st.target_critic, obs)
            v_now = losses.soft_value(self.logits(st.actor, obs), tq1s, tq2s, obs["mask"],
                                      alpha, self.prior_logits(obs))
            others = (batch["all_reward"], batch["all_done"], v_now, obs["mask"])

        def critic_fn(p):
            q1, q2 = self.q(p, obs)
            return losses.critic_loss(q1, q2, batch["action"], batch["reward"], batch["done"],
                                      v_next, cfg.gamma, others, cfg.rank_weight)

        c_loss, c_grad = jax.value_and_grad(critic_fn)(st.critic)
        upd, critic_opt = self.opt.update(c_grad, st.critic_opt, st.critic)
        critic = optax.apply_updates(st.critic, upd)
        q1, q2 = self.q(critic, obs)

        def actor_fn(p):
            return losses.actor_loss(self.logits(p, obs), q1, q2, obs["mask"], alpha,
                                     self.prior_logits(obs))

        a_loss, a_grad = jax.value_and_grad(actor_fn)(st.actor)
        upd, actor_opt = self.opt.update(a_grad, st.actor_opt, st.actor)
        actor = optax.apply_updates(st.actor, upd)
        logits = self.logits(actor, obs)
        t_loss, t_grad = jax.value_and_grad(losses.temperature_loss)(
            st.log_alpha, logits, obs["mask"], cfg.target_entropy_ratio, self.prior_logits(obs))
        upd, alpha_opt = self.alpha_opt.update(t_grad, st.alpha_opt, st.log_alpha)
        log_alpha = optax.apply_updates(st.log_alpha, upd)
        target = optax.incremental_update(critic, st.target_critic, cfg.tau)
        info = {"critic_loss": c_loss, "actor_loss": a_loss, "alpha_loss": t_loss,
                "alpha": jnp.exp(log_alpha),
                "entropy": jnp.mean(losses.entropy(logits, obs["mask"])),
                "kl_prior": jnp.mean(losses.kl_to_prior(logits, obs["mask"],
                                                        self.prior_logits(obs)))}
        return AgentState(actor, critic, target, log_alpha, actor_opt, critic_opt, alpha_opt,
                          st.step + 1), info

    def actor_template(self, grasp_features: int = 2):
        """The actor parameters' shapes and dtypes (``jax.ShapeDtypeStruct`` leaves), without
        running or compiling the network: they do not depend on the point or candidate
        counts, so a small example observation gives them; they do on ``grasp_features``
        (``LoopConfig.grasp_features``)."""
        example = {"cloud": jnp.zeros((64, 3)), "cloud_mask": jnp.ones(64, bool),
                   "grasp_pts": jnp.zeros((4, 8, 3)),
                   "grasp_feat": jnp.zeros((4, grasp_features)),
                   "mask": jnp.ones(4, bool)}
        return jax.eval_shape(self.actor_net.init, jax.random.PRNGKey(0), *_inputs(example))

    @staticmethod
    def most_confident(obs):
        """The generator's most confident valid candidate per env (B,): the confidence pick."""
        return jnp.argmax(jnp.where(obs["mask"], obs["grasp_feat"][..., -1], -jnp.inf), -1)

    def greedy(self, actor, obs):
        """The policy's most probable valid candidate per env (B,), from actor parameters."""
        return jnp.argmax(jnp.where(obs["mask"], self.logits(actor, obs), -jnp.inf), -1)

    def act(self, st: AgentState, obs, rng, epsilon=0.0, greedy=False):
        """Actions (B,): with probability epsilon the most confident candidate (warm-up),
        otherwise a sample from the policy (its argmax if ``greedy``, a bool that may be
        traced). Masked candidates are never chosen."""
        logp = losses.masked_log_softmax(self.logits(st.actor, obs), obs["mask"])
        r1, r2 = jax.random.split(rng)
        policy = jnp.where(greedy, self.greedy(st.actor, obs),
                           jax.random.categorical(r1, logp, axis=-1))
        explore = jax.random.uniform(r2, policy.shape) < epsilon
        return jnp.where(explore, self.most_confident(obs), policy)
