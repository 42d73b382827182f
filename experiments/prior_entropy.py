"""How peaked the actor's confidence prior is on training proposals: entropy of softmax(w * c)
over each env's real candidates (c the generator's confidence), against the weight w.

SAC is regularised toward this prior and an untrained actor is it (logits = w * c); this
shows how sharp it is for each weight: which share of log K its entropy is, and how much of
the probability its most confident candidate gets.

    python experiments/prior_entropy.py --objects 20 --clutter moderate

Prints a table: per weight, the mean entropy (nats), its mean share of log K and the mean
probability of the most confident candidate, over the envs with at least two candidates.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

WEIGHTS = (0.0, 2.0, 5.0, 10.0, 20.0, 40.0)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", type=int, default=20)
    ap.add_argument("--clutter", default="moderate", choices=("moderate", "severe"))
    ap.add_argument("--envs", type=int, default=32, help="start states (one proposal each)")
    args = ap.parse_args()

    from apeg_mjx.dsac import losses
    from apeg_mjx.env import EnvConfig
    from apeg_mjx.trainer import TrainConfig, Trainer

    t = time.perf_counter()
    cfg = TrainConfig(num_envs=args.envs, objects=args.objects, clutter=args.clutter,
                      scenes=8, eval_scenes=1)
    trainer = Trainer(cfg, env_cfg=EnvConfig(impl="c"))
    _, prop = trainer.start(jax.random.PRNGKey(0), False)
    obs = trainer.loop.policy_obs(prop)
    mask = np.asarray(obs["mask"])
    conf = np.asarray(obs["grasp_feat"][..., -1])
    k = mask.sum(-1)
    many = k > 1
    print(f"{args.envs} start proposals, {args.objects} objects ({args.clutter}), "
          f"{time.perf_counter() - t:.0f} s; real candidates per env: median {np.median(k):.0f}, "
          f"range {k.min()}-{k.max()}, {np.sum(~many)} with fewer than 2")
    gap = [np.diff(np.sort(conf[i][mask[i]])[-2:])[0] for i in np.flatnonzero(many)]
    print(f"confidence of the real candidates: mean {conf[mask].mean():.3f}; "
          f"top-1 minus top-2, mean over envs {np.mean(gap):.3f}")
    print(f"{'weight':>7} {'entropy':>8} {'/ log K':>8} {'top-1 p':>8}")
    for w in WEIGHTS:
        logits = jnp.asarray(w * conf)
        h = np.asarray(losses.entropy(logits, jnp.asarray(mask)))
        p = np.exp(np.asarray(losses.masked_log_softmax(logits, jnp.asarray(mask))))
        top = np.max(np.where(mask, p, 0.0), -1)
        print(f"{w:7.1f} {h[many].mean():8.3f} {np.mean(h[many] / np.log(k[many])):8.3f} "
              f"{top[many].mean():8.3f}")


if __name__ == "__main__":
    main()
