"""Grasp outcomes against the physics step budget, and between backends, on fixed clutter grasps.

The fixed grasps: on each committed moderate case (20 objects) at the start view, the grasp
module's ``--per-case`` most confident candidates (the confidence pick and the next ones, on the
target or, where none is graspable, on its neighbours), each executed alone from the same start
state. Every setting executes the same grasps from the same states; an outcome agrees with the
reference when the outcome class (success / failure / infeasible) and the object lifted are the
same. Settings: the physics timestep, and a factor on every phase's duration (approach, close,
lift, hold), so ``steps`` = (0.8 s x factor) / timestep; the reference is the package's. A
third field, JITTER (m), moves every object's start by up to that much: the reference setting
with a 10 um jitter shows how far clutter outcomes agree with themselves (the floor no cheaper
setting can beat).

    python experiments/grasp_steps.py --impl c                       # the step-budget sweep
    python experiments/grasp_steps.py --impl c jax --settings 0.002:1   # backends agreement
    python experiments/grasp_steps.py --impl jax --settings 0.002:1 --per-case 10 --chunk 16 \
        --json F                             # MJX-JAX on a CPU, 16 at a time; rerun continues
    python experiments/grasp_steps.py --table a.json b.json             # earlier runs' rows

Prints a table: per backend and setting, physics steps per grasp, the rate of outcomes equal to
the reference's (the first row) and to the backend's own first setting's, successes, and grasp
attempts/s.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
from rich.table import Table

from apeg_mjx import reports
from apeg_mjx.env import GRASP_PHASES, EnvConfig, GraspAction
from apeg_mjx.io_utils import atomic_write_text
from apeg_mjx.loop import ClosedLoop
from apeg_mjx.world import build_world

console = reports.console()
PHASES = tuple(f"{name}_seconds" for name in GRASP_PHASES)
DEFAULT_SETTINGS = ("0.002:1", "0.002:1:1e-5", "0.002:0.75", "0.002:0.5", "0.003:1", "0.004:1",
                    "0.004:0.9", "0.004:0.75", "0.004:0.5", "0.005:1", "0.005:0.6", "0.008:1")


def fixed_grasps(scenes, per_case: int):
    """(world, case of each grasp (G,), actions (G,), aimed-at object of each (G,)) for the
    top ``per_case`` candidates of each case at its start view."""
    world = build_world(scenes[0])
    loop = ClosedLoop.build(world, scenes, EnvConfig(impl="c"))
    n = len(scenes)
    keys = jax.random.split(jax.random.PRNGKey(0), n)

    @jax.jit
    def start(keys):
        st = jax.vmap(loop.env.reset_to)(keys, jnp.arange(n))
        return st, jax.vmap(loop.propose)(st, keys)

    st, prop = jax.device_get(start(keys))
    rows = []
    for c in range(n):
        order = np.argsort(-np.where(prop.mask[c], prop.score[c], -1.0))
        rows += [(c, int(k)) for k in order[:per_case] if prop.mask[c, k]]
    case = np.array([r[0] for r in rows])
    k = np.array([r[1] for r in rows])
    view_q = np.asarray(loop.view_q)[np.asarray(prop.view)[case]]
    act = GraspAction(pos=prop.pos[case, k], rot=prop.rot[case, k], width=prop.width[case, k],
                      view_q=view_q, execute=np.ones(len(rows), bool))
    return world, case, act, np.asarray(prop.target)[case]


def run_setting(world, scenes, case, act, impl: str, dt: float, factor: float, threads: int,
                jitter: float = 0.0, setup=None, chunk: int = 0, done=None, progress=None,
                **env_kw):
    """The fixed grasps executed on ``impl`` at timestep ``dt`` (0: the backend's) with every
    phase's duration times ``factor``, ``chunk`` grasps at a time (0: all at once; MJX-JAX's
    grasp step needs about 0.2 GB an env); ``env_kw``: other EnvConfig fields; ``setup(env)``
    runs before the compile. ``done``: an earlier partial result of this setting (its first
    grasps' outcomes) to continue; ``progress(partial)`` is called after each chunk with the
    grasps done so far. Each grasp's outcome is the same whatever the chunk (one simulation
    each, its own key)."""
    base = EnvConfig()
    G = len(case)
    n = min(chunk or G, G)
    cfg = EnvConfig(impl=impl, threads=threads, sim_dt=dt, warp_envs=n,
                    **{p: getattr(base, p) * factor for p in PHASES}, **env_kw)
    loop = ClosedLoop.build(world, scenes, cfg)
    env = loop.env
    if setup is not None:
        setup(env)
    if jitter:  # every object's start moved by up to +-jitter m in x, y and z
        shift = np.zeros(env.bank_qpos.shape, np.float32)
        noise = np.random.default_rng(0).uniform(-jitter, jitter, shift.shape)
        for a in world.object_qadr:
            shift[:, a:a + 3] = noise[:, a:a + 3]
        env.bank_qpos = env.bank_qpos + shift

    @jax.jit
    def grasp(keys, scene, act):
        st = jax.vmap(env.reset_to)(keys, scene)
        out = jax.vmap(env.step)(st, act)
        return out.info["outcome"], out.info["grasped"]

    keys = np.asarray(jax.random.split(jax.random.PRNGKey(1), G))
    scene = np.asarray(case, np.int32)
    pick = lambda idx: (keys[idx], scene[idx], jax.tree_util.tree_map(lambda x: x[idx], act))  # noqa: E731
    compiled = grasp.lower(*pick(np.arange(n))).compile()
    part = done or {"outcome": [], "grasped": [], "seconds": 0.0}
    for start in range(len(part["outcome"]), G, n):
        idx = np.minimum(np.arange(start, start + n), G - 1)  # the last chunk padded
        t0 = time.perf_counter()
        outcome, grasped = jax.device_get(compiled(*pick(idx)))
        m = min(n, G - start)
        part = {"outcome": part["outcome"] + outcome[:m].tolist(),
                "grasped": part["grasped"] + grasped[:m].tolist(),
                "seconds": part["seconds"] + time.perf_counter() - t0}
        if progress is not None and len(part["outcome"]) < G:
            progress(part)
    steps = sum(env.grasp_phase_steps().values())
    return {"impl": env.impl, "dt": env.dt, "factor": factor, "jitter": jitter, "steps": steps,
            "outcome": part["outcome"], "grasped": part["grasped"], "seconds": part["seconds"],
            "grasps_per_s": G / part["seconds"]}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--impl", nargs="+", default=["c"], choices=["c", "jax", "warp"])
    p.add_argument("--settings", nargs="+", default=list(DEFAULT_SETTINGS),
                   metavar="TIMESTEP:FACTOR[:JITTER]",
                   help="physics timestep (s), phase-time factor, start jitter (m)")
    p.add_argument("--per-case", type=int, default=40, help="grasps per moderate case (at most)")
    p.add_argument("--threads", type=int, default=0, help="c backend threads (0 = all)")
    p.add_argument("--chunk", type=int, default=0,
                   help="grasps executed at once (0 = all; MJX-JAX on a CPU: 16 or so)")
    p.add_argument("--json", default=None,
                   help="rows written after each setting, progress after each chunk; an "
                        "existing file's rows are kept and its unfinished setting continued")
    p.add_argument("--table", nargs="+", default=None, metavar="JSON",
                   help="print the table of earlier runs' --json files (rows in the given order; "
                        "the same fixed grasps) and run nothing")
    args = p.parse_args(argv)
    if args.chunk < 0:
        p.error(f"--chunk {args.chunk}: grasps at once must be >= 0 (0 = all)")
    if args.table:
        rows = [r for f in args.table for r in json.loads(open(f).read())["rows"]]
        sizes = {len(r["outcome"]) for r in rows}
        if len(sizes) != 1:
            p.error(f"--table: the files' rows hold different grasp counts {sorted(sizes)}")
        console.print(steps_table(rows, sizes.pop()))
        return
    from apeg_mjx.cases import DEFAULT_CASES, load_cases

    scenes = load_cases(DEFAULT_CASES / "moderate")
    world, case, act, _ = fixed_grasps(scenes, args.per_case)
    console.print(f"{len(case)} fixed grasps on {len(scenes)} moderate cases; jax "
                  f"{jax.__version__} {jax.devices()}")
    rows, partial = earlier_rows(args.json, len(case)) if args.json else ([], None)
    save = lambda part=None: args.json and atomic_write_text(  # noqa: E731
        args.json, json.dumps({"rows": rows} | ({"partial": part} if part else {}), indent=1))
    for impl in args.impl:
        for s in args.settings:
            dt, factor, *jit = (float(x) for x in s.split(":"))
            key = {"impl": impl, "setting": s}
            if any(r.get("setting") == s and r["impl"] == impl for r in rows):
                console.print(f"{impl} {s}: kept from {args.json}")
                continue
            done = partial["done"] if partial and partial["key"] == key else None
            if done:
                console.print(f"{impl} {s}: continuing after {len(done['outcome'])} grasps")
            r = run_setting(world, scenes, case, act, impl, dt, factor, args.threads,
                            jit[0] if jit else 0.0, chunk=args.chunk, done=done,
                            progress=lambda part: save({"key": key, "grasps": len(case),
                                                        "done": part}))
            rows.append(r | {"setting": s})
            console.log({k: v for k, v in r.items() if k not in ("outcome", "grasped")})
            save()
    console.print(steps_table(rows, len(case)))


def steps_table(rows: list[dict], n_grasps: int) -> Table:
    """The sweep's table: each row's agreement with the first row (the reference) and with its
    own backend's first row (that backend's reference setting)."""
    ref = rows[0]
    own = {}
    for r in rows:
        own.setdefault(r["impl"], r)
    t = Table(title=f"Grasp outcomes vs the step budget, {n_grasps} fixed moderate grasps "
                    f"(reference: {ref['impl']}, timestep {ref['dt']}, factor {ref['factor']})")
    for c in ("impl", "timestep s", "phase factor", "start jitter m", "steps/grasp",
              "agree with ref", "agree with own impl's first", "successes", "infeasible",
              "grasps/s"):
        t.add_column(c, justify="right")
    for r in rows:
        o = np.asarray(r["outcome"])
        t.add_row(r["impl"], f"{r['dt']:.3f}", f"{r['factor']:.2f}", f"{r['jitter']:g}",
                  str(r["steps"]), f"{outcome_agreement(r, ref):.3f}",
                  f"{outcome_agreement(r, own[r['impl']]):.3f}", str(int((o == 0).sum())),
                  str(int((o == 2).sum())), f"{r['grasps_per_s']:.2f}")
    return t


def earlier_rows(path: str, n_grasps: int) -> tuple[list[dict], dict | None]:
    """(rows, partial) of an earlier run's ``--json`` file at ``path`` (none if it does not
    exist); raises, naming the file, if it holds another count of fixed grasps."""
    import os

    if not os.path.exists(path):
        return [], None
    d = json.loads(open(path).read())
    counts = {len(r["outcome"]) for r in d["rows"]}
    partial = d.get("partial")
    if partial:  # files written before the count was saved with the partial: the log's count
        counts.add(partial.get("grasps", n_grasps))
    if counts - {n_grasps}:
        raise SystemExit(f"{path}: its rows hold {sorted(counts)} grasps, this run {n_grasps} "
                         f"(another --per-case?); give another --json")
    return d["rows"], partial


def outcome_agreement(row: dict, ref: dict) -> float:
    """Share of the grasps whose outcome class and lifted object equal ``ref``'s."""
    return float(np.mean([a == b and g == h for a, g, b, h in
                          zip(row["outcome"], row["grasped"], ref["outcome"], ref["grasped"])]))


if __name__ == "__main__":
    main()
