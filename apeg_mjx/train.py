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
end) and beside it ``agent.msgpack`` (its agent alone, without the replay and envs that make
the checkpoint's size: small enough to carry to another machine), ``scenes/`` (the settled
scene bank as case files, read back by ``--resume`` and by a run whose folder already holds
them) and ``policy.msgpack`` (actor parameters, for ``eval``); with ``--eval-rounds``,
``summary.json`` (the held-out comparison, and the policy's paired difference to the
confidence pick with its 95 % interval) and ``heldout_episodes.csv``. ``--resume`` continues
from the checkpoint to the same result as an uninterrupted run with the same flags.
``--init-agent RUN/checkpoint.msgpack`` (or ``RUN/agent.msgpack``) starts from another run's
agent instead of a random one (fine-tuning on another clutter level or object count, or a
chain over machines), on a fresh replay.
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
from flax import serialization, struct

from apeg_mjx.checkpoint import check_readable, check_tree, load_tree, save_tree
from apeg_mjx.config import add_flags, cli_description, from_flags
from apeg_mjx.dsac.agent import AgentState, DSACConfig
from apeg_mjx.env import EnvConfig, compact_state, expand_state
from apeg_mjx.io_utils import (
    atomic_write_bytes,
    atomic_write_text,
    check_writable_file,
    enable_jax_cache,
)
from apeg_mjx.loop import LoopConfig
from apeg_mjx.metrics import paired_difference, write_episodes
from apeg_mjx.reports import console, fmt_difference, fmt_mean_std, learning_curve
from apeg_mjx.sharding import DistConfig, agreed, initialize, is_main_process, make_mesh, to_host
from apeg_mjx.trainer import (
    TRAIN,
    Carry,
    TrainConfig,
    Trainer,
    make_scenes,
    object_set_names,
    scene_seeds,
)

CHECKPOINT, POLICY, METRICS, CURVE = ("checkpoint.msgpack", "policy.msgpack", "metrics.jsonl",
                                      "learning_curve.png")
AGENT = "agent.msgpack"  # the checkpoint's agent alone, for --init-agent on another machine
SCENES = "scenes"  # OUT/scenes/case_NNNN.txt: the settled bank, read back (bank_scenes)
BANK = "bank.json"  # OUT/scenes/bank.json: how the bank was drawn (absent: unstratified)
HELDOUT_EPISODES = "heldout_episodes.csv"
HELDOUT_FIELDS = ("level", "round", "case", "scene", "method", "target_success", "attempts",
                  "grasps", "grasp_successes", "infeasible", "no_grasp")


@struct.dataclass
class AgentFile:
    """What OUT/agent.msgpack holds: the carry's agent under the same tree path (``.agent``)
    as in the checkpoint, so ``--init-agent`` reads either file."""

    agent: AgentState


# --- files -----------------------------------------------------------------------------------

def _config_record(cfg: TrainConfig, dsac: DSACConfig, loop_cfg: LoopConfig,
                   env_cfg: EnvConfig) -> dict:
    skip = {"out", "resume", "iterations", "checkpoint_every", "eval_rounds", "time_limit",
            "plot", "compile_workers", "scene_workers",  # may change on resume
            "init_agent"}  # only where the run started: config.json's "start"
    rec = {k: v for k, v in dataclasses.asdict(cfg).items() if k not in skip}
    rec["scene_seeds_from"] = scene_seeds(cfg).start  # a resume must rebuild the same bank
    return {"train": rec, "dsac": dataclasses.asdict(dsac), "loop": dataclasses.asdict(loop_cfg),
            "env": dataclasses.asdict(env_cfg)}


# Settings of how the work is split, not of what it computes (beyond float rounding): free to
# change on --resume, and absent from the config.json of runs older than them.
FREE_ON_RESUME = {("loop", "propose_chunk")}


def _check_resume_config(out: pathlib.Path, record: dict) -> None:
    path = out / "config.json"
    if not path.exists():
        raise FileNotFoundError(f"--resume: {path} is missing; is {out} a training folder?")
    try:
        saved = json.loads(path.read_text())
    except ValueError as e:
        raise ValueError(f"--resume: {path} is not readable JSON ({e})") from e
    for group, fields in record.items():
        for k, v in fields.items():
            if (group, k) in FREE_ON_RESUME:
                continue
            if k not in saved.get(group, {}):
                raise ValueError(f"--resume: {path} has no setting {group}.{k}: the run was "
                                 "made by an older version of apeg-mjx, whose checkpoint this "
                                 "version cannot continue; start a new --out (or resume it "
                                 "with the version that made it)")
            old = saved.get(group, {}).get(k)
            if json.loads(json.dumps(v)) != old:
                raise ValueError(f"--resume: {group}.{k} is {v!r} but the run in {out} used "
                                 f"{old!r}; resume with the same settings or a new --out")


def save_checkpoint(out: pathlib.Path, carry: Carry) -> None:
    """Gathered from every device (and host); written by process 0 only. The env states keep
    only their physics inputs (``env.compact_state``): the contact and constraint arrays of a
    whole mjx.Data are nearly all of its size and the next step recomputes them."""
    save_tree(out / CHECKPOINT, carry.replace(env=compact_state(carry.env)))
    save_tree(out / AGENT, AgentFile(agent=carry.agent))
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


def start_agent(path, carry: Carry, shardings: Carry) -> Carry:
    """``carry`` with the agent of another run's checkpoint at ``path`` (``--init-agent``):
    its shapes must be this configuration's; the replay, envs and iteration stay ``carry``'s."""
    agent = load_tree(path, carry.agent, shardings.agent, "--init-agent", prefix=".agent")[0]
    return carry.replace(agent=agent)


def write_metrics(out: pathlib.Path, rows: list[dict]) -> None:
    atomic_write_text(out / METRICS, "".join(json.dumps(r) + "\n" for r in rows))


def read_metrics(out: pathlib.Path) -> list[dict]:
    path = out / METRICS
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


# --- run -------------------------------------------------------------------------------------

_TRAINERS: dict = {}


def bank_scenes(cfg: TrainConfig, log=print) -> list:
    """The run's scene bank (``make_scenes``), read back from OUT/scenes/ where that holds it
    whole (the seeds, object count, clutter and stratification of this configuration,
    ``BANK`` saying how it was drawn: an earlier call of the
    run wrote it, or it was made on another machine and copied there; settling 30-object
    scenes takes minutes), else settled and written there (the same seeds give the same
    scenes)."""
    from apeg_mjx.cases import load_cases
    from apeg_mjx.scene_gen.case_file import write_case

    folder, want = pathlib.Path(cfg.out) / SCENES, cfg.scenes + cfg.eval_scenes
    seeds, names = scene_seeds(cfg), object_set_names(cfg)  # a bad --object-set fails here
    if folder.is_dir():
        try:
            scenes = load_cases(folder)
            made = [json.loads(sc.settings) for sc in scenes]
            bank = folder / BANK
            drawn = json.loads(bank.read_text()) if bank.exists() else {"stratified": False}
            if len(scenes) == want and all(
                    m.get("seed") in seeds and m.get("objects") == cfg.objects
                    and m.get("clutter") == cfg.clutter for m in made) and (
                    names is None or scenes[0].object_names == names) and (
                    drawn.get("stratified") == cfg.stratified):
                return scenes
            log(f"{folder}: {len(scenes)} scenes, not this run's bank ({want} of seeds from "
                f"{seeds.start}, {cfg.objects} objects, clutter {cfg.clutter}, stratified "
                f"{cfg.stratified}); settling them again")
        except (OSError, ValueError) as e:
            log(f"{folder}: {e}; settling the scenes again")
    scenes = make_scenes(cfg, want, log=log if cfg.stratified else None)
    if is_main_process():
        folder.mkdir(parents=True, exist_ok=True)
        for stale in folder.glob("case_*.txt"):  # another bank's: the folder holds one
            stale.unlink()
        for k, sc in enumerate(scenes):
            write_case(sc, folder / f"case_{k:04d}.txt")
        atomic_write_text(folder / BANK, json.dumps({"stratified": cfg.stratified}) + "\n")
    return scenes


def _trainer(cfg, dsac, loop_cfg, env_cfg, record, devices: int) -> Trainer:
    """One Trainer (and its compiled functions) per configuration and process: a resumed or
    repeated run in the same process reuses the compilation. ``record`` holds every setting
    that shapes the computation, ``devices`` the mesh size."""
    mesh = make_mesh(devices)
    key = json.dumps(record, sort_keys=True) + f"/devices={mesh.devices.size}"  # 0 = all
    if key not in _TRAINERS:
        _TRAINERS.clear()  # one at a time: each holds its device arrays and executables
        _TRAINERS[key] = Trainer(cfg, dsac, loop_cfg, env_cfg, mesh,
                                 scenes=bank_scenes(cfg))
    return _TRAINERS[key]

def run(cfg: TrainConfig, dsac: DSACConfig = DSACConfig(), loop_cfg: LoopConfig = LoopConfig(),
        env_cfg: EnvConfig = EnvConfig(), progress: bool = True,
        dist: DistConfig = DistConfig()) -> tuple[Carry, list[dict], dict]:
    """Train (or resume) to ``cfg.iterations`` with the env axis over ``dist.devices``; returns
    the final state and the metric rows."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    out = pathlib.Path(cfg.out)
    if env_cfg.impl == "warp" and env_cfg.warp_envs < cfg.num_envs:  # Warp's contact arena
        env_cfg = dataclasses.replace(env_cfg, warp_envs=cfg.num_envs)
    record = _config_record(cfg, dsac, loop_cfg, env_cfg)
    # Every input the run needs is checked here, before anything compiles.
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a folder")
    check_writable_file(out / CHECKPOINT, "--out")
    for tmp in out.glob(".*.tmp"):  # an atomic write killed before its rename
        tmp.unlink(missing_ok=True)
    if cfg.resume:
        _check_resume_config(out, record)
        check_readable(out / CHECKPOINT, "--resume")
    elif (out / CHECKPOINT).exists():
        raise FileExistsError(f"{out / CHECKPOINT} exists: pass --resume to continue that run, "
                              "or choose another --out")
    init_agent = cfg.init_agent and not cfg.resume  # a resumed run has its own agent
    if init_agent:
        check_readable(cfg.init_agent, "--init-agent")
    t0 = time.perf_counter()
    trainer = _trainer(cfg, dsac, loop_cfg, env_cfg, record, dist.devices)
    if cfg.resume or init_agent:  # the files' arrays against the carry's shapes (traced)
        init = trainer.init  # a compiled program where this process compiled it already
        shapes = (init.out_info if isinstance(init, jax.stages.Compiled)
                  else jax.eval_shape(init, jax.random.PRNGKey(cfg.seed)))
        if cfg.resume:
            check_tree(out / CHECKPOINT, shapes.replace(env=compact_state(shapes.env)),
                       "--resume")
        else:
            check_tree(cfg.init_agent, shapes.agent, "--init-agent", prefix=".agent")
    trainer.compile(cfg.compile_workers, heldout=cfg.eval_rounds > 0,
                    log=print if progress else lambda *a: None)
    carry = trainer.init(jax.random.PRNGKey(cfg.seed))
    rows: list[dict] = []
    if cfg.resume:
        carry = load_checkpoint(out, carry, trainer.carry_sharding)
    else:
        if init_agent:
            carry = start_agent(cfg.init_agent, carry, trainer.carry_sharding)
        if is_main_process():
            origin = {"init_agent": str(pathlib.Path(cfg.init_agent).resolve())
                     if init_agent else ""}
            atomic_write_text(out / "config.json",
                              json.dumps({**record, "start": origin}, indent=2) + "\n")
    start = int(to_host(carry.iteration))
    if cfg.resume:
        rows = [r for r in read_metrics(out) if r["iteration"] <= start]
    setup_s = time.perf_counter() - t0
    with Progress(TextColumn("[bold]train"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), TextColumn("{task.fields[status]}"),
                  disable=not progress,
                  console=console()) as bar:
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
                # Metrics first: a kill before the checkpoint leaves rows past it, which a
                # resume drops; the other order would leave a gap.
                if is_main_process():
                    write_metrics(out, rows)
                save_checkpoint(out, carry)
                if is_main_process() and cfg.plot:
                    learning_curve(out / CURVE, rows)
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
        summary["heldout"], heldout_rows = trainer.compare_heldout(carry, cfg.eval_rounds)
        summary["heldout_seconds"] = time.perf_counter() - t
        summary["heldout_difference"] = {
            f"{m} - confidence": paired_difference(heldout_rows, m, "confidence", "heldout",
                                                 cluster="scene")
            for m in ("policy", "policy_sample")}
        if is_main_process():
            write_episodes(out / HELDOUT_EPISODES, heldout_rows, HELDOUT_FIELDS)
    if is_main_process():
        atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return carry, rows, summary


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m apeg_mjx.train",
                                description=cli_description(__doc__),
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    for cls, title in ((TrainConfig, "training run"), (DSACConfig, "discrete SAC"),
                       (LoopConfig, "closed loop (perception, views, grasps)"),
                       (EnvConfig, "grasp execution and physics"),
                       (DistConfig, "devices and hosts")):
        add_flags(p, cls, title)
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
        learning_curve(pathlib.Path(cfgs[0].out) / CURVE, rows)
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
    print(f"{len(rows)} iterations to {last['iteration']}: grasp success "
          f"{total_s / max(total_g, 1):.3f} "
          f"over {int(total_g)} grasps, {sum(r['episodes'] for r in rows):.0f} episodes, "
          f"{sum(r['target_successes'] for r in rows):.0f} targets; "
          f"last {last['env_steps_per_s']:.1f} env-steps/s; wrote {cfgs[0].out}")
    for name, r in summary.get("heldout", {}).items():
        print(f"held-out {name:>13}: TSR {fmt_mean_std(r['TSR'])}  GSR {fmt_mean_std(r['GSR'])}  "
              f"AGM {fmt_mean_std(r['AGM'])} ({r['episodes']} episodes, {r['grasps']} grasps; "
              f"critic AUC {r['critic_auc']:.2f})")
    for name, d in summary.get("heldout_difference", {}).items():
        print(f"held-out {name}: TSR {fmt_difference(d['TSR'])}  GSR {fmt_difference(d['GSR'])} "
              f"(95 % interval, {d['pairs']} paired episodes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
