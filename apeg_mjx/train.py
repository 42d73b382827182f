"""``python -m apeg_mjx.train``: the grasp-wise discrete-SAC policy trained in parallel MJX scenes.

Every iteration is one grasp-observe cycle in each of ``num_envs`` envs, compiled as one
function: the policy (epsilon-greedy, guided by the generator's confidence during warm-up)
picks a candidate per env, the envs execute it and move the camera to the next best view
(``--nbv``), the transitions go into the on-device replay buffer, ended episodes restart on
another scene of the bank, and ``updates_per_iteration`` SAC updates run. An episode ends when
a target was grasped or after ``objects // 2`` cycles (treated as terminal: the paper's task
has that horizon).

Written to ``--out``: ``config.json``, ``metrics.jsonl`` (one line per iteration),
``learning_curve.png``, ``checkpoint.msgpack`` (the whole training state: agent, optimiser,
replay buffer, envs, RNG; written atomically every ``checkpoint_every`` iterations and at the
end) and ``policy.msgpack`` (actor parameters, for ``eval``). ``--resume`` continues from the
checkpoint to the same result as an uninterrupted run with the same flags.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization, struct

from apeg_mjx.config import add_flags, check_choice, check_range, field, from_flags
from apeg_mjx.dsac import replay
from apeg_mjx.dsac.agent import DSAC, AgentState, DSACConfig
from apeg_mjx.env import (INFEASIBLE, NO_GRASP, SUCCESS, EnvConfig, State, compact_state,
                          expand_state)
from apeg_mjx.io_utils import atomic_write_bytes, atomic_write_text, enable_jax_cache
from apeg_mjx.loop import ClosedLoop, LoopConfig, Proposal
from apeg_mjx.sharding import (DistConfig, agreed, check_divisible, env_sharding, initialize,
                               is_main_process, load_tree, make_mesh, replicated, save_tree,
                               to_host, traced_in_mesh)

CHECKPOINT, POLICY, METRICS, CURVE = ("checkpoint.msgpack", "policy.msgpack", "metrics.jsonl",
                                      "learning_curve.png")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """The training run. Defaults: a small run that shows the loop working (8 envs of 4
    objects, 8 iterations: minutes on a CPU; see the README); a GPU run takes thousands of envs and more objects and iterations."""

    num_envs: int = field(8, "parallel envs (thousands on a GPU)")
    objects: int = field(4, "objects per scene (the paper: 20 moderate, 30 severe)")
    clutter: str = field("auto", "scene clutter level", choices=("auto", "moderate", "severe"))
    scenes: int = field(8, "training arrangements in the scene bank (one object set)")
    eval_scenes: int = field(4, "held-out arrangements for the policy-vs-confidence comparison")
    eval_rounds: int = field(1, "rounds of held-out episodes (num_envs each) after training")
    iterations: int = field(8, "grasp-observe cycles per env")
    updates_per_iteration: int = field(2, "SAC gradient steps per iteration")
    batch_size: int = field(32, "transitions per gradient step")
    replay_capacity: int = field(2048, "transitions the device buffer holds")
    warmup_iterations: int = field(4, "epsilon falls from 1 to epsilon_final over these")
    epsilon_final: float = field(0.1, "exploration toward the most confident candidate after warm-up")
    max_geom_pairs: int = field(64, "MJX broadphase limit (0 = unlimited)")
    checkpoint_every: int = field(4, "iterations between checkpoints")
    seed: int = field(0, "makes the run reproducible (scenes, policy, envs)")
    out: str = field("runs/train", "folder for metrics, curve, checkpoints")
    resume: bool = field(False, "continue from OUT/checkpoint.msgpack")
    plot: bool = field(True, "write learning_curve.png (--no-plot where matplotlib is missing; "
                       "--replot makes it later from metrics.jsonl)")
    time_limit: float = field(0.0, "stop (with a checkpoint) after this many seconds of "
                              "iterations; 0 = none. Continue later with --resume")
    compile_workers: int = field(0, "programs (init, iterate, start) compiled at once before "
                                 "the first iteration (XLA frees the GIL while it compiles); "
                                 "0 = auto: 1 on a CPU (apeg_mjx/aot.py says why), else 3")
    scene_workers: int = field(0, "processes settling the scene bank at set-up (the same "
                               "scenes for any count); 0 = one per CPU core, at most 16")

    def __post_init__(self):
        check_range("TrainConfig.num_envs", self.num_envs, 1, 1 << 16)
        check_range("TrainConfig.objects", self.objects, 1, 40)
        check_choice("TrainConfig.clutter", self.clutter, ("auto", "moderate", "severe"))
        check_range("TrainConfig.scenes", self.scenes, 1, 4096)
        check_range("TrainConfig.eval_scenes", self.eval_scenes, 1, 4096)
        check_range("TrainConfig.eval_rounds", self.eval_rounds, 0, 1000)
        check_range("TrainConfig.iterations", self.iterations, 1, 10 ** 7)
        check_range("TrainConfig.updates_per_iteration", self.updates_per_iteration, 0, 1024)
        check_range("TrainConfig.batch_size", self.batch_size, 1, 1 << 16)
        check_range("TrainConfig.replay_capacity", self.replay_capacity, self.num_envs, 1 << 24)
        check_range("TrainConfig.warmup_iterations", self.warmup_iterations, 0, 10 ** 7)
        check_range("TrainConfig.epsilon_final", self.epsilon_final, 0.0, 1.0)
        check_range("TrainConfig.max_geom_pairs", self.max_geom_pairs, 0, 4096)
        check_range("TrainConfig.checkpoint_every", self.checkpoint_every, 1, 10 ** 7)
        check_range("TrainConfig.time_limit", self.time_limit, 0.0, 1e7)
        check_range("TrainConfig.compile_workers", self.compile_workers, 0, 64)
        check_range("TrainConfig.scene_workers", self.scene_workers, 0, 256)

    @property
    def max_attempts(self) -> int:
        return max(self.objects // 2, 1)


@struct.dataclass
class Carry:
    """The whole training state (what a checkpoint holds)."""

    env: State  # (B,) batched
    prop: Proposal  # (B,) batched
    agent: AgentState
    buffer: replay.ReplayBuffer
    rng: jax.Array
    iteration: jax.Array  # () int32, iterations done


def make_scenes(cfg: TrainConfig, count: int):
    """``count`` settled arrangements of one object set (numpy, outside jit)."""
    import os

    from apeg_mjx.scene_gen.scene import scene_set

    base = cfg.seed * 100_003
    workers = cfg.scene_workers or min(os.cpu_count() or 1, 16)
    return scene_set(cfg.objects, range(base, base + count), cfg.clutter, workers)


# Iteration modes: learn; the RL policy's argmax; top confidence; a sample from the RL policy;
# a uniform draw among the candidates (the floor a learned choice must clear).
TRAIN, GREEDY, CONFIDENCE, SAMPLE, RANDOM = 0, 1, 2, 3, 4
HELDOUT_METHODS = {"policy": GREEDY, "policy_sample": SAMPLE, "confidence": CONFIDENCE,
                   "random": RANDOM}


class Trainer:
    """Set-up (scenes, world, loop, agent) and the compiled iteration.

    The env's bank holds ``cfg.scenes`` training arrangements, then ``cfg.eval_scenes``
    held-out ones. One compiled ``iterate(carry, mode)`` serves training (``TRAIN``: epsilon-
    greedy, replay, updates, resets into training scenes) and the held-out comparison
    (``GREEDY``: the policy's argmax; ``SAMPLE``: a draw from the policy; ``CONFIDENCE``: the
    generator's most confident candidate, no RL; ``RANDOM``: a uniform draw; all without
    learning, resets into held-out scenes).
    """

    def __init__(self, cfg: TrainConfig, dsac: DSACConfig = DSACConfig(),
                 loop_cfg: LoopConfig = LoopConfig(), env_cfg: EnvConfig = EnvConfig(),
                 mesh=None, loop: ClosedLoop | None = None):
        """``loop``: another Trainer's, built with the same scene and env settings: shares its
        scenes and the traces of its nested jits (a batch-size sweep traces MJX once)."""
        from apeg_mjx.world import build_world

        self.cfg = cfg
        # The env axis (envs, proposals, replay rows, SAC batches) is split over the mesh.
        self.mesh = mesh if mesh is not None else make_mesh(1)
        for name in ("num_envs", "replay_capacity", "batch_size"):
            check_divisible(f"TrainConfig.{name}", getattr(cfg, name), self.mesh)
        E, R = env_sharding(self.mesh), replicated(self.mesh)
        self.batch_sharding = E
        self.carry_sharding = Carry(env=E, prop=E, agent=R,
                                    buffer=replay.ReplayBuffer(E, R, R), rng=R, iteration=R)
        if loop is None:
            scenes = make_scenes(cfg, cfg.scenes + cfg.eval_scenes)
            world = build_world(scenes[0], max_geom_pairs=cfg.max_geom_pairs)
            loop = ClosedLoop.build(world, scenes, env_cfg, loop_cfg)
        elif (loop.env.bank_qpos.shape[0] != cfg.scenes + cfg.eval_scenes
              or loop.env.world.num_objects != cfg.objects):
            raise ValueError(f"Trainer(loop=...): the loop holds {loop.env.bank_qpos.shape[0]} "
                             f"scenes of {loop.env.world.num_objects} objects, the config "
                             f"needs {cfg.scenes + cfg.eval_scenes} of {cfg.objects}")
        elif loop.cfg != loop_cfg or loop.env.cfg != env_cfg:
            raise ValueError("Trainer(loop=...): the loop was built with other LoopConfig / "
                             f"EnvConfig settings ({loop.cfg}, {loop.env.cfg}) than this "
                             f"Trainer's ({loop_cfg}, {env_cfg})")
        self.loop = loop
        self.agent = DSAC(dsac)
        env = self.loop.env
        self._step = jax.vmap(env.step)
        self._propose = jax.vmap(self.loop.propose)
        # The carry is donated: the inputs the iteration reads (replay buffer, the env state it
        # uses) are written in place (0.05 of 1.04 GiB at 2 envs, bench_train); callers must
        # not reuse a carry they passed in.
        self.iterate = jax.jit(traced_in_mesh(self._iterate, self.mesh),
                               out_shardings=(self.carry_sharding, R, E), donate_argnums=0)
        self.start = jax.jit(traced_in_mesh(self._start, self.mesh), out_shardings=(E, E))
        self.init = jax.jit(traced_in_mesh(self._init, self.mesh), out_shardings=self.carry_sharding)
        self.compile_seconds = None  # set once the programs are compiled ahead of time

    def compile_jobs(self, heldout: bool = True, tag=None) -> dict:
        """``apeg_mjx.aot`` jobs lowering ``init``, ``iterate`` (and ``start`` for the held-out
        comparison), keyed ``name`` or ``(tag, name)``: one pool may compile several Trainers'."""
        def k(name):
            return name if tag is None else (tag, name)

        key = jax.random.PRNGKey(0)
        jobs = {k("init"): lambda lowered: self.init.lower(key),
                # iterate's carry is init's output: lowered with its shapes and shardings
                k("iterate"): lambda lowered: self.iterate.lower(lowered[k("init")].out_info,
                                                                 jnp.int32(TRAIN))}
        if heldout:
            jobs[k("start")] = lambda lowered: self.start.lower(key, True)
        return jobs

    def install(self, done: dict, tag=None) -> dict:
        """Puts the programs ``compile_concurrently`` made from ``compile_jobs(tag=tag)`` in
        place of the jitted ones; returns (and keeps) each one's compile seconds."""
        secs = {}
        for key, (compiled, seconds) in done.items():
            name = key if tag is None else key[1] if key[0] == tag else None
            if name is not None:
                setattr(self, name, compiled)
                secs[name] = seconds
        self.compile_seconds = secs
        return secs

    def compile(self, workers: int = 0, heldout: bool = True, log=print) -> dict:
        """Compiles ahead of time (up to ``workers`` XLA compiles at once; 0 = auto, see
        ``aot.default_workers``) and installs the programs; returns each one's compile
        seconds. Idempotent."""
        from apeg_mjx.aot import compile_concurrently, default_workers

        if self.compile_seconds is None:
            jobs = self.compile_jobs(heldout)
            self.install(compile_concurrently(jobs, default_workers(workers, len(jobs)), log))
        return self.compile_seconds

    def _reset(self, rng, heldout):
        """Fresh episodes (B,) on random scenes of the training or the held-out part."""
        cfg = self.cfg
        lo = jnp.where(heldout, cfg.scenes, 0)
        hi = jnp.where(heldout, cfg.scenes + cfg.eval_scenes, cfg.scenes)
        keys = jax.random.split(rng, cfg.num_envs)

        def one(key):
            key, pick = jax.random.split(key)
            return self.loop.env.reset_to(key, jax.random.randint(pick, (), lo, hi))

        return jax.vmap(one)(keys)

    def _start(self, rng, heldout):
        r_env, r_prop = jax.random.split(rng)
        env = self._reset(r_env, heldout)
        return env, self._propose(env, jax.random.split(r_prop, self.cfg.num_envs))

    def _init(self, rng) -> Carry:
        r_start, r_agent, rng = jax.random.split(rng, 3)
        env, prop = self._start(r_start, False)
        obs = self.loop.policy_obs(prop)
        agent = self.agent.init(r_agent, jax.tree_util.tree_map(lambda x: x[0], obs))
        one = jax.tree_util.tree_map(lambda x: x[0], prop)
        example = {"obs": one, "next_obs": one, "action": jnp.zeros((), jnp.int32),
                   "reward": jnp.zeros(()), "done": jnp.zeros(())}
        buf = replay.init(example, self.cfg.replay_capacity)
        return Carry(env, prop, agent, buf, rng, jnp.zeros((), jnp.int32))

    def epsilon(self, it):
        cfg = self.cfg
        frac = jnp.clip(it / max(cfg.warmup_iterations, 1), 0.0, 1.0)
        return jnp.where(cfg.warmup_iterations > 0, 1.0 - frac * (1.0 - cfg.epsilon_final),
                         cfg.epsilon_final)

    def _iterate(self, c: Carry, mode) -> tuple[Carry, dict, dict]:
        cfg, B = self.cfg, self.cfg.num_envs
        training = mode == TRAIN
        rng, r_act, r_reset, r_prop, r_upd = jax.random.split(c.rng, 5)
        eps = jnp.where(training, self.epsilon(c.iteration),
                        jnp.where(mode == CONFIDENCE, 1.0, 0.0))
        a = self.agent.act(c.agent, self.loop.policy_obs(c.prop), r_act, eps,
                           greedy=mode == GREEDY)
        uniform = jax.random.categorical(jax.random.fold_in(r_act, 1),
                                         jnp.where(c.prop.mask, 0.0, -jnp.inf), axis=-1)
        a = jnp.where(mode == RANDOM, uniform, a)
        nxt = self._step(c.env, jax.vmap(self.loop.action)(c.prop, a))
        ended = nxt.done | (nxt.info["grasps"] >= cfg.max_attempts)
        fresh = self._reset(r_reset, ~training)
        env = jax.tree_util.tree_map(
            lambda f, n: jnp.where(ended.reshape((B,) + (1,) * (n.ndim - 1)), f, n), fresh, nxt)
        prop = self._propose(env, jax.random.split(r_prop, B))
        valid = jnp.any(c.prop.mask, -1)
        trans = {"obs": c.prop, "next_obs": prop, "action": a, "reward": nxt.reward,
                 "done": ended.astype(jnp.float32)}
        buf = replay.add(c.buffer, trans, valid & training)

        def update(st, r):
            batch = jax.lax.with_sharding_constraint(replay.sample(buf, r, cfg.batch_size),
                                                     self.batch_sharding)
            batch = {**batch, "obs": self.loop.policy_obs(batch["obs"]),
                     "next_obs": self.loop.policy_obs(batch["next_obs"])}
            return self.agent.update(st, batch)

        zeros = {k: jnp.zeros(()) for k in ("critic_loss", "actor_loss", "alpha_loss", "alpha",
                                            "entropy")}

        def run_updates(st):
            keys = jax.random.split(r_upd, cfg.updates_per_iteration)
            st, infos = jax.lax.scan(update, st, keys)
            return st, jax.tree_util.tree_map(lambda x: x[-1], infos)

        if cfg.updates_per_iteration > 0:
            agent, info = jax.lax.cond(training & (buf.size >= cfg.batch_size), run_updates,
                                       lambda st: (st, zeros), c.agent)
        else:
            agent, info = c.agent, zeros
        outcome = nxt.info["outcome"]
        executed = outcome != NO_GRASP
        metrics = {
            **info,
            "epsilon": eps,
            "reward": jnp.mean(nxt.reward),
            "grasps": jnp.sum(executed),
            "grasp_successes": jnp.sum(outcome == SUCCESS),
            "infeasible": jnp.sum(outcome == INFEASIBLE),
            "episodes": jnp.sum(ended),
            "target_successes": jnp.sum(nxt.done),
            "nonfinite": jnp.sum(nxt.metrics["nonfinite"] - c.env.metrics["nonfinite"]),
            "buffer": buf.size,
        }
        per_env = {"outcome": outcome, "target": nxt.done, "ended": ended}
        it = c.iteration + training.astype(jnp.int32)
        return Carry(env, prop, agent, buf, rng, it), metrics, per_env

    def compare_heldout(self, carry: Carry, rounds: int, seed: int = 12345) -> dict:
        """The trained policy (its argmax, and a draw from it) vs the most confident candidate
        (no RL) on the same held-out episodes: the first episode of every env, ``rounds`` times.

        Returns per method (``HELDOUT_METHODS``: also a uniform draw, ``random``) TSR (target grasped
        within the limit), GSR (successful grasps / executed grasps) and AGM (cycles per
        episode), plus the episode count.
        """
        out = {}
        for name, mode in HELDOUT_METHODS.items():
            tsr, grasps, succ, cycles = [], 0, 0, []
            for r in range(rounds):
                env, prop = self.start(jax.random.PRNGKey(seed + r), True)
                # A copy of the agent and buffer: iterate donates its carry, and the caller's
                # (and the next round's) must stay intact.
                c = jax.tree_util.tree_map(jnp.copy, carry.replace(env=None, prop=None)).replace(
                    env=env, prop=prop)
                alive = np.ones(self.cfg.num_envs, bool)
                hit = np.zeros(self.cfg.num_envs, bool)
                n_cycles = np.zeros(self.cfg.num_envs, int)
                for _ in range(self.cfg.max_attempts):
                    c, _, pe = self.iterate(c, jnp.int32(mode))
                    pe = to_host(pe)
                    grasps += int(np.sum(alive & (pe["outcome"] != NO_GRASP)))
                    succ += int(np.sum(alive & (pe["outcome"] == SUCCESS)))
                    n_cycles += alive
                    hit |= alive & pe["target"]
                    alive &= ~pe["ended"]
                tsr.append(hit.mean())
                cycles.extend(n_cycles.tolist())
            out[name] = {"TSR": float(np.mean(tsr)), "TSR_std_over_rounds": float(np.std(tsr)),
                         "GSR": succ / max(grasps, 1), "AGM": float(np.mean(cycles)),
                         "grasps": grasps, "episodes": rounds * self.cfg.num_envs}
        return out


# --- files -----------------------------------------------------------------------------------

def _config_record(cfg: TrainConfig, dsac: DSACConfig, loop_cfg: LoopConfig,
                   env_cfg: EnvConfig) -> dict:
    skip = {"out", "resume", "iterations", "checkpoint_every", "eval_rounds", "time_limit",
            "plot", "compile_workers", "scene_workers"}  # may change on resume
    rec = {k: v for k, v in dataclasses.asdict(cfg).items() if k not in skip}
    return {"train": rec, "dsac": dataclasses.asdict(dsac), "loop": dataclasses.asdict(loop_cfg),
            "env": dataclasses.asdict(env_cfg)}


def _check_resume_config(out: pathlib.Path, record: dict) -> None:
    path = out / "config.json"
    if not path.exists():
        raise FileNotFoundError(f"--resume: {path} is missing; is {out} a training folder?")
    saved = json.loads(path.read_text())
    for group, fields in record.items():
        for k, v in fields.items():
            old = saved.get(group, {}).get(k)
            if json.loads(json.dumps(v)) != old:
                raise ValueError(f"--resume: {group}.{k} is {v!r} but the run in {out} used "
                                 f"{old!r}; resume with the same settings or a new --out")


def save_checkpoint(out: pathlib.Path, carry: Carry) -> None:
    """Gathered from every device (and host); written by process 0 only. The env states keep
    only their physics inputs (``env.compact_state``): the contact and constraint arrays of a
    whole mjx.Data are nearly all of its size and the next step recomputes them."""
    save_tree(out / CHECKPOINT, carry.replace(env=compact_state(carry.env)))
    actor = to_host(carry.agent.actor)
    if is_main_process():
        atomic_write_bytes(out / POLICY, serialization.to_bytes(actor))


def load_checkpoint(out: pathlib.Path, template: Carry, shardings) -> Carry:
    """The carry saved in OUT/checkpoint.msgpack; shapes and dtypes must match ``template``.
    Placed with ``shardings`` (a prefix of the carry): a checkpoint written on one device count
    resumes on another. The env states are rebuilt on ``template``'s (``env.expand_state``)."""
    small = load_tree(out / CHECKPOINT, template.replace(env=compact_state(template.env)),
                      shardings, "--resume")[0]
    return small.replace(env=expand_state(small.env, template.env))


def write_metrics(out: pathlib.Path, rows: list[dict]) -> None:
    atomic_write_text(out / METRICS, "".join(json.dumps(r) + "\n" for r in rows))


def read_metrics(out: pathlib.Path) -> list[dict]:
    path = out / METRICS
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def plot_curve(out: pathlib.Path, rows: list[dict]) -> None:
    """learning_curve.png: grasp success, episode target success, reward, losses, alpha."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    it = np.array([r["iteration"] for r in rows])
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    gsr = np.array([r["grasp_success_rate"] for r in rows], float)
    ax[0].plot(it, gsr, ".", alpha=0.4, label="grasp success (iteration)")
    cum = np.cumsum([r["grasp_successes"] for r in rows]) / np.maximum(
        np.cumsum([r["grasps"] for r in rows]), 1)
    ax[0].plot(it, cum, "-", label="grasp success (cumulative)")
    tsr = np.cumsum([r["target_successes"] for r in rows]) / np.maximum(
        np.cumsum([r["episodes"] for r in rows]), 1)
    ax[0].plot(it, tsr, "-", label="target success per episode (cumulative)")
    ax[0].set_ylim(0, 1)
    ax[0].set_xlabel("iteration")
    ax[0].legend(fontsize=7)
    ax[1].plot(it, [r["reward"] for r in rows])
    ax[1].set_title("mean reward per cycle")
    ax[1].set_xlabel("iteration")
    for k in ("critic_loss", "actor_loss"):
        ax[2].plot(it, [r[k] for r in rows], label=k)
    ax[2].plot(it, [r["alpha"] for r in rows], label="alpha")
    ax[2].set_xlabel("iteration")
    ax[2].legend(fontsize=7)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(out / CURVE, buf.getvalue())


# --- run -------------------------------------------------------------------------------------

_TRAINERS: dict = {}


def _trainer(cfg, dsac, loop_cfg, env_cfg, record, devices: int) -> Trainer:
    """One Trainer (and its compiled functions) per configuration and process: a resumed or
    repeated run in the same process reuses the compilation. ``record`` holds every setting
    that shapes the computation, ``devices`` the mesh size."""
    mesh = make_mesh(devices)
    key = json.dumps(record, sort_keys=True) + f"/devices={mesh.devices.size}"  # 0 = all
    if key not in _TRAINERS:
        _TRAINERS.clear()  # one at a time: each holds its device arrays and executables
        _TRAINERS[key] = Trainer(cfg, dsac, loop_cfg, env_cfg, mesh)
    return _TRAINERS[key]

def run(cfg: TrainConfig, dsac: DSACConfig = DSACConfig(), loop_cfg: LoopConfig = LoopConfig(),
        env_cfg: EnvConfig = EnvConfig(), progress: bool = True,
        dist: DistConfig = DistConfig()) -> tuple[Carry, list[dict], dict]:
    """Train (or resume) to ``cfg.iterations`` with the env axis over ``dist.devices``; returns
    the final state and the metric rows."""
    from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                               TimeElapsedColumn)

    out = pathlib.Path(cfg.out)
    record = _config_record(cfg, dsac, loop_cfg, env_cfg)
    if cfg.resume:
        _check_resume_config(out, record)
    elif (out / CHECKPOINT).exists():
        raise FileExistsError(f"{out / CHECKPOINT} exists: pass --resume to continue that run, "
                              "or choose another --out")
    t0 = time.perf_counter()
    trainer = _trainer(cfg, dsac, loop_cfg, env_cfg, record, dist.devices)
    trainer.compile(cfg.compile_workers, heldout=cfg.eval_rounds > 0,
                    log=print if progress else lambda *a: None)
    carry = trainer.init(jax.random.PRNGKey(cfg.seed))
    rows: list[dict] = []
    if cfg.resume:
        carry = load_checkpoint(out, carry, trainer.carry_sharding)
    elif is_main_process():
        atomic_write_text(out / "config.json", json.dumps(record, indent=2) + "\n")
    start = int(to_host(carry.iteration))
    if cfg.resume:
        rows = [r for r in read_metrics(out) if r["iteration"] <= start]
    setup_s = time.perf_counter() - t0
    with Progress(TextColumn("[bold]train"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), TextColumn("{task.fields[status]}"),
                  disable=not progress) as bar:
        task = bar.add_task("train", total=cfg.iterations, completed=start, status="compiling")
        t_loop = time.perf_counter()
        for it in range(start, cfg.iterations):
            t = time.perf_counter()
            carry, m, _ = trainer.iterate(carry, jnp.int32(TRAIN))
            m = {k: float(v) for k, v in to_host(m).items()}
            dt = time.perf_counter() - t
            row = {"iteration": it + 1, **m, "seconds": dt,
                   "env_steps_per_s": cfg.num_envs / dt,
                   "grasp_success_rate": m["grasp_successes"] / max(m["grasps"], 1)}
            rows.append(row)
            bar.update(task, advance=1, status=f"grasp success {row['grasp_success_rate']:.2f}  "
                       f"reward {m['reward']:+.2f}  {row['env_steps_per_s']:.1f} env-steps/s")
            out_of_time = agreed(cfg.time_limit > 0
                                  and time.perf_counter() - t_loop > cfg.time_limit)
            if (it + 1) % cfg.checkpoint_every == 0 or it + 1 == cfg.iterations or out_of_time:
                save_checkpoint(out, carry)
                if is_main_process():
                    write_metrics(out, rows)
                    if cfg.plot:
                        plot_curve(out, rows)
            if out_of_time:
                bar.console.print(f"time limit {cfg.time_limit:.0f} s reached after iteration "
                                  f"{it + 1}; continue with --resume")
                break
    if not rows:
        raise ValueError(f"nothing to do: {out} already holds {start} >= --iterations "
                         f"{cfg.iterations} iterations")
    summary = {"setup_s": setup_s, "iterations_done": int(to_host(carry.iteration)),
               "devices": int(trainer.mesh.devices.size), "processes": jax.process_count(),
               "compile_s": trainer.compile_seconds,
               "first_iteration_s": rows[0]["seconds"] if rows else None}
    if cfg.eval_rounds:
        t = time.perf_counter()
        summary["heldout"] = trainer.compare_heldout(carry, cfg.eval_rounds)
        summary["heldout_seconds"] = time.perf_counter() - t
    if is_main_process():
        atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return carry, rows, summary


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m apeg_mjx.train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    for cls in (TrainConfig, DSACConfig, LoopConfig, EnvConfig, DistConfig):
        add_flags(p.add_argument_group(cls.__name__), cls)
    p.add_argument("--replot", action="store_true",
                   help="only redraw OUT/learning_curve.png from OUT/metrics.jsonl")
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    enable_jax_cache()
    try:
        cfgs = [from_flags(c, args) for c in (TrainConfig, DSACConfig, LoopConfig, EnvConfig)]
        dist = from_flags(DistConfig, args)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.replot:
        rows = read_metrics(pathlib.Path(cfgs[0].out))
        if not rows:
            print(f"error: no metrics in {cfgs[0].out}/{METRICS}", file=sys.stderr)
            return 2
        plot_curve(pathlib.Path(cfgs[0].out), rows)
        print(f"wrote {cfgs[0].out}/{CURVE}")
        return 0
    try:
        initialize(dist)
        _, rows, summary = run(*cfgs, dist=dist)
    except (FileExistsError, FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    last = rows[-1]
    total_g = sum(r["grasps"] for r in rows)
    total_s = sum(r["grasp_successes"] for r in rows)
    print(f"{len(rows)} iterations to {last['iteration']}: grasp success {total_s / max(total_g, 1):.3f} "
          f"over {int(total_g)} grasps, {sum(r['episodes'] for r in rows):.0f} episodes, "
          f"{sum(r['target_successes'] for r in rows):.0f} targets; "
          f"last {last['env_steps_per_s']:.1f} env-steps/s; wrote {cfgs[0].out}")
    for name, r in summary.get("heldout", {}).items():
        print(f"held-out {name:>13}: TSR {r['TSR']:.3f}  GSR {r['GSR']:.3f}  AGM {r['AGM']:.2f} "
              f"({r['episodes']} episodes, {r['grasps']} grasps)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
