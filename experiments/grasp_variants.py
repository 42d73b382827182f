"""Grasp outcomes of gripper and execution variants on the same fixed clutter grasps, classified.

The fixed grasps of ``grasp_steps.py`` (each committed case of a level at its start view, its
``--per-case`` most confident candidates, each executed alone from the same start state) run
under every variant on the ``c`` backend; ``apeg_mjx.diagnosis`` classifies each executed grasp.
A variant is ``NAME:KEY=VALUE,...`` with keys ``gripper.<GripperConfig field>`` or
``env.<EnvConfig field>``; ``NAME`` alone is the package's settings.

    python experiments/grasp_variants.py --level moderate --variants base \\
        force20:gripper.force_limit=20 friction2:gripper.pad_friction=2

Prints a table: per variant, successes, infeasible grasps and every failure class, and how many
outcomes equal the first variant's (same class and object).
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
from rich.table import Table

from apeg_mjx import reports
from apeg_mjx.assets.ur5e_robotiq import GripperConfig
from apeg_mjx.cases import DEFAULT_CASES, LEVELS, load_cases
from apeg_mjx.diagnosis import FAILURE_CLASSES, SUCCESS_CLASSES, GraspDiagnosis, GraspTrace
from apeg_mjx.env import FAILURE, INFEASIBLE, SUCCESS, EnvConfig
from apeg_mjx.io_utils import atomic_write_text
from apeg_mjx.loop import ClosedLoop
from apeg_mjx.world import build_world

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from grasp_steps import fixed_grasps  # noqa: E402

console = reports.console()


def parse_variant(spec: str) -> tuple[str, dict, dict]:
    """``NAME:gripper.f=v,env.g=w`` -> (name, GripperConfig kwargs, EnvConfig kwargs)."""
    name, _, rest = spec.partition(":")
    kinds = {"gripper": ({}, GripperConfig), "env": ({}, EnvConfig)}
    for item in filter(None, rest.split(",")):
        key, eq, value = item.partition("=")
        kind, _, fname = key.partition(".")
        if not eq or kind not in kinds:
            raise SystemExit(f"variant {spec!r}: {item!r} is not gripper.FIELD=VALUE or "
                             "env.FIELD=VALUE")
        fields = {f.name: f for f in dataclasses.fields(kinds[kind][1])}
        if fname not in fields:
            raise SystemExit(f"variant {spec!r}: {kind} has no field {fname!r} "
                             f"(fields: {', '.join(fields)})")
        kinds[kind][0][fname] = type(fields[fname].default)(value)
    return name, kinds["gripper"][0], kinds["env"][0]


def run_variant(scenes, case, act, aimed, gripper: dict, env_kw: dict, threads: int) -> dict:
    world = build_world(scenes[0], gripper=GripperConfig(**gripper))
    loop = ClosedLoop.build(world, scenes, EnvConfig(impl="c", threads=threads, **env_kw))
    env = loop.env
    diag = GraspDiagnosis(world, env.grasp_phase_steps(), env.cfg.lift_success)

    @jax.jit
    def grasp(keys, act):
        st = jax.vmap(env.reset_to)(keys, jnp.asarray(case))
        out = jax.vmap(env.step)(st, act)
        return st.data.qpos, out.info["outcome"], out.info["grasped"]

    G = len(case)
    keys = jax.random.split(jax.random.PRNGKey(1), G)
    compiled = grasp.lower(keys, act).compile()
    env.physics.qpos_trace = []
    t0 = time.perf_counter()
    start, outcome, grasped = jax.device_get(compiled(keys, act))
    secs = time.perf_counter() - t0
    _, ids, trace = env.physics.qpos_trace[0]  # the grasp's (the release follows)
    row = {int(e): j for j, e in enumerate(ids)}
    classes = []
    for g in range(G):
        oc = int(outcome[g])
        if oc in (SUCCESS, FAILURE):
            t = GraspTrace(start[g], trace[row[g]], np.asarray(act.pos[g]),
                           np.asarray(act.rot[g]), int(aimed[g]), int(grasped[g]), oc == SUCCESS)
            classes.append(diag.classify(t)[0])
        else:
            classes.append("infeasible" if oc == INFEASIBLE else "other")
    return {"outcome": outcome.tolist(), "grasped": grasped.tolist(), "classes": classes,
            "seconds": secs}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--level", default="moderate", choices=tuple(LEVELS))
    p.add_argument("--variants", nargs="+", default=["base"], metavar="NAME[:KEY=VALUE,...]")
    p.add_argument("--per-case", type=int, default=40, help="grasps per case (at most)")
    p.add_argument("--threads", type=int, default=0, help="c backend threads (0 = all)")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    variants = [parse_variant(v) for v in args.variants]
    scenes = load_cases(DEFAULT_CASES / args.level)
    _, case, act, aimed = fixed_grasps(scenes, args.per_case)
    console.print(f"{len(case)} fixed grasps on {len(scenes)} {args.level} cases")
    rows = []
    for name, gripper, env_kw in variants:
        r = {"name": name, "gripper": gripper, "env": env_kw,
             **run_variant(scenes, case, act, aimed, gripper, env_kw, args.threads)}
        rows.append(r)
        console.log({"name": name, "successes": r["outcome"].count(SUCCESS),
                     "seconds": round(r["seconds"], 1)})
        if args.json:
            atomic_write_text(args.json, json.dumps({"level": args.level, "grasps": len(case),
                                                     "rows": rows}, indent=1))
    cols = ("success", *SUCCESS_CLASSES, "failure", *FAILURE_CLASSES, "infeasible")
    t = Table(title=f"{len(case)} fixed {args.level} grasps by class, per variant")
    t.add_column("class")
    for r in rows:
        t.add_column(r["name"], justify="right")
    for c in cols:
        if c == "success":
            vals = [r["outcome"].count(SUCCESS) for r in rows]
        elif c == "failure":
            vals = [r["outcome"].count(FAILURE) for r in rows]
        else:
            vals = [r["classes"].count(c) for r in rows]
        t.add_row(c, *map(str, vals))
    ref = list(zip(rows[0]["outcome"], rows[0]["grasped"]))
    same = [np.mean([a == b for a, b in zip(zip(r["outcome"], r["grasped"]), ref)]) for r in rows]
    t.add_row("same as first", *(f"{x:.3f}" for x in same))
    console.print(t)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
