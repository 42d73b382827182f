"""``python -m apeg_mjx.eval``: the paper's experiments (Sec. V) against the baselines.

The methods (``apeg_mjx.methods``, listed below) run on the same simulator, grounding and
grasp generator. Table II's ablations are rows of the same run: none = fixed_view,
OVO = breyer_nbv, OVO + SVO = joint_confidence, OVO + SVO + G-RL = apeg.

Protocol: for each clutter level, the cases in ``--cases DIR/<level>/`` (one object set per
level, so one compile), every method and ``--rounds`` rounds (depth noise re-drawn each round)
run as one batch of envs; an episode ends when a target was grasped or after half the objects
as grasp attempts. Metrics per episode: TSR (target grasped), AGM (grasp attempts), GSR
(successful / executed grasps), ACT (per-cycle compute time of active perception and grasp
generation, measured on one env, plus the simulated motion time), and the initial target
occlusion rate. Outputs go to ``--out`` atomically: ``episodes.csv``, ``table1.md``,
``table2.md``, ``fig5_tsr_vs_occlusion.png``, ``fig4_outcomes.png``, ``timing.json``;
finished (level, round) batches are not rerun after an interrupt; an unfinished level's batch
state is kept after every cycle (``partial_<level>.msgpack``), so the same command continues a
level cut short by ``--time-limit`` or killed, to the same results: every episode's random keys
come from its (round, case) alone, the same for every method. ``--record FILE.rrd`` writes a
rerun recording of chosen episodes (of a continued level: the cycles of that call).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys
import time

import jax

from apeg_mjx import methods
from apeg_mjx.cases import (
    LEVELS,
    QUICK_LEVELS,
    CaseSetConfig,
    load_cases,
    make_cases,
    package_version,
)
from apeg_mjx.config import add_flags, cli_description, from_flags
from apeg_mjx.io_utils import (
    atomic_write_text,
    check_writable_file,
    enable_jax_cache,
    prepare_output,
)
from apeg_mjx.metrics import read_episodes, summarize, write_episodes
from apeg_mjx.protocol import EvalConfig, LevelRunner, load_policy, policy_configs, run_level
from apeg_mjx.reports import console, figures, fmt_mean_std, table1_md, table2_md
from apeg_mjx.sharding import DistConfig, agreed, initialize, is_main_process, make_mesh


def run(cfg: EvalConfig, progress: bool = True, actor_params=None,
        dist: DistConfig = DistConfig()) -> dict:
    """The whole protocol (resumable), episodes split over ``dist.devices``; returns the
    summary. In a multi-host run every process computes its shards and process 0 writes."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    out = pathlib.Path(cfg.out)
    if cfg.record and jax.process_count() > 1:
        raise ValueError("--record: recordings are written by a single-process run; drop "
                         "--record or run on one host")
    # Every input the run needs is checked here, before anything compiles.
    prepare_output(out, run_settings(cfg, actor_params))
    if actor_params is None and cfg.policy_path and "apeg" in cfg.methods:
        from apeg_mjx.dsac.agent import DSAC

        loop_cfg, dsac_cfg = policy_configs(cfg.policy_path)
        load_policy(cfg.policy_path, DSAC(dsac_cfg).actor_template(loop_cfg.grasp_features))
    if cfg.record:
        check_writable_file(pathlib.Path(cfg.record), "--record")
    csv_path = out / "episodes.csv"
    rows = read_episodes(csv_path)
    timing_all = {}
    tpath = out / "timing.json"
    if tpath.exists():
        try:
            timing_all = json.loads(tpath.read_text())
        except ValueError as e:
            raise ValueError(f"{tpath} is not readable JSON ({e}); remove it to recompute "
                             "the timings") from e
    recorder = None
    mesh = make_mesh(dist.devices)
    if cfg.record:
        from apeg_mjx.recording import Recorder

        recorder = Recorder(cfg.record, cfg.record_episodes)
    levels = QUICK_LEVELS if cfg.quick else LEVELS
    deadline = time.perf_counter() + cfg.time_limit if cfg.time_limit > 0 else None
    ran, stopped = False, ""
    with Progress(TextColumn("[bold]eval {task.fields[level]}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), disable=not progress,
                  console=console()) as bar:
        for i, level in enumerate(cfg.levels):
            done = {int(r["round"]) for r in rows if r["level"] == level}
            if len(done) >= cfg.num_rounds:
                # finished before an interrupt: not rerun (a kill after its rows were written
                # may have left its batch state)
                (out / f"partial_{level}.msgpack").unlink(missing_ok=True)
                continue
            if ran and deadline is not None and agreed(time.perf_counter() > deadline):
                stopped = (f"time limit {cfg.time_limit:g} s reached before the {level} level; "
                           "run the same command again to continue")
                break
            if cfg.quick:
                scenes = make_cases(out / "cases" / level, CaseSetConfig(
                    level, count=2, seed=cfg.seed + 7 * i, objects=levels[level], replace=True))
            else:
                scenes = load_cases(cfg.cases_path / level)
            runner = LevelRunner(scenes, cfg, actor_params, mesh=mesh)
            todo = (cfg.num_rounds - len(done)) * len(cfg.methods) * len(scenes)
            task = bar.add_task("eval", total=runner.max_attempts * runner.batches(todo)[1],
                                level=level)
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
                write_episodes(csv_path, rows)
                # the level's state goes only once the rows that replace it are on disk
                (out / f"partial_{level}.msgpack").unlink(missing_ok=True)
                _write_tables(out, cfg, rows, summarize(rows), timing_all, actor_params)
    if recorder is not None:  # nothing was left to run in the first level
        recorder.close()
    if stopped and is_main_process():
        print(stopped)  # after the progress bar, which would cut a long line short
    summary = summarize(rows)
    if is_main_process():
        _write_tables(out, cfg, rows, summary, timing_all, actor_params)
    return summary


def run_settings(cfg: EvalConfig, actor_params=None) -> dict:
    """Every setting that changes an episode of this run: recorded with its results
    (``OUT/settings.json``), and a later call into the same folder must match it. Levels and
    rounds may grow (finished (level, round) batches are kept); threads, time limit and
    recording do not change an episode."""
    import hashlib

    from apeg_mjx.assets.ur5e_robotiq import GripperConfig
    from apeg_mjx.env import EnvConfig
    from apeg_mjx.physics import resolve_impl

    def digest(paths) -> str:
        h = hashlib.sha256()
        for p in paths:
            h.update(p.name.encode() + b"\0" + p.read_bytes())
        return h.hexdigest()[:16]

    if "apeg" not in cfg.methods:
        policy = None
    elif actor_params is not None:
        policy = "parameters passed by the caller"
    else:
        path = pathlib.Path(cfg.policy_path) if cfg.policy_path else None
        policy = ("untrained initial parameters" if path is None
                  else f"sha256:{digest([path])}" if path.is_file() else str(path))
    if cfg.quick:
        cases = f"made on the fly (--quick, seed {cfg.seed})"
    else:
        cases = {lv: digest(sorted((cfg.cases_path / lv).glob("case_*.txt")))
                 for lv in LEVELS if (cfg.cases_path / lv).is_dir()}
    env = dataclasses.asdict(EnvConfig(impl=resolve_impl(cfg.impl), **cfg.sleep_settings))
    env.pop("threads")
    return {"package_version": package_version(),
            "methods": sorted(cfg.methods), "policy": policy, "cases": cases,
            "seed": cfg.seed, "noise": [cfg.noise_a, cfg.noise_b], "quick": cfg.quick,
            "max_geom_pairs": cfg.max_geom_pairs, "env": env,
            "gripper": dataclasses.asdict(GripperConfig())}


def _write_tables(out: pathlib.Path, cfg: EvalConfig, rows, summary, timing_all,
                  actor_params) -> None:
    """Tables I and II and the figures from the episodes so far (atomic writes)."""
    levels_run = [lv for lv in cfg.levels if any(r["level"] == lv for r in rows)]
    timing = {k: v for lv in levels_run for k, v in timing_all.get(lv, {}).items()}
    atomic_write_text(out / "table1.md", table1_md(summary, levels_run, timing,
                                                   _policy_note(cfg, actor_params)))
    atomic_write_text(out / "table2.md", table2_md(summary, levels_run, rows))
    figures(out, rows)


def _policy_note(cfg: EvalConfig, actor_params) -> str:
    if actor_params is not None:
        return "parameters passed by the caller"
    if not cfg.policy:
        return "untrained initial parameters (--policy '')"
    info = pathlib.Path(cfg.policy_path).with_suffix(".json")
    status = json.loads(info.read_text()).get("status", "") if info.exists() else ""
    return f"{cfg.policy}" + (f" ({status})" if status else "")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m apeg_mjx.eval",
                                description=cli_description(__doc__)
                                + "\n" + cli_description(methods.__doc__),
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_flags(p, EvalConfig, "evaluation")
    add_flags(p, DistConfig, "devices and hosts")
    g = p.add_argument_group("making new case files")
    g.add_argument("--make-cases", metavar="DIR", help="write case files and their manifest to "
                   "DIR/<level>/ and exit (the --make-* flags below say how)")
    add_flags(g, CaseSetConfig, prefix="make-")
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    enable_jax_cache()
    try:
        if args.make_cases:
            case_cfg = from_flags(CaseSetConfig, args, prefix="make-")
            folder = pathlib.Path(args.make_cases) / case_cfg.level
            make_cases(folder, case_cfg, log=print)
            print(f"wrote {case_cfg.count} cases and manifest.json to {folder}")
            return 0
        cfg = from_flags(EvalConfig, args)
        dist = from_flags(DistConfig, args)
        initialize(dist)
        summary = run(cfg, dist=dist)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for (lv, m), s in summary.items():
        print(f"{lv:>8} {m:>17}: " + "  ".join(f"{k} {fmt_mean_std(s[k])}" for k in
                                               ("TSR", "AGM", "GSR", "ACT"))
              + f" s  ({s['episodes']} episodes)")
    print(f"wrote {cfg.out}/table1.md, table2.md, episodes.csv, figures")
    return 0


if __name__ == "__main__":
    sys.exit(main())
