"""The training computation: settings, the whole training state (``Carry``) and one compiled
grasp-observe iteration over every env (act, step, replay, SAC updates, resets), which also
serves the held-out comparison of the policy against the confidence pick.
"""

from __future__ import annotations

import dataclasses
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from apeg_mjx.assets.ur5e_robotiq import DEPTH_NOISE
from apeg_mjx.cases import DEFAULT_CASES, LEVELS, TRAIN_SCENE_SEEDS, load_cases
from apeg_mjx.config import check_choice, check_range, field
from apeg_mjx.dsac import replay
from apeg_mjx.dsac.agent import DSAC, AgentState, DSACConfig
from apeg_mjx.env import INFEASIBLE, NO_GRASP, SUCCESS, EnvConfig, State
from apeg_mjx.loop import ClosedLoop, LoopConfig, Proposal
from apeg_mjx.metrics import episode_metrics, summarize, value_auc
from apeg_mjx.sharding import (
    check_divisible,
    env_sharding,
    make_mesh,
    replicated,
    to_host,
    traced_in_mesh,
)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """The training run. Defaults: a small run that shows the loop working (8 envs of 4
    objects, 8 iterations: minutes on a CPU); a GPU run takes thousands of envs and more
    objects and iterations."""

    num_envs: int = field(8, "parallel envs (thousands on a GPU)")
    objects: int = field(4, "objects per scene (the paper: 20 moderate, 30 severe)")
    clutter: str = field("auto", "scene clutter level", choices=("auto", "moderate", "severe"))
    scenes: int = field(8, "training arrangements in the scene bank (one object set)")
    object_set: str = field("", "a case folder (or 'moderate' / 'severe': the packaged cases) "
                            "whose object set every training arrangement is made of (new "
                            "arrangements of the objects eval sees; OBJECTS must be its "
                            "count); '' = the set the run's first scene seed samples")
    eval_scenes: int = field(4, "held-out arrangements for the policy-vs-confidence comparison")
    stratified: bool = field(False, "training and held-out arrangements a third each in the "
                             "strata of the target's initial occlusion from the start view "
                             "(below 0.3, 0.3-0.7, above 0.7), as eval's packaged cases; off: "
                             "the first seeds that settle")
    eval_rounds: int = field(1, "rounds of held-out episodes (num_envs each) after training")
    iterations: int = field(8, "grasp-observe cycles per env")
    updates_per_iteration: int = field(2, "SAC gradient steps per iteration")
    batch_size: int = field(32, "transitions per gradient step")
    replay_capacity: int = field(2048, "transitions the device buffer holds")
    warmup_iterations: int = field(4, "epsilon falls from 1 to epsilon_final over these")
    epsilon_final: float = field(0.1, "exploration toward the most confident candidate after "
                                 "warm-up")
    all_candidates: bool = field(False, "also execute every other valid candidate of each "
                                 "env's state, alone from that state, and train the critics on "
                                 "all their outcomes (one grasp per candidate and cycle: cheap "
                                 "on the c backend)")
    max_geom_pairs: int = field(64, "MJX broadphase limit (0 = unlimited)")
    noise_a: float = field(DEPTH_NOISE[0], "depth noise std at 0 m, m (eval's by default)")
    noise_b: float = field(DEPTH_NOISE[1], "depth noise std growth, 1/m (std = a + b z^2)")
    checkpoint_every: int = field(4, "iterations between checkpoints")
    seed: int = field(0, "makes the run reproducible (scenes, policy, envs)")
    out: str = field("runs/train", "folder for metrics, curve, checkpoints")
    resume: bool = field(False, "continue from OUT/checkpoint.msgpack")
    init_agent: str = field("", "start the agent (actor, critics, temperature, optimisers) "
                            "from another run's checkpoint.msgpack instead of at random; "
                            "replay, envs and iteration count start fresh (fine-tuning, e.g. "
                            "on another clutter level); '' = random")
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
        check_range("TrainConfig.noise_a", self.noise_a, 0.0, 0.1)
        check_range("TrainConfig.noise_b", self.noise_b, 0.0, 0.1)
        check_range("TrainConfig.seed", self.seed, 0, 9_999)  # scene seeds stay in range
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


def scene_seeds(cfg: TrainConfig) -> range:
    """The scene-generator seeds a run's bank is drawn from, in order: the first
    ``cfg.scenes`` that settle are training arrangements, the next ``cfg.eval_scenes``
    held-out ones (a seed whose arrangement cannot be settled is skipped)."""
    base = TRAIN_SCENE_SEEDS + cfg.seed * 100_003  # above every case set's seeds
    return range(base, base + 100_003)


def object_set_names(cfg: TrainConfig) -> tuple[str, ...] | None:
    """The objects of ``cfg.object_set``'s cases (None where it is ''); ``ValueError`` where
    their count is not ``cfg.objects``, naming the folder."""
    if not cfg.object_set:
        return None
    folder = (DEFAULT_CASES / cfg.object_set if cfg.object_set in LEVELS
              else pathlib.Path(cfg.object_set))
    names = tuple(load_cases(folder)[0].object_names)
    if len(names) != cfg.objects:
        raise ValueError(f"TrainConfig.object_set={cfg.object_set!r}: the cases in {folder} "
                         f"hold {len(names)} objects, TrainConfig.objects is {cfg.objects}; "
                         f"set --objects {len(names)}")
    return names


def make_scenes(cfg: TrainConfig, count: int, log=None):
    """``count`` settled arrangements of one object set (numpy, outside jit): the first
    ``cfg.scenes`` are training arrangements, the rest held-out ones. ``cfg.stratified``: each
    part drawn by ``cases.draw_arrangements`` in thirds over the occlusion strata, the held-out
    part from the seeds after the training part's."""
    import os

    from apeg_mjx.cases import draw_arrangements, stratified_quotas
    from apeg_mjx.scene_gen.scene import scene_set

    workers = cfg.scene_workers or min(os.cpu_count() or 1, 16)
    names, seeds = object_set_names(cfg), scene_seeds(cfg)
    if not cfg.stratified:
        return scene_set(cfg.objects, seeds, cfg.clutter, workers, count=count,
                         object_names=names)
    out, first = [], seeds.start
    for part in (min(cfg.scenes, count), count - min(cfg.scenes, count)):
        if part == 0:
            continue
        try:
            got, _, names, first = draw_arrangements(
                cfg.objects, cfg.clutter, first, seeds.stop - first, stratified_quotas(part),
                True, names, workers, log)
        except ValueError as e:
            raise ValueError(f"TrainConfig.stratified: {part} arrangements of {cfg.objects} "
                             f"objects: {e}. Ask for fewer scenes or objects, or drop "
                             "--stratified") from e
        out += [scene for _, scene, _ in got]
    return out


# Iteration modes: learn; the RL policy's argmax; top confidence; a sample from the RL policy;
# a uniform draw among the candidates (the floor a learned choice must clear).
TRAIN, GREEDY, CONFIDENCE, SAMPLE, RANDOM = 0, 1, 2, 3, 4
HELDOUT_METHODS = {"policy": GREEDY, "policy_sample": SAMPLE, "confidence": CONFIDENCE,
                   "random": RANDOM}


def critic_diagnostics(agent, st, obs, mask, action, buf) -> tuple[dict, jax.Array]:
    """What says whether the critic can tell the candidates apart, and the value (B,) it gives
    each env's chosen candidate (for its accuracy on held-out outcomes). The means:

    - ``q_chosen``: the critic's value (min of the twin Q) of the chosen candidate, averaged
      over envs with a candidate;
    - ``q_spread``: the range (max - min) of that value over an env's valid candidates,
      averaged over envs with at least two;
    - ``replay_positive``: the share of the replay's filled rows with a positive reward (a
      grasp that lifted an object);
    - ``confidence_agreement``: the share of envs (with a candidate) where the policy's argmax
      is the most confident candidate: how far training has moved it from the prior.
    """
    q1, q2 = agent.q(st.critic, obs)
    q = jnp.minimum(q1, q2)
    hi = jnp.max(jnp.where(mask, q, -jnp.inf), -1)
    lo = jnp.min(jnp.where(mask, q, jnp.inf), -1)
    has, several = jnp.any(mask, -1), jnp.sum(mask, -1) >= 2
    chosen = jnp.take_along_axis(q, action[:, None], -1)[:, 0]
    filled = jnp.arange(buf.capacity) < buf.size

    def mean(x, where):
        return jnp.sum(jnp.where(where, x, 0.0)) / jnp.maximum(jnp.sum(where), 1)

    agree = agent.greedy(st.actor, obs) == agent.most_confident(obs)
    return {"q_chosen": mean(chosen, has), "q_spread": mean(hi - lo, several),
            "replay_positive": mean(buf.data["reward"] > 0, filled),
            "confidence_agreement": mean(agree, has)}, chosen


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
                 mesh=None, loop: ClosedLoop | None = None, scenes=None):
        """``loop``: another Trainer's, built with the same scene and env settings: shares its
        scenes and the traces of its nested jits (a batch-size sweep traces MJX once).
        ``scenes``: the bank (``make_scenes(cfg, cfg.scenes + cfg.eval_scenes)``'s, e.g. read
        back from a run's folder); None: settled here."""
        from apeg_mjx.assets.ur5e_robotiq import CameraConfig
        from apeg_mjx.world import build_world

        self.cfg = cfg
        if dsac.rank_weight and not cfg.all_candidates:
            raise ValueError(f"DSACConfig.rank_weight={dsac.rank_weight} ranks every candidate's "
                             "outcome of a state: it needs TrainConfig.all_candidates "
                             "(--all-candidates)")
        # The env axis (envs, proposals, replay rows, SAC batches) is split over the mesh.
        self.mesh = mesh if mesh is not None else make_mesh(1)
        for name in ("num_envs", "replay_capacity", "batch_size"):
            check_divisible(f"TrainConfig.{name}", getattr(cfg, name), self.mesh)
        E, R = env_sharding(self.mesh), replicated(self.mesh)
        self.batch_sharding = E
        self.carry_sharding = Carry(env=E, prop=E, agent=R,
                                    buffer=replay.ReplayBuffer(E, R, R), rng=R, iteration=R)
        if loop is None:
            if scenes is None:
                scenes = make_scenes(cfg, cfg.scenes + cfg.eval_scenes)
            cam = CameraConfig(noise_a=cfg.noise_a, noise_b=cfg.noise_b)
            world = build_world(scenes[0], cam, max_geom_pairs=cfg.max_geom_pairs)
            loop = ClosedLoop.build(world, scenes, env_cfg, loop_cfg)
        elif (loop.env.bank_qpos.shape[0] != cfg.scenes + cfg.eval_scenes
              or loop.env.world.num_objects != cfg.objects):
            raise ValueError(f"Trainer(loop=...): the loop holds {loop.env.bank_qpos.shape[0]} "
                             f"scenes of {loop.env.world.num_objects} objects, the config "
                             f"needs {cfg.scenes + cfg.eval_scenes} of {cfg.objects}")
        elif (loop.env.world.camera.noise_a, loop.env.world.camera.noise_b) != (
                cfg.noise_a, cfg.noise_b):
            raise ValueError("Trainer(loop=...): the loop's camera draws other depth noise "
                             f"than TrainConfig.noise_a / noise_b ({cfg.noise_a}, {cfg.noise_b})")
        elif loop.cfg != loop_cfg or loop.env.cfg != env_cfg:
            raise ValueError("Trainer(loop=...): the loop was built with other LoopConfig / "
                             f"EnvConfig settings ({loop.cfg}, {loop.env.cfg}) than this "
                             f"Trainer's ({loop_cfg}, {env_cfg})")
        self.loop = loop
        self.agent = DSAC(dsac)
        env = self.loop.env
        self._step = jax.vmap(env.step)
        self._propose = self.loop.propose_envs
        # The carry is donated: the inputs the iteration reads (replay buffer, the env state it
        # uses) are written in place (0.05 of 1.04 GiB at 2 envs, bench_train); callers must
        # not reuse a carry they passed in.
        self.iterate = jax.jit(traced_in_mesh(self._iterate, self.mesh),
                               out_shardings=(self.carry_sharding, R, E), donate_argnums=0)
        self.start = jax.jit(traced_in_mesh(self._start, self.mesh), out_shardings=(E, E))
        self.init = jax.jit(traced_in_mesh(self._init, self.mesh),
                            out_shardings=self.carry_sharding)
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
        if self.cfg.all_candidates:
            K = prop.mask.shape[-1]
            example |= {"all_reward": jnp.zeros(K), "all_done": jnp.zeros(K)}
        buf = replay.init(example, self.cfg.replay_capacity)
        return Carry(env, prop, agent, buf, rng, jnp.zeros((), jnp.int32))

    def _all_outcomes(self, env: State, prop: Proposal):
        """Every candidate of each env (B,) executed alone from its state: reward (B, K) and
        whether it grasped a target (B, K); masked candidates are not executed (no grasp)."""
        K = prop.mask.shape[-1]

        def one(e, p):
            def cand(k):
                act = self.loop.action(p, k).replace(execute=p.mask[k])
                s = self.loop.env.step(e, act)
                return s.reward, s.metrics["target_success"] > 0

            return jax.vmap(cand)(jnp.arange(K))

        return jax.vmap(one)(env, prop)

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
        obs = self.loop.policy_obs(c.prop)
        a = self.agent.act(c.agent, obs, r_act, eps, greedy=mode == GREEDY)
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
        extra = {}
        if cfg.all_candidates:  # the outcome of every other candidate, from the same state
            K = c.prop.mask.shape[-1]
            r_all, hit_all = jax.lax.cond(
                training, self._all_outcomes,
                lambda e, p: (jnp.zeros((B, K)), jnp.zeros((B, K), bool)), c.env, c.prop)
            last = (nxt.info["grasps"] >= cfg.max_attempts)[:, None]
            trans |= {"all_reward": r_all, "all_done": (hit_all | last).astype(jnp.float32)}
            lifts = c.prop.mask & (r_all > 0)
            extra = {"candidates_lifting": jnp.sum(lifts) / jnp.maximum(jnp.sum(c.prop.mask), 1),
                     "oracle_target": jnp.sum(jnp.any(c.prop.mask & hit_all, -1))
                     / jnp.maximum(jnp.sum(valid), 1)}
        buf = replay.add(c.buffer, trans, valid & training)

        def update(st, r):
            batch = jax.lax.with_sharding_constraint(replay.sample(buf, r, cfg.batch_size),
                                                     self.batch_sharding)
            batch = {**batch, "obs": self.loop.policy_obs(batch["obs"]),
                     "next_obs": self.loop.policy_obs(batch["next_obs"])}
            return self.agent.update(st, batch)

        zeros = {k: jnp.zeros(()) for k in ("critic_loss", "actor_loss", "alpha_loss", "alpha",
                                            "entropy", "kl_prior")}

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
        diagnostics, q_chosen = critic_diagnostics(self.agent, c.agent, obs, c.prop.mask, a, buf)
        metrics = {
            **info,
            **diagnostics,
            **extra,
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
        per_env = {"outcome": outcome, "target": nxt.done, "ended": ended, "q_chosen": q_chosen}
        it = c.iteration + training.astype(jnp.int32)
        return Carry(env, prop, agent, buf, rng, it), metrics, per_env

    def compare_heldout(self, carry: Carry, rounds: int, seed: int = 12345
                        ) -> tuple[dict, list[dict]]:
        """The trained policy (its argmax, and a draw from it) vs the most confident candidate
        (no RL) on the same held-out episodes: the first episode of every env, ``rounds`` times.

        Returns per method (``HELDOUT_METHODS``: also a uniform draw, ``random``) eval's
        summary (``metrics.summarize``: TSR, AGM, GSR as (mean, std) over rounds, episodes,
        grasps) of those episodes, and ``critic_auc``: how well the critic's value of each
        chosen candidate ranked its outcome (``metrics.value_auc``, over all cycles run);
        and the episode rows (``episode_metrics``' with level "heldout", method, round and
        ``case`` = the env: the same (round, case) is the same start for every method, which
        ``metrics.paired_difference`` pairs; ``scene`` = its arrangement, the bootstrap's
        cluster).
        """
        out, all_rows = {}, []
        A, B = self.cfg.max_attempts, self.cfg.num_envs
        for name, mode in HELDOUT_METHODS.items():
            rows, values, outcomes = [], [], []
            for r in range(rounds):
                env, prop = self.start(jax.random.PRNGKey(seed + r), True)
                scene = to_host(env.info["scene"])  # each env's held-out arrangement
                # A copy of the agent and buffer: iterate donates its carry, and the caller's
                # (and the next round's) must stay intact.
                c = jax.tree_util.tree_map(jnp.copy, carry.replace(env=None, prop=None)).replace(
                    env=env, prop=prop)
                outcome, target = np.zeros((A, B), np.int32), np.zeros((A, B), bool)
                for k in range(A):
                    c, _, pe = self.iterate(c, jnp.int32(mode))
                    pe = to_host(pe)
                    outcome[k], target[k] = pe["outcome"], pe["target"]
                    values += pe["q_chosen"].tolist()
                    outcomes += pe["outcome"].tolist()
                # An env's first episode ends at its target or at the attempt limit, as
                # episode_metrics counts it; later cycles belong to its next episode.
                rows += [{"level": "heldout", "method": name, "round": r, "case": e,
                          "scene": int(scene[e]),
                          **episode_metrics(outcome[:, e], target[:, e], np.zeros(A), 0.0, A)}
                         for e in range(B)]
            out[name] = {**summarize(rows)[("heldout", name)],
                         "critic_auc": value_auc(values, outcomes)}
            all_rows += rows
        return out, all_rows


