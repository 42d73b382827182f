"""The evaluation protocol of one clutter level: its settings, the compiled closed loop over a
batch of episodes (every method x round x case) and the episodes' rows.

Every episode's random keys (depth noise, random views) come from its (round, case) alone,
the same for every method (``episode_ids``), so a level cut short (``run_level``'s
``deadline``) and continued from its saved batch state gives the same results.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from apeg_mjx.assets.ur5e_robotiq import DEPTH_NOISE
from apeg_mjx.cases import DEFAULT_CASES, LEVELS
from apeg_mjx.checkpoint import load_tree, save_tree
from apeg_mjx.config import check_range, field
from apeg_mjx.dsac.agent import OBS_KEYS
from apeg_mjx.env import EnvConfig, compact_state, expand_state
from apeg_mjx.methods import METHODS, scan_views
from apeg_mjx.metrics import episode_metrics
from apeg_mjx.physics import IMPLS, check_impl
from apeg_mjx.sharding import (
    agreed,
    env_sharding,
    make_mesh,
    put,
    replicated,
    to_host,
    traced_in_mesh,
)

PROTOCOL_ROUNDS = 5  # the paper's
QUICK_ROUNDS = 1  # --quick is a minutes-long check of the whole loop, not a measurement
# Episodes run at once where ``EvalConfig.batch_episodes`` is 0, by JAX's default backend: the
# moderate level's 900 episodes in one batch asked a 2-core CPU for an 83 GB buffer in the
# start program; 300 ran on one H100.
AUTO_BATCH_EPISODES = {"cpu": 60}
AUTO_BATCH_EPISODES_ACCELERATOR = 300
DEFAULT_POLICY = pathlib.Path(__file__).resolve().parent / "data" / "policy.msgpack"


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    out: str = field("runs/eval", "folder for tables, episodes.csv and figures")
    cases: str = field("packaged", "folder with one sub-folder of case files per level, or "
                       "'packaged' (the cases shipped with the package: apeg_mjx/data/cases)")
    levels: tuple[str, ...] = field(("moderate", "severe"), "clutter levels to run",
                                    choices=tuple(LEVELS))
    methods: tuple[str, ...] = field(tuple(METHODS), "methods to run (apeg_mjx.methods)",
                                    choices=tuple(METHODS))
    rounds: int = field(0, "rounds per case (depth noise re-drawn each round); 0 = the "
                        f"protocol's {PROTOCOL_ROUNDS}, or {QUICK_ROUNDS} with --quick")
    policy: str = field("shipped", "actor parameters for apeg: a policy.msgpack written by "
                        "train, 'shipped' (the package's trained policy) or '' (untrained "
                        "initial parameters, for tests)")
    quick: bool = field(False, "small scenes made on the fly, 2 cases, 1 round: minutes on a CPU")
    max_geom_pairs: int = field(64, "MJX broadphase limit (0 = unlimited)")
    impl: str = field("auto", "physics backend: c (MuJoCo C on host threads), jax (MJX), warp "
                      "(MJX-Warp), auto (c)", choices=IMPLS)
    threads: int = field(0, "CPU threads of the c backend (0 = all cores)")
    sleep_tolerance: float = field(0.0, "island sleeping below this speed, m/s (c; warp on CUDA)")
    noise_a: float = field(DEPTH_NOISE[0], "depth noise std at 0 m, m")
    noise_b: float = field(DEPTH_NOISE[1], "depth noise std growth, 1/m (std = a + b z^2)")
    record: str = field("", "write a rerun recording (.rrd) of chosen episodes to this file")
    record_episodes: int = field(1, "episodes recorded per method in the first level and round")
    seed: int = field(0, "noise and random-view seed")
    time_limit: float = field(0.0, "stop after this many seconds, keeping the unfinished level's "
                              "state in OUT/partial_<level>.msgpack; the same command continues "
                              "it (to the same results); 0 = none")
    batch_episodes: int = field(0, "episodes run at once; a level's others run in further "
                                "batches of that size, one after another (0 = auto: 60 on a "
                                "CPU, 300 on an accelerator)")
    compile_workers: int = field(0, "programs (start, cycle and the two timed one-env programs) "
                                 "compiled at once before a level runs; 0 = auto: all at once "
                                 "on a GPU, one after another on a CPU")

    def __post_init__(self):
        for lv in self.levels:
            if lv not in LEVELS:
                raise ValueError(f"EvalConfig.levels: {lv!r} is not one of {tuple(LEVELS)}")
        for m in self.methods:
            if m not in METHODS:
                raise ValueError(f"EvalConfig.methods: {m!r} is not one of {tuple(METHODS)}")
        if not self.levels or not self.methods:
            raise ValueError("EvalConfig: levels and methods must not be empty")
        check_range("EvalConfig.rounds", self.rounds, 0, 100)
        check_range("EvalConfig.record_episodes", self.record_episodes, 0, 64)
        check_range("EvalConfig.max_geom_pairs", self.max_geom_pairs, 0, 4096)
        check_impl("EvalConfig.impl", self.impl)
        check_range("EvalConfig.threads", self.threads, 0, 4096)
        check_range("EvalConfig.sleep_tolerance", self.sleep_tolerance, 0.0, 1.0)
        check_range("EvalConfig.time_limit", self.time_limit, 0.0, 1e7)
        check_range("EvalConfig.compile_workers", self.compile_workers, 0, 64)
        check_range("EvalConfig.batch_episodes", self.batch_episodes, 0, 1_000_000)
        if self.record and not self.record.endswith(".rrd"):
            raise ValueError(f"EvalConfig.record={self.record!r} must end with .rrd")

    @property
    def cases_path(self) -> pathlib.Path:
        """The case folder named by ``cases``."""
        return DEFAULT_CASES if self.cases == "packaged" else pathlib.Path(self.cases)

    @property
    def policy_path(self) -> str:
        """The policy file named by ``policy`` ('' for none)."""
        return str(DEFAULT_POLICY) if self.policy == "shipped" else self.policy

    @property
    def max_batch(self) -> int:
        """Episodes run at once: ``batch_episodes``, or where 0 the default backend's."""
        return self.batch_episodes or AUTO_BATCH_EPISODES.get(jax.default_backend(),
                                                              AUTO_BATCH_EPISODES_ACCELERATOR)

    @property
    def sleep_settings(self) -> dict:
        """``EnvConfig``'s island-sleeping fields for ``sleep_tolerance`` (none where 0)."""
        return ({"sleep": True, "sleep_tolerance": self.sleep_tolerance}
                if self.sleep_tolerance else {})

    @property
    def num_rounds(self) -> int:
        """Rounds per case: ``rounds``, or where that is 0 the protocol's (1 with ``quick``)."""
        return self.rounds or (QUICK_ROUNDS if self.quick else PROTOCOL_ROUNDS)


def load_policy(path: str, template):
    """Actor parameters from ``path`` (train's ``policy.msgpack``): every array of the actor
    ``template`` must be there with its shape and dtype, else a ``ValueError`` names it."""
    from flax import serialization

    p = pathlib.Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"policy file {p} does not exist (train writes OUT/policy.msgpack)")
    try:
        params = serialization.from_bytes(template, p.read_bytes())
    except Exception as e:
        raise ValueError(f"{p} is not an actor checkpoint of this network ({e})") from e
    for (key, got), want in zip(jax.tree_util.tree_flatten_with_path(params)[0],
                                jax.tree_util.tree_leaves(template)):
        got = np.asarray(got)
        if got.shape != tuple(want.shape) or got.dtype != want.dtype:
            raise ValueError(f"{p}: array {jax.tree_util.keystr(key)} is "
                             f"{got.dtype}{list(got.shape)}, this network needs "
                             f"{want.dtype}{list(want.shape)}")
    return params


# LoopConfig fields that shape the actor's input; DSACConfig fields that shape its network
POLICY_OBSERVATION = ("cloud_points", "cloud_radius", "grasp_geometry",
                      "shape_features")
POLICY_NETWORK = ("feature_path", "encoder")


def policy_configs(path: str):
    """(``LoopConfig``, ``DSACConfig``) a policy file was trained with, in what shapes its
    input (``POLICY_OBSERVATION``: the local cloud's size and radius, the grasp features) and
    its network (``POLICY_NETWORK``), read from ``config.json`` beside it (train writes both
    into its OUT); defaults where there is none (the shipped policy, no policy) or it names
    none. A bad value raises naming the file and the field."""
    from apeg_mjx.dsac.agent import DSACConfig
    from apeg_mjx.loop import LoopConfig

    config = pathlib.Path(path).parent / "config.json" if path else None
    if config is None or not config.is_file():
        return LoopConfig(), DSACConfig()
    try:
        saved = json.loads(config.read_text())
        loop, dsac = saved.get("loop", {}), saved.get("dsac", {})
        return (LoopConfig(**{k: loop[k] for k in POLICY_OBSERVATION if k in loop}),
                DSACConfig(**{k: dsac[k] for k in POLICY_NETWORK if k in dsac}))
    except (ValueError, TypeError, AttributeError) as e:
        raise ValueError(f"{config} (the training config beside policy {path}): {e}") from e


def episode_ids(rounds, cases, num_cases: int) -> np.ndarray:
    """An int per (round, case) of a level: the random keys of that start's episodes come from
    it alone, so their depth noise and random views do not depend on which others share their
    batch, their order, or an interrupt. Every method's episode of a start gets the same keys
    (common random numbers): the same noisy start view, so a paired difference of two methods
    is their choices', not two noise draws' (which changed the confidence pick's first outcome
    in 18 of 60 moderate starts). Physics does depend on the batch, in float rounding: the same
    episode in a batch of another size can end otherwise (quick level, CPU: apeg case 0
    infeasible once in a 4-episode batch, never in the 12-episode one), so a subset of methods
    reruns its episodes only statistically."""
    return (np.asarray(rounds) * num_cases + np.asarray(cases)).astype(np.int32)


def episode_keys(rng, ids):
    """(B, 2) keys, one per episode id: ``rng`` folded with the id."""
    return jax.vmap(lambda i: jax.random.fold_in(rng, i))(ids)


class LevelRunner:
    """One clutter level: the world over its cases, the loop, and the compiled cycle."""

    def __init__(self, scenes, cfg: EvalConfig, actor_params=None, mesh=None):
        from apeg_mjx.assets.ur5e_robotiq import CameraConfig
        from apeg_mjx.dsac.agent import DSAC
        from apeg_mjx.loop import ClosedLoop, map_envs
        from apeg_mjx.world import build_world

        cam = CameraConfig(noise_a=cfg.noise_a, noise_b=cfg.noise_b)
        world = build_world(scenes[0], cam, max_geom_pairs=cfg.max_geom_pairs)
        self.scenes, self.cfg = scenes, cfg
        mesh = mesh if mesh is not None else make_mesh(1)
        n_dev = mesh.devices.size
        episodes = cfg.num_rounds * len(cfg.methods) * len(scenes)
        # Episodes run at once (a multiple of the device count); more run batch after batch.
        self.batch_size = -(-min(episodes, cfg.max_batch) // n_dev) * n_dev
        loop_cfg, dsac_cfg = policy_configs(cfg.policy_path if "apeg" in cfg.methods else "")
        self.loop = ClosedLoop.build(world, scenes, EnvConfig(
            impl=cfg.impl, threads=cfg.threads, warp_envs=self.batch_size,
            **cfg.sleep_settings), loop_cfg)
        self.agent = DSAC(dsac_cfg)
        self.scan = jnp.asarray(scan_views(np.asarray(self.loop.view_pos), self.loop.start_view))
        self._propose_envs = map_envs(self._propose, loop_cfg.propose_chunk)
        self.max_attempts = max(len(scenes[0].object_names) // 2, 1)
        self.actor = actor_params
        self.timing_cache = None  # set by prepare
        # Episodes (the batch axis) are split over the mesh's devices.
        self.mesh = mesh
        E = env_sharding(self.mesh)
        self.batch_sharding = E
        # The env states and proposals are donated (each cycle overwrites them): the inputs
        # the cycle reads are written in place; callers must not reuse what they passed in.
        self.cycle = jax.jit(traced_in_mesh(self._cycle, self.mesh), out_shardings=(E, E, E),
                             donate_argnums=(1, 2))
        self.start = jax.jit(traced_in_mesh(self._start, self.mesh), out_shardings=(E, E))
        # One env's active perception (volumes, view, gains): shown in recordings.
        self.perceive_one = jax.jit(self.loop.perceive)
        # The per-cycle timing's programs, on one env of this process's first device; the
        # timed perception is the static APeG path (one gain). ``compile`` replaces both.
        self.timing_device = jax.local_devices()[0]
        self.perceive_timed = self.perceive_one
        self.grasp_timed = jax.jit(self._grasp_one)
        self.compile_seconds = None  # set by compile

    def batches(self, episodes: int) -> tuple[int, int]:
        """(episodes per batch, batches) that run ``episodes``: at most ``batch_size`` at
        once, fewer where that is all (rounded up to the device count)."""
        n_dev = self.mesh.devices.size
        size = min(self.batch_size, -(-episodes // n_dev) * n_dev)
        return size, -(-episodes // size)

    def example_obs(self, prop):
        """One unbatched policy observation (to initialise or load actor parameters), from
        the first episode of a batch of proposals."""
        return jax.tree_util.tree_map(lambda x: x[0], self.loop.policy_obs(prop))

    def _actor_template(self, prop):
        ex = self.example_obs(prop)
        return self.agent.actor_net.init(jax.random.PRNGKey(0), *(ex[k] for k in OBS_KEYS))

    def prepare(self, st, prop):
        """Actor parameters (the given ones, ``cfg.policy``'s, or a fresh template when
        APeG is not run or no policy is named; replicated over the mesh) and ``timing_cache``,
        from the level's first batch: a one-episode start would compile a second start
        program (~2 min on a CPU)."""
        if self.actor is None:
            template = self._actor_template(prop)
            use = self.cfg.policy_path and "apeg" in self.cfg.methods
            actor = load_policy(self.cfg.policy_path, template) if use else template
            self.actor = put(jax.device_get(actor), replicated(self.mesh))
        if self.timing_cache is None:
            self.timing_cache = self.timing(st)

    def compile(self, rng, ids, cases, nbv, use_policy, scan, workers: int = 0,
                log=print) -> dict:
        """Lowers ``start`` and ``cycle`` for this batch (the arguments ``run_level`` passes)
        and the two timed one-env programs, compiles them up to ``workers`` at once
        (``aot.default_workers``) and puts the compiled programs in place of the jitted ones;
        returns each one's compile seconds. The cycle's actor parameters are lowered as the
        template's shapes, replicated (``prepare`` places them so)."""
        from apeg_mjx.aot import compile_concurrently, default_workers

        if self.compile_seconds is not None:
            return self.compile_seconds
        single = jax.sharding.SingleDeviceSharding(self.timing_device)

        def one_env(tree):
            return jax.tree_util.tree_map(
                lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype, sharding=single), tree)

        def actor_info(lowered, sharding):
            template = jax.eval_shape(self._actor_template, lowered["start"].out_info[1])
            return jax.tree_util.tree_map(
                lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding), template)

        key = jax.random.PRNGKey(0)
        jobs = {
            "start": lambda lowered: self.start.lower(rng, ids, cases, nbv, scan),
            # the cycle's env states and proposals are the start's outputs
            "cycle": lambda lowered: self.cycle.lower(
                actor_info(lowered, replicated(self.mesh)), *lowered["start"].out_info, rng,
                ids, nbv, use_policy, scan),
            "perceive_timed": lambda lowered: self.perceive_timed.lower(
                one_env(lowered["start"].out_info[0]), key),
            "grasp_timed": lambda lowered: self.grasp_timed.lower(
                actor_info(lowered, single), one_env(lowered["start"].out_info[0]),
                lowered["perceive_timed"].out_info[0]),
        }
        done = compile_concurrently(jobs, default_workers(workers, len(jobs)), log)
        for name, (compiled, _) in done.items():
            setattr(self, name, compiled)
        self.compile_seconds = {k: sec for k, (_, sec) in done.items()}
        return self.compile_seconds

    def _propose(self, state, rng, nbv, scan):
        single = self.loop.propose(state, rng, nbv)
        multi = self.loop.propose_scan(state, self.scan, jax.random.fold_in(rng, 1))
        return jax.tree_util.tree_map(lambda a, b: jnp.where(scan, b, a), single, multi)

    def _start(self, rng, ids, cases, nbv, scan):
        keys = episode_keys(rng, ids)
        st = jax.vmap(self.loop.env.reset_to)(keys, cases)
        return st, self._propose_envs(st, keys, nbv, scan)

    def _cycle(self, actor, st, prop, rng, ids, nbv, use_policy, scan):
        obs = self.loop.policy_obs(prop)
        a = jnp.where(use_policy, self.agent.greedy(actor, obs), self.agent.most_confident(obs))
        nxt = jax.vmap(self.loop.env.step)(st, jax.vmap(self.loop.action)(prop, a))
        return nxt, self._propose_envs(nxt, episode_keys(rng, ids), nbv, scan), a

    def _grasp_one(self, actor, s, vol):
        """One env's grasp generation and policy logits, from its volumes ``vol``."""
        prop = self.loop.candidates(vol["points"], vol["valid"], s.obs.seg.reshape(-1),
                                    self.loop.scores[s.info["scene"]], s.obs.cam_pos, 0)
        obs = self.loop.policy_obs(jax.tree_util.tree_map(lambda x: x[None], prop))
        return self.agent.actor_net.apply(actor, *(obs[k][0] for k in OBS_KEYS))

    def timing(self, st) -> dict:
        """Seconds per cycle of one env (the first of the batch ``st``, on ``timing_device``):
        active perception and grasp generation (+ policy)."""
        one = jax.device_put(jax.tree_util.tree_map(lambda x: x[0], st), self.timing_device)
        actor = jax.device_put(self.actor, self.timing_device)
        vol = self.perceive_timed(one, jax.random.PRNGKey(0))[0]
        out = {}
        for name, fn, args in (("active_perception", self.perceive_timed,
                                (one, jax.random.PRNGKey(1))),
                               ("grasp_generation", self.grasp_timed, (actor, one, vol))):
            jax.block_until_ready(fn(*args))
            t = time.perf_counter()
            for _ in range(5):
                jax.block_until_ready(fn(*args))
            out[name] = (time.perf_counter() - t) / 5
        return out


def run_level(level: str, scenes, cfg: EvalConfig, runner: LevelRunner, done_rounds: set,
              recorder=None, progress=None, partial: pathlib.Path | None = None,
              deadline: float | None = None, log=print) -> list[dict] | None:
    """Every method x every round not in ``done_rounds`` x every case, in batches of envs
    (``runner.batches``; the programs compiled first, ``log`` told how long each took).

    The batch's state after each cycle goes to ``partial``; past ``deadline``
    (``time.perf_counter`` seconds) None is returned; a later call with the same settings continues
    from that file (the caller removes it once the level's rows are written)."""
    from apeg_mjx.scene_gen.occlusion import target_occlusion

    eye = np.asarray(runner.loop.view_pos[runner.loop.start_view], np.float64)
    occlusion = [target_occlusion(sc, eye=eye) for sc in scenes]
    methods = list(cfg.methods)
    todo = [r for r in range(cfg.num_rounds) if r not in done_rounds]
    if not todo:
        return []
    grid = np.array([(r, m, c) for r in todo for m in range(len(methods))
                     for c in range(len(scenes))])
    n_real = len(grid)
    # Batches of ``size`` episodes (a multiple of the device count), run one after another;
    # the last is padded with copies of the last episode (dropped below; per-episode keys come
    # from the episode ids, so a copy's or a batch's neighbours change nothing but rounding).
    size, n_batches = runner.batches(n_real)
    grid = np.concatenate([grid, np.repeat(grid[-1:], n_batches * size - n_real, 0)])
    rounds, meth, cases = grid[:, 0], grid[:, 1], grid[:, 2]
    ids = episode_ids(rounds, cases, len(scenes))
    # The recorder's method of each env (-1: not recorded): every episode for a recorder that
    # says so (``every_episode``: diagnosis.Breakdown), else the first ``record_episodes``
    # cases of every method in the first round run (a rerun Recorder).
    rec_meth = np.where(np.arange(len(grid)) < n_real, meth, -1)
    if not getattr(recorder, "every_episode", False):
        every = rec_meth.copy()
        rec_meth[:] = -1
        for m in range(len(methods)):
            rec_meth[np.nonzero((every == m) & (rounds == todo[0]))[0][:cfg.record_episodes]] = m
    scan_motion = _scan_motion(runner)
    rng = jax.random.PRNGKey(cfg.seed)

    def batch_inputs(b):
        sl = slice(b * size, (b + 1) * size)
        return put((np.asarray([METHODS[methods[m]][0] for m in meth[sl]], np.int32),
                    np.asarray([METHODS[methods[m]][1] == "policy" for m in meth[sl]]),
                    np.asarray([METHODS[methods[m]][2] for m in meth[sl]]),
                    np.asarray(cases[sl], np.int32), ids[sl]), runner.batch_sharding)

    nbv, use_policy, scan, cases_in, ids_in = batch_inputs(0)
    runner.compile(rng, ids_in, cases_in, nbv, use_policy, scan, cfg.compile_workers,
                   log=log)
    # Each env's keys come from its (round, case), so its depth noise does too: every
    # method's episode of a start sees the same noisy start view.
    st, prop = runner.start(rng, ids_in, cases_in, nbv, scan)
    runner.prepare(st, prop)
    timing = runner.timing_cache
    A, n = runner.max_attempts, len(grid)
    logs = {"outcome": np.zeros((A, n), np.int32), "target": np.zeros((A, n), bool),
            "motion": np.zeros((A, n), np.float32)}
    meta = {"level": level, "rounds": todo, "methods": methods, "cases": len(scenes),
            "seed": cfg.seed, "policy": cfg.policy, "noise": [cfg.noise_a, cfg.noise_b],
            "max_geom_pairs": cfg.max_geom_pairs, "quick": cfg.quick,
            "impl": runner.loop.env.impl, "batch": size}
    first_batch, first = 0, 0
    if partial is not None and partial.exists():
        # Env states and proposals are the (sharded) tree; the host-side logs, the batch and
        # the cycle reached travel in the file's metadata (the same on every process).
        # Only the physics inputs of the env states are kept (compact_state), so that the file
        # is small enough to move between machines: with the whole mjx.Data it was 1.7 GB.
        (small, saved_prop), saved = load_tree(partial, (compact_state(st), prop),
                                               runner.batch_sharding,
                                               f"eval: the unfinished level in {partial}")
        saved = saved or {}
        if saved.get("settings") != json.loads(json.dumps(meta)):
            raise ValueError(f"{partial} holds an unfinished level run with other settings "
                             f"({saved.get('settings')}) than this one ({meta}); run with "
                             "those or remove the file")
        first_batch, first = int(saved.get("batch", 0)), int(saved["cycle"])
        logs = {k: np.asarray(saved["logs"][k], v.dtype) for k, v in logs.items()}
        bad = [k for k, v in logs.items() if v.shape != (A, n)]
        if bad:
            raise ValueError(f"{partial}: logs {bad} are not {A} cycles x {n} episodes")
        if first > 0:  # else the batch starts afresh below
            st, prop = expand_state(small, st), saved_prop
        if progress is not None:
            progress(first_batch * A + first)
    for b in range(first_batch, n_batches):
        sl = slice(b * size, (b + 1) * size)
        if b > 0:
            nbv, use_policy, scan, cases_in, ids_in = batch_inputs(b)
        if b > first_batch or first == 0:
            if b > 0:
                st, prop = runner.start(rng, ids_in, cases_in, nbv, scan)
            k0 = 0
        else:
            k0 = first
        for k in range(k0, A):
            t_cycle = time.perf_counter()
            if recorder is not None:
                recorder.log_cycle(level, k, st, prop, methods, rec_meth[sl], runner)
            st, prop, a = runner.cycle(runner.actor, st, prop, jax.random.fold_in(rng, k + 1),
                                       ids_in, nbv, use_policy, scan)
            info, done = to_host((st.info, st.done))
            logs["outcome"][k, sl] = info["outcome"]
            logs["target"][k, sl] = np.asarray(done)
            logs["motion"][k, sl] = (info["motion_time"]
                                     + np.where(np.asarray(scan), scan_motion, 0))
            if recorder is not None:
                recorder.log_outcome(level, k, st, methods, rec_meth[sl], a)
            if progress is not None:
                progress(1)
            # A line per cycle as well as the bar: a log file (no terminal) gets no bar updates.
            of_batch = f" of batch {b + 1}/{n_batches}" if n_batches > 1 else ""
            log(f"{level}: cycle {k + 1}/{A}{of_batch} in {time.perf_counter() - t_cycle:.1f} "
                f"s, target grasped in {int(logs['target'][:, :n_real].any(0).sum())} of "
                f"{n_real} episodes")
            nxt = (b, k + 1) if k + 1 < A else (b + 1, 0)
            if partial is not None and nxt[0] < n_batches:
                # After every cycle: a kill at any moment loses at most the cycle in flight.
                save_tree(partial, (compact_state(st), prop),
                          {"settings": meta, "batch": nxt[0], "cycle": nxt[1],
                           "logs": {n: v.tolist() for n, v in logs.items()}})
                if deadline is not None and agreed(time.perf_counter() > deadline):
                    return None
    rows = []
    for e in range(n_real):
        m = methods[meth[e]]
        # Gains are computed by the NBV methods only (random, fixed and scan need none).
        compute = timing["grasp_generation"] + (
            timing["active_perception"] if METHODS[m][0] in (0, 1) and not METHODS[m][2]
            else 0.0)
        em = episode_metrics(logs["outcome"][:, e], logs["target"][:, e],
                             logs["motion"][:, e], compute, runner.max_attempts)
        sc = scenes[cases[e]]
        rows.append({"level": level, "round": int(rounds[e]), "case": int(cases[e]),
                     "method": m, "instruction": sc.instruction, "keyword": sc.keyword,
                     "objects": len(sc.object_names), "initial_occlusion": occlusion[cases[e]],
                     **em})
    return rows


def _scan_motion(runner: LevelRunner) -> float:
    """Seconds to visit the scan views in order at the UR5e speed limits."""
    q = runner.loop.view_q[runner.scan]
    return float(runner.loop.env.motion_time(*q))
