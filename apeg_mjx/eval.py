"""``python -m apeg_mjx.eval``: the paper's experiments (Sec. V) against the baselines.

Methods, on the same simulator, grounding and grasp generator (``METHODS``):

==================  ===================================  ===========================
name                next view                            grasp choice
==================  ===================================  ===========================
apeg                joint occlusion-semantic (V_os)      the RL policy (argmax)
joint_confidence    joint (V_os)                         most confident candidate
breyer_nbv          occlusion only (V_occ)               most confident candidate
random_nbv          a random candidate view              most confident candidate
fixed_view          stays at the start view              most confident candidate
scan6               6 fixed views fused before a grasp   most confident candidate
==================  ===================================  ===========================

Table II's ablations are rows of the same run: none = fixed_view, OVO = breyer_nbv,
OVO + SVO = joint_confidence, OVO + SVO + G-RL = apeg.

Protocol: for each clutter level, the cases in ``--cases DIR/<level>/`` (one object set per
level, so one compile), every method and ``--rounds`` rounds (depth noise re-drawn each round)
run as one batch of envs; an episode ends when a target was grasped or after half the objects
as grasp attempts. Metrics per episode: TSR (target grasped), AGM (grasp attempts), GSR
(successful / executed grasps), ACT (per-cycle compute time of active perception and grasp
generation, measured on one env, plus the simulated motion time), and the initial target
occlusion rate. Outputs go to ``--out`` atomically: ``episodes.csv``, ``table1.md``,
``table2.md``, ``fig5_tsr_vs_occlusion.png``, ``fig4_outcomes.png``, ``timing.json``;
finished (level, round) batches are not rerun after an interrupt, and with ``--time-limit`` a
level cut short keeps its batch's state (``partial_<level>.msgpack``) for the next call to
continue, to the same results: every episode's random keys come from its (round, method, case)
alone. ``--record FILE.rrd`` writes a rerun recording of chosen episodes (of a continued level:
the cycles of that call).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import json
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from apeg_mjx.config import add_flags, check_choice, check_range, field, from_flags
from apeg_mjx.dsac.agent import OBS_KEYS
from apeg_mjx.env import (INFEASIBLE, NO_GRASP, SUCCESS, EnvConfig, compact_state,
                          expand_state)
from apeg_mjx.physics import IMPLS
from apeg_mjx.io_utils import atomic_write_bytes, atomic_write_text, enable_jax_cache
from apeg_mjx.sharding import (DistConfig, agreed, env_sharding, initialize, is_main_process,
                               load_tree, make_mesh, put, replicated, save_tree, to_host,
                               traced_in_mesh)

METHODS = {  # name -> (next-view rule index into loop.NBV_MODES, grasp choice, scan)
    "apeg": (0, "policy", False),
    "joint_confidence": (0, "confidence", False),
    "breyer_nbv": (1, "confidence", False),
    "random_nbv": (2, "confidence", False),
    "fixed_view": (3, "confidence", False),
    "scan6": (3, "confidence", True),
}
METHOD_INDEX = {m: i for i, m in enumerate(METHODS)}  # fixed: part of every episode's id
TABLE1 = ("apeg", "breyer_nbv", "random_nbv", "fixed_view", "scan6")
TABLE2 = (("none", "fixed_view"), ("OVO", "breyer_nbv"), ("OVO + SVO", "joint_confidence"),
          ("OVO + SVO + G-RL", "apeg"))
LEVELS = {"moderate": 20, "severe": 30}
QUICK_LEVELS = {"moderate": 6, "severe": 8}
PROTOCOL_ROUNDS = 5  # the paper's
QUICK_ROUNDS = 1  # --quick is a minutes-long check of the whole loop, not a measurement
SCAN_VIEWS = 6
CASES_VERSION = 1
DEFAULT_CASES = pathlib.Path("experiments") / "cases"  # in the checkout, versioned
DEFAULT_POLICY = pathlib.Path(__file__).resolve().parent / "data" / "policy.msgpack"
EPISODE_FIELDS = ("level", "round", "case", "method", "instruction", "keyword", "objects",
                  "initial_occlusion", "target_success", "attempts", "grasps",
                  "grasp_successes", "infeasible", "no_grasp", "motion_time_s", "compute_time_s",
                  "act_s")


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    out: str = field("runs/eval", "folder for tables, episodes.csv and figures")
    cases: str = field(str(DEFAULT_CASES), "folder with one sub-folder of case files per level "
                       "(relative to the working directory)")
    levels: tuple[str, ...] = field(("moderate", "severe"), "clutter levels to run")
    methods: tuple[str, ...] = field(tuple(METHODS), "methods to run")
    rounds: int = field(0, "rounds per case (depth noise re-drawn each round); 0 = the "
                        f"protocol's {PROTOCOL_ROUNDS}, or {QUICK_ROUNDS} with --quick")
    policy: str = field(str(DEFAULT_POLICY), "actor parameters (train's policy.msgpack); "
                        "'' = untrained initial parameters (for tests)")
    quick: bool = field(False, "small scenes made on the fly, 2 cases, 1 round: minutes on a CPU")
    max_geom_pairs: int = field(64, "MJX broadphase limit (0 = unlimited)")
    impl: str = field("auto", "physics backend: c (MuJoCo C on host threads), jax (MJX), warp "
                      "(MJX-Warp), auto (c)", choices=IMPLS)
    threads: int = field(0, "CPU threads of the c backend (0 = all cores)")
    noise_a: float = field(0.0005, "depth noise std at 0 m, m")
    noise_b: float = field(0.0025, "depth noise std growth, 1/m (std = a + b z^2)")
    record: str = field("", "write a rerun recording (.rrd) of chosen episodes to this file")
    record_episodes: int = field(1, "episodes recorded per method in the first level and round")
    seed: int = field(0, "noise and random-view seed")
    time_limit: float = field(0.0, "stop after this many seconds, keeping the unfinished level's "
                              "state in OUT/partial_<level>.msgpack; the same command continues "
                              "it (to the same results); 0 = none")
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
        check_choice("EvalConfig.impl", self.impl, IMPLS)
        check_range("EvalConfig.threads", self.threads, 0, 4096)
        check_range("EvalConfig.time_limit", self.time_limit, 0.0, 1e7)
        check_range("EvalConfig.compile_workers", self.compile_workers, 0, 64)
        if self.record and not self.record.endswith(".rrd"):
            raise ValueError(f"EvalConfig.record={self.record!r} must end with .rrd")

    @property
    def num_rounds(self) -> int:
        """Rounds per case: ``rounds``, or where that is 0 the protocol's (1 with ``quick``)."""
        return self.rounds or (QUICK_ROUNDS if self.quick else PROTOCOL_ROUNDS)


# --- cases -----------------------------------------------------------------------------------

def make_cases(folder, level: str, count: int, seed: int, objects: int | None = None):
    """``count`` case files of one object set at ``level`` in ``folder`` (atomic writes)."""
    import os

    from apeg_mjx.scene_gen.case_file import write_case
    from apeg_mjx.scene_gen.scene import scene_set

    n = objects or LEVELS[level]
    folder = pathlib.Path(folder)
    scenes = scene_set(n, range(seed, seed + count), level, min(os.cpu_count() or 1, 16))
    for k, sc in enumerate(scenes):
        write_case(sc, folder / f"case_{k:02d}.txt")
    manifest = {"version": CASES_VERSION, "level": level, "objects": n, "count": count,
                "seed": seed, "command": f"python -m apeg_mjx.eval --make-cases {folder.parent} "
                f"--make-level {level} --make-count {count} --seed {seed}"}
    atomic_write_text(folder / "manifest.json", json.dumps(manifest, indent=2) + "\n")
    return scenes


def load_cases(folder):
    from apeg_mjx.scene_gen.case_file import read_case

    folder = pathlib.Path(folder)
    files = sorted(folder.glob("case_*.txt"))
    if not files:
        raise FileNotFoundError(f"no case files (case_*.txt) in {folder}; make them with "
                                "python -m apeg_mjx.eval --make-cases DIR")
    scenes = [read_case(f) for f in files]
    names = scenes[0].object_names
    for f, sc in zip(files, scenes):
        if sc.object_names != names:
            raise ValueError(f"{f}: its objects differ from {files[0].name}'s; the cases of one "
                             "level share one object set (one compiled world)")
    return scenes


# --- metrics ---------------------------------------------------------------------------------

def episode_metrics(outcomes, targets, motion_times, compute_time_s: float, max_attempts: int):
    """One episode's metrics from its per-cycle log (stops at the first target or the limit).

    ``outcomes`` env outcome codes per cycle, ``targets`` whether that cycle grasped a target,
    ``motion_times`` simulated motion seconds per cycle; ``compute_time_s`` per cycle.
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
            "act_s": motion + n * compute_time_s}


def summarize(rows) -> dict:
    """(level, method) -> TSR / AGM / GSR / ACT: mean and std over rounds."""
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
        }
    return out


def _fmt(ms) -> str:
    return f"{ms[0]:.3f} ± {ms[1]:.3f}"


def table1_md(summary, levels, timing, policy_note: str = "") -> str:
    lines = ["# Table I: target success (TSR), grasp attempts (AGM), grasp success (GSR), "
             "task time (ACT, s)", "",
             "| method | level | TSR | AGM | GSR | ACT (s) | episodes |",
             "|---|---|---|---|---|---|---|"]
    for m in TABLE1:
        for lv in levels:
            s = summary.get((lv, m))
            if s:
                lines.append(f"| {m} | {lv} | {_fmt(s['TSR'])} | {_fmt(s['AGM'])} | "
                             f"{_fmt(s['GSR'])} | {_fmt(s['ACT'])} | {s['episodes']} |")
    lines += ["", "Mean ± std over rounds. Per-cycle compute time (one env, on the machine that "
              "ran the level; timing.json): "
              + ", ".join(f"{k} {v * 1000:.1f} ms" for k, v in timing.items()), ""]
    if policy_note:
        lines += [f"Policy of apeg: {policy_note}", ""]
    return "\n".join(lines)


def table2_md(summary, levels) -> str:
    lines = ["# Table II: ablations (TSR / AGM)", "", "| modules | method | " +
             " | ".join(f"{lv} TSR | {lv} AGM" for lv in levels) + " |",
             "|---|---|" + "---|---|" * len(levels)]
    for label, m in TABLE2:
        cells = []
        for lv in levels:
            s = summary.get((lv, m))
            cells += [_fmt(s["TSR"]), _fmt(s["AGM"])] if s else ["-", "-"]
        lines.append(f"| {label} | {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _png(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def figures(out: pathlib.Path, rows) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = [m for m in METHODS if any(r["method"] == m for r in rows)]
    fig, ax = plt.subplots(figsize=(6.5, 4))
    bins = np.linspace(0, 1, 5)
    for m in methods:
        occ = np.array([float(r["initial_occlusion"]) for r in rows if r["method"] == m])
        ok = np.array([float(r["target_success"]) for r in rows if r["method"] == m])
        idx = np.clip(np.digitize(occ, bins) - 1, 0, len(bins) - 2)
        xs, ys = [], []
        for b in range(len(bins) - 1):
            if np.any(idx == b):
                xs.append(0.5 * (bins[b] + bins[b + 1]))
                ys.append(ok[idx == b].mean())
        ax.plot(xs, ys, "o-", label=m)
    # Episodes per occlusion bin (the same for every method: each runs every case and round),
    # so a bin's TSR can be read against how many episodes it rests on.
    if methods:
        occ = np.array([float(r["initial_occlusion"]) for r in rows if r["method"] == methods[0]])
        counts = np.histogram(np.clip(occ, 0, 1), bins)[0]
        for b, n in enumerate(counts):
            if n:
                ax.annotate(f"n={n}", (0.5 * (bins[b] + bins[b + 1]), 0.02), ha="center",
                            fontsize=7, color="0.4")
        ax.legend(fontsize=7)
    ax.set_xticks(bins)
    ax.set_xlim(0, 1)
    ax.set_xlabel("initial target occlusion rate (bins of 0.25; n = episodes per method)")
    ax.set_ylabel("TSR")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title("Fig. 5: target success vs initial occlusion")
    fig.tight_layout()
    atomic_write_bytes(out / "fig5_tsr_vs_occlusion.png", _png(fig))

    fig, ax = plt.subplots(figsize=(8, 4))
    kinds = ("grasp_successes", "failed", "infeasible", "no_grasp")
    bottom = np.zeros(len(methods))
    for kind in kinds:
        vals = []
        for m in methods:
            sel = [r for r in rows if r["method"] == m]
            if kind == "failed":
                v = sum(int(r["grasps"]) - int(r["grasp_successes"]) - int(r["infeasible"])
                        for r in sel)
            else:
                v = sum(int(r[kind]) for r in sel)
            vals.append(v / max(len(sel), 1))
        ax.bar(methods, vals, bottom=bottom, label=kind.replace("_", " "))
        bottom += np.array(vals)
    ax.set_ylabel("cycles per episode")
    ax.set_title("Fig. 4: grasp-cycle outcomes per episode")
    ax.tick_params(axis="x", labelrotation=20, labelsize=8)
    if methods:
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    atomic_write_bytes(out / "fig4_outcomes.png", _png(fig))


# --- running ---------------------------------------------------------------------------------

def load_policy(path: str, template):
    from flax import serialization

    p = pathlib.Path(path)
    if not p.exists():
        raise FileNotFoundError(f"policy file {p} does not exist (train writes OUT/policy.msgpack)")
    try:
        return serialization.from_bytes(template, p.read_bytes())
    except Exception as e:
        raise ValueError(f"{p} is not an actor checkpoint of this network ({e})") from e


def episode_ids(rounds, methods, cases, num_cases: int) -> np.ndarray:
    """A unique int per (round, method, case) of a level, ``methods`` as ``METHOD_INDEX``
    values: the episode's random keys come from it alone, so its depth noise and random views
    do not depend on which others share its batch, their order, or an interrupt. Its physics
    does, in float rounding: the same episode in a batch of another size can end otherwise
    (quick level, CPU: apeg case 0 infeasible once in a 4-episode batch, never in the
    12-episode one), so a subset of methods reruns its episodes only statistically."""
    return ((np.asarray(rounds) * len(METHODS) + np.asarray(methods)) * num_cases
            + np.asarray(cases)).astype(np.int32)


def episode_keys(rng, ids):
    """(B, 2) keys, one per episode id: ``rng`` folded with the id."""
    return jax.vmap(lambda i: jax.random.fold_in(rng, i))(ids)


def scan_views(view_pos: np.ndarray, start: int, count: int = SCAN_VIEWS) -> np.ndarray:
    """``count`` views spread over the view table by farthest-point selection from ``start``."""
    chosen = [start]
    d = np.linalg.norm(view_pos - view_pos[start], axis=1)
    while len(chosen) < min(count, len(view_pos)):
        nxt = int(np.argmax(d))
        chosen.append(nxt)
        d = np.minimum(d, np.linalg.norm(view_pos - view_pos[nxt], axis=1))
    return np.asarray(chosen, np.int32)


class LevelRunner:
    """One clutter level: the world over its cases, the loop, and the compiled cycle."""

    def __init__(self, scenes, cfg: EvalConfig, actor_params=None, mesh=None):
        from apeg_mjx.assets.ur5e_robotiq import CameraConfig
        from apeg_mjx.dsac.agent import DSAC
        from apeg_mjx.loop import ClosedLoop
        from apeg_mjx.world import build_world

        cam = CameraConfig(noise_a=cfg.noise_a, noise_b=cfg.noise_b)
        world = build_world(scenes[0], cam, max_geom_pairs=cfg.max_geom_pairs)
        self.scenes, self.cfg = scenes, cfg
        self.loop = ClosedLoop.build(world, scenes, EnvConfig(impl=cfg.impl, threads=cfg.threads))
        self.agent = DSAC()
        self.scan = jnp.asarray(scan_views(np.asarray(self.loop.view_pos), self.loop.start_view))
        self.max_attempts = max(len(scenes[0].object_names) // 2, 1)
        self.actor = actor_params
        self.timing_cache = None  # set by prepare
        # Episodes (the batch axis) are split over the mesh's devices.
        self.mesh = mesh if mesh is not None else make_mesh(1)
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
            use = self.cfg.policy and "apeg" in self.cfg.methods
            actor = load_policy(self.cfg.policy, template) if use else template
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
        return st, jax.vmap(self._propose)(st, keys, nbv, scan)

    def _cycle(self, actor, st, prop, rng, ids, nbv, use_policy, scan):
        obs = self.loop.policy_obs(prop)
        logits = jax.vmap(lambda *x: self.agent.actor_net.apply(actor, *x))(
            *(obs[k] for k in OBS_KEYS))
        policy = jnp.argmax(jnp.where(prop.mask, logits, -jnp.inf), -1)
        confident = jnp.argmax(jnp.where(prop.mask, prop.score, -jnp.inf), -1)
        a = jnp.where(use_policy, policy, confident)
        nxt = jax.vmap(self.loop.env.step)(st, jax.vmap(self.loop.action)(prop, a))
        return nxt, jax.vmap(self._propose)(nxt, episode_keys(rng, ids), nbv, scan), a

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


def _read_rows(path: pathlib.Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _write_rows(path: pathlib.Path, rows) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=EPISODE_FIELDS)
    w.writeheader()
    for r in rows:
        w.writerow({k: r[k] for k in EPISODE_FIELDS})
    atomic_write_text(path, buf.getvalue())


def run_level(level: str, scenes, cfg: EvalConfig, runner: LevelRunner, done_rounds: set,
              recorder=None, progress=None, partial: pathlib.Path | None = None,
              deadline: float | None = None, log=print) -> list[dict] | None:
    """Every method x every round not in ``done_rounds`` x every case: one batch of envs
    (its programs compiled first, ``log`` told how long each took).

    Past ``deadline`` (``time.perf_counter`` seconds) the batch's state after the last cycle
    goes to ``partial`` and None is returned; a later call with the same settings continues
    from that file (and removes it when the level is done)."""
    from apeg_mjx.scene_gen.scene import target_occlusion

    occlusion = [target_occlusion(sc) for sc in scenes]
    methods = list(cfg.methods)
    todo = [r for r in range(cfg.num_rounds) if r not in done_rounds]
    if not todo:
        return []
    grid = np.array([(r, m, c) for r in todo for m in range(len(methods))
                     for c in range(len(scenes))])
    n_real = len(grid)
    # Padded with copies of the last episode to a multiple of the device count (dropped below;
    # per-episode keys come from jax.random.split, whose first rows do not depend on the count).
    n_dev = runner.mesh.devices.size
    grid = np.concatenate([grid, np.repeat(grid[-1:], -n_real % n_dev, 0)])
    rounds, meth, cases = grid[:, 0], grid[:, 1], grid[:, 2]
    ids = episode_ids(rounds, [METHOD_INDEX[methods[m]] for m in meth], cases, len(scenes))
    nbv, use_policy, scan, cases_in, ids_in = put((
        np.asarray([METHODS[methods[m]][0] for m in meth], np.int32),
        np.asarray([METHODS[methods[m]][1] == "policy" for m in meth]),
        np.asarray([METHODS[methods[m]][2] for m in meth]),
        np.asarray(cases, np.int32), ids), runner.batch_sharding)
    scan_motion = _scan_motion(runner)
    # The recorder's method of each env (-1: a padding copy); a Recorder draws the first
    # cases of every method, which are those of the first round run.
    rec_meth = meth.copy()
    rec_meth[n_real:] = -1
    rng = jax.random.PRNGKey(cfg.seed)
    runner.compile(rng, ids_in, cases_in, nbv, use_policy, scan, cfg.compile_workers,
                   log=log)
    # Each env's keys come from its (round, method, case), so its depth noise does too.
    st, prop = runner.start(rng, ids_in, cases_in, nbv, scan)
    runner.prepare(st, prop)
    timing = runner.timing_cache
    A, n = runner.max_attempts, len(grid)
    logs = {"outcome": np.zeros((A, n), np.int32), "target": np.zeros((A, n), bool),
            "motion": np.zeros((A, n), np.float32)}
    meta = {"level": level, "rounds": todo, "methods": methods, "cases": len(scenes),
            "seed": cfg.seed, "policy": cfg.policy, "noise": [cfg.noise_a, cfg.noise_b],
            "max_geom_pairs": cfg.max_geom_pairs, "quick": cfg.quick,
            "impl": runner.loop.env.impl}
    first = 0
    if partial is not None and partial.exists():
        # Env states and proposals are the (sharded) tree; the host-side logs and the cycle
        # reached travel in the file's metadata (the same on every process).
        # Only the physics inputs of the env states are kept (compact_state), so that the file
        # is small enough to move between machines: with the whole mjx.Data it was 1.7 GB.
        (small, prop), saved = load_tree(partial, (compact_state(st), prop),
                                         runner.batch_sharding,
                                         f"eval: the unfinished level in {partial}")
        st = expand_state(small, st)
        saved = saved or {}
        if saved.get("settings") != json.loads(json.dumps(meta)):
            raise ValueError(f"{partial} holds an unfinished level run with other settings "
                             f"({saved.get('settings')}) than this one ({meta}); run with "
                             "those or remove the file")
        first = int(saved["cycle"])
        logs = {k: np.asarray(saved["logs"][k], v.dtype) for k, v in logs.items()}
        bad = [k for k, v in logs.items() if v.shape != (A, n)]
        if bad:
            raise ValueError(f"{partial}: logs {bad} are not {A} cycles x {n} episodes")
        if progress is not None:
            progress(first)
    for k in range(first, A):
        t_cycle = time.perf_counter()
        if recorder is not None:
            recorder.log_cycle(level, k, st, prop, methods, rec_meth, runner)
        st, prop, a = runner.cycle(runner.actor, st, prop, jax.random.fold_in(rng, k + 1),
                                   ids_in, nbv, use_policy, scan)
        info, done = to_host((st.info, st.done))
        logs["outcome"][k] = info["outcome"]
        logs["target"][k] = np.asarray(done)
        logs["motion"][k] = info["motion_time"] + np.where(np.asarray(scan), scan_motion, 0)
        if recorder is not None:
            recorder.log_outcome(level, k, st, methods, rec_meth, a)
        if progress is not None:
            progress(1)
        # A line per cycle as well as the bar: a log file (no terminal) gets no bar updates.
        log(f"{level}: cycle {k + 1}/{A} in {time.perf_counter() - t_cycle:.1f} s, "
            f"target grasped in {int(logs['target'][:k + 1, :n_real].any(0).sum())} of "
            f"{n_real} episodes")
        if (deadline is not None and k + 1 < A and partial is not None
                and agreed(time.perf_counter() > deadline)):
            save_tree(partial, (compact_state(st), prop),
                      {"settings": meta, "cycle": k + 1,
                       "logs": {n: v.tolist() for n, v in logs.items()}})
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
    if partial is not None and is_main_process():
        partial.unlink(missing_ok=True)
    return rows


def _scan_motion(runner: LevelRunner) -> float:
    """Seconds to visit the scan views in order at the UR5e speed limits."""
    q = runner.loop.view_q[runner.scan]
    return float(runner.loop.env.motion_time(*q))


def run(cfg: EvalConfig, progress: bool = True, actor_params=None,
        dist: DistConfig = DistConfig()) -> dict:
    """The whole protocol (resumable), episodes split over ``dist.devices``; returns the
    summary. In a multi-host run every process computes its shards and process 0 writes."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    out = pathlib.Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "episodes.csv"
    rows = _read_rows(csv_path)
    timing_all = {}
    tpath = out / "timing.json"
    if tpath.exists():
        timing_all = json.loads(tpath.read_text())
    recorder = None
    mesh = make_mesh(dist.devices)
    if cfg.record and jax.process_count() > 1:
        raise ValueError("--record: recordings are written by a single-process run; drop "
                         "--record or run on one host")
    if cfg.record:
        from apeg_mjx.recording import Recorder

        recorder = Recorder(cfg.record, cfg.record_episodes)
    levels = QUICK_LEVELS if cfg.quick else LEVELS
    deadline = time.perf_counter() + cfg.time_limit if cfg.time_limit > 0 else None
    ran, stopped = False, ""
    with Progress(TextColumn("[bold]eval {task.fields[level]}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), disable=not progress) as bar:
        for i, level in enumerate(cfg.levels):
            done = {int(r["round"]) for r in rows if r["level"] == level}
            if len(done) >= cfg.num_rounds:
                continue  # finished before an interrupt: not rerun
            if ran and deadline is not None and agreed(time.perf_counter() > deadline):
                stopped = (f"time limit {cfg.time_limit:g} s reached before the {level} level; "
                           "run the same command again to continue")
                break
            if cfg.quick:
                scenes = make_cases(out / "cases" / level, level, 2, cfg.seed + 7 * i,
                                    levels[level])
            else:
                scenes = load_cases(pathlib.Path(cfg.cases) / level)
            runner = LevelRunner(scenes, cfg, actor_params, mesh=mesh)
            task = bar.add_task("eval", total=runner.max_attempts, level=level)
            rec = recorder if i == 0 else None
            new = run_level(level, scenes, cfg, runner, done, rec,
                            lambda n, task=task: bar.update(task, advance=n),
                            out / f"partial_{level}.msgpack", deadline,
                            log=bar.console.print if is_main_process() else lambda *a: None)
            timing_all[level] = runner.timing_cache
            if is_main_process():
                atomic_write_text(tpath, json.dumps(timing_all, indent=2) + "\n")
            if rec is not None:
                rec.close()
                recorder = None
            if new is None:
                stopped = (f"time limit {cfg.time_limit:g} s reached in the {level} level; its "
                           f"state is in {out}/partial_{level}.msgpack: run the same command "
                           "again to continue")
                break
            rows.extend(new)
            ran = True  # a call always makes progress; later levels wait for the next one
            if is_main_process():  # tables too: a process killed in the next level loses none
                _write_rows(csv_path, rows)
                _write_tables(out, cfg, rows, summarize(rows), timing_all, actor_params)
    if recorder is not None:  # nothing was left to run in the first level
        recorder.close()
    if stopped and is_main_process():
        print(stopped)  # after the progress bar, which would cut a long line short
    summary = summarize(rows)
    if is_main_process():
        _write_tables(out, cfg, rows, summary, timing_all, actor_params)
    return summary


def _write_tables(out: pathlib.Path, cfg: EvalConfig, rows, summary, timing_all,
                  actor_params) -> None:
    """Tables I and II and the figures from the episodes so far (atomic writes)."""
    levels_run = [lv for lv in cfg.levels if any(r["level"] == lv for r in rows)]
    timing = {k: v for lv in levels_run for k, v in timing_all.get(lv, {}).items()}
    atomic_write_text(out / "table1.md", table1_md(summary, levels_run, timing,
                                                   _policy_note(cfg, actor_params)))
    atomic_write_text(out / "table2.md", table2_md(summary, levels_run))
    figures(out, rows)


def _policy_note(cfg: EvalConfig, actor_params) -> str:
    if actor_params is not None:
        return "parameters passed by the caller"
    if not cfg.policy:
        return "untrained initial parameters (--policy '')"
    info = pathlib.Path(cfg.policy).with_suffix(".json")
    status = json.loads(info.read_text()).get("status", "") if info.exists() else ""
    return f"{cfg.policy}" + (f" ({status})" if status else "")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m apeg_mjx.eval", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_flags(p, EvalConfig)
    add_flags(p.add_argument_group("devices and hosts"), DistConfig)
    g = p.add_argument_group("making new case files")
    g.add_argument("--make-cases", metavar="DIR", help="write case files to DIR/<level>/ and exit")
    g.add_argument("--make-level", choices=tuple(LEVELS), default="moderate")
    g.add_argument("--make-count", type=int, default=10)
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    enable_jax_cache()
    try:
        if args.make_cases:
            if not 1 <= args.make_count <= 1000:
                raise ValueError(f"--make-count={args.make_count} is outside [1, 1000]")
            folder = pathlib.Path(args.make_cases) / args.make_level
            make_cases(folder, args.make_level, args.make_count, args.seed)
            print(f"wrote {args.make_count} cases to {folder}")
            return 0
        cfg = from_flags(EvalConfig, args)
        dist = from_flags(DistConfig, args)
        initialize(dist)
        summary = run(cfg, dist=dist)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for (lv, m), s in summary.items():
        print(f"{lv:>8} {m:>17}: TSR {_fmt(s['TSR'])}  AGM {_fmt(s['AGM'])}  GSR {_fmt(s['GSR'])}"
              f"  ACT {_fmt(s['ACT'])} s  ({s['episodes']} episodes)")
    print(f"wrote {cfg.out}/table1.md, table2.md, episodes.csv, figures")
    return 0


if __name__ == "__main__":
    sys.exit(main())
