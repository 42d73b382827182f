"""Evaluation cases: settled clutter arrangements of one object set per level, as case files.

A level's folder holds ``case_NN.txt`` files (``scene_gen.case_file``) and a ``manifest.json``
saying how they were made: the settings, the seed of every case and its initial target
occlusion, the seeds skipped and why, the package version and commit, and the command that
remakes the same files. Every case of a level shares one object set (that of the first seed
that settles), so one compiled world serves the level. The cases shipped with the package are
in ``DEFAULT_CASES``.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

from apeg_mjx.config import check_choice, check_range, field
from apeg_mjx.io_utils import atomic_write_text

LEVELS = {"moderate": 20, "severe": 30}
QUICK_LEVELS = {"moderate": 6, "severe": 8}
CASES_VERSION = 2
DEFAULT_CASES = pathlib.Path(__file__).resolve().parent / "data" / "cases"
# Fig. 5's strata of the target's initial occlusion from the start view (the last includes 1).
OCCLUSION_STRATA = ((0.0, 0.3), (0.3, 0.7), (0.7, 1.0))
# Scene seeds at and above this are training arrangements (``trainer.scene_seeds``); a case set
# tries only seeds below it, so no policy is evaluated on the arrangements it trained on.
TRAIN_SCENE_SEEDS = 1_000_000


@dataclasses.dataclass(frozen=True)
class CaseSetConfig:
    """How a set of case files is drawn (the flags ``--make-*`` of ``eval``)."""

    level: str = field("moderate", "clutter level of the new cases", choices=tuple(LEVELS))
    count: int = field(10, "cases to write, 1-1000")
    seed: int = field(0, "first seed tried; the next ones follow in order")
    objects: int = field(0, "objects per case, 1-40; 0 = the level's (moderate 20, severe 30)")
    stratified: bool = field(False, "a third of the cases in each stratum of the target's "
                             "initial occlusion (below 0.3, 0.3-0.7, above 0.7)")
    max_seeds: int = field(0, "seeds tried at most before giving up; 0 = 40 per case")
    replace: bool = field(False, "replace the case files already in the folder")
    workers: int = field(0, "processes settling arrangements (the same cases for any count); "
                         "0 = one per CPU core, at most 16")

    def __post_init__(self):
        check_choice("CaseSetConfig.level", self.level, tuple(LEVELS))
        check_range("CaseSetConfig.count", self.count, 1, 1000)
        if self.objects:
            check_range("CaseSetConfig.objects", self.objects, 1, 40)
        check_range("CaseSetConfig.max_seeds", self.max_seeds, 0, 10 ** 6)
        check_range("CaseSetConfig.workers", self.workers, 0, 256)
        hi = TRAIN_SCENE_SEEDS - self.seed_budget
        if not 0 <= self.seed <= hi:
            raise ValueError(f"CaseSetConfig.seed={self.seed} is outside the allowed range [0, "
                             f"{hi}]: the seeds a case set tries (up to {self.seed_budget} from "
                             f"it) stay below {TRAIN_SCENE_SEEDS}, where training arrangements "
                             "begin")
        if self.max_seeds and self.max_seeds < self.count:
            raise ValueError(f"CaseSetConfig.max_seeds={self.max_seeds} is below count="
                             f"{self.count}: every case needs its own seed")

    @property
    def num_objects(self) -> int:
        return self.objects or LEVELS[self.level]

    @property
    def seed_budget(self) -> int:
        return self.max_seeds or 40 * self.count

    def quotas(self) -> list[int]:
        """Cases per occlusion stratum (one stratum spanning [0, 1] unless ``stratified``)."""
        return stratified_quotas(self.count) if self.stratified else [self.count]

    def command(self, root) -> str:
        """The command line that makes this set in ``root/<level>/``."""
        flags = [f"--make-cases {root}", f"--make-level {self.level}",
                 f"--make-count {self.count}", f"--make-seed {self.seed}"]
        if self.objects:
            flags.append(f"--make-objects {self.objects}")
        if self.stratified:
            flags.append("--make-stratified")
        if self.max_seeds:
            flags.append(f"--make-max-seeds {self.max_seeds}")
        return "python -m apeg_mjx.eval " + " ".join(flags)


def stratified_quotas(count: int) -> list[int]:
    """``count`` split over ``OCCLUSION_STRATA`` as evenly as it goes, the lower strata first."""
    n = len(OCCLUSION_STRATA)
    return [count // n + (k < count % n) for k in range(n)]


def stratum(occlusion: float, stratified: bool) -> int:
    """The index of ``occlusion``'s stratum (``OCCLUSION_STRATA``; 0 when not stratified)."""
    if not stratified:
        return 0
    for k, (lo, hi) in enumerate(OCCLUSION_STRATA):
        if lo <= occlusion < hi or (k == len(OCCLUSION_STRATA) - 1 and occlusion <= hi):
            return k
    raise ValueError(f"occlusion {occlusion} is outside [0, 1]")


def start_eye() -> tuple[float, float, float]:
    """World position (m) of the start view's camera (the package's views and camera): the eye
    from which a case's initial target occlusion is measured, as the loop first sees the pile."""
    from apeg_mjx.views import view_table

    table = view_table()
    return tuple(float(x) for x in table.positions[table.start])


def _settle(args):
    """One seed's arrangement and its target occlusion from ``eye``, or why it failed (a
    process pool pickles this by name)."""
    from apeg_mjx.scene_gen.occlusion import target_occlusion
    from apeg_mjx.scene_gen.scene import SceneConfig, SceneGenerationError, generate_scene

    objects, seed, level, names, eye = args
    try:
        scene = generate_scene(SceneConfig(objects=objects, seed=seed, clutter=level),
                               object_names=names)
    except SceneGenerationError as e:
        return seed, None, None, str(e).split("; settings:")[0]
    return seed, scene, target_occlusion(scene, eye=eye), None


def package_version() -> str | None:
    """The installed apeg-mjx's version; None when it runs from a checkout on PYTHONPATH."""
    import importlib.metadata

    try:
        return importlib.metadata.version("apeg-mjx")
    except importlib.metadata.PackageNotFoundError:
        return None


def _provenance() -> dict:
    """The package version and, in a git checkout, its commit (None elsewhere)."""
    import subprocess

    version = package_version()
    here = pathlib.Path(__file__).parent

    def git(*args) -> str:
        return subprocess.run(["git", *args], cwd=here, capture_output=True, text=True,
                              timeout=10).stdout.strip()

    try:
        commit = git("rev-parse", "HEAD") or None
        if commit and git("status", "--porcelain", "--untracked-files=no", "--", "."):
            commit += "+uncommitted changes"
    except (OSError, subprocess.SubprocessError):
        commit = None
    return {"package_version": version, "commit": commit}


def draw_arrangements(objects: int, clutter: str, first_seed: int, budget: int,
                      quotas: list[int], stratified: bool, names=None, workers: int = 1,
                      log=None):
    """Settled arrangements from seeds ``first_seed``, ``first_seed + 1``, ... (at most
    ``budget``) until stratum k of the target's initial occlusion from the start view holds
    ``quotas[k]`` (one stratum, [0, 1], unless ``stratified``): a seed that cannot be settled,
    or whose occlusion falls in a full stratum, is skipped. All of ``names``' objects, or of
    the first settling seed's set. The same arrangements for any ``workers`` (processes).

    Returns (accepted [(seed, scene, occlusion)] in seed order, skipped [{seed, reason}], the
    object names, the first seed not examined: where a next draw starts); ``ValueError``
    naming the seeds and the counts per stratum where the budget does not fill the quotas
    (the caller adds its remedy)."""
    import os

    count, taken = sum(quotas), [0] * len(quotas)
    accepted, skipped, next_seed = [], [], first_seed
    seeds = iter(range(first_seed, first_seed + budget))
    eye = start_eye()
    workers = workers or min(os.cpu_count() or 1, 16)
    pool = None
    try:
        while sum(taken) < count:
            if names is None:  # the object set comes from the first seed that settles
                batch = [next(seeds, None)]
            else:
                batch = [s for s in (next(seeds, None) for _ in range(2 * workers))]
            batch = [s for s in batch if s is not None]
            if not batch:
                break
            jobs = [(objects, s, clutter, names, eye) for s in batch]
            if names is not None and workers > 1 and len(jobs) > 1:
                if pool is None:
                    import concurrent.futures
                    import multiprocessing

                    # spawn: the caller may hold JAX's threads, which a fork must not inherit
                    pool = concurrent.futures.ProcessPoolExecutor(
                        workers, mp_context=multiprocessing.get_context("spawn"))
                results = list(pool.map(_settle, jobs))
            else:
                results = [_settle(j) for j in jobs]
            for seed, scene, occ, error in results:  # in seed order: the same set for any pool
                if sum(taken) == count:
                    break
                next_seed = seed + 1
                if scene is None:
                    skipped.append({"seed": seed, "reason": error})
                    continue
                names = names or scene.object_names
                k = stratum(occ, stratified)
                if taken[k] == quotas[k]:
                    lo, hi = OCCLUSION_STRATA[k]
                    skipped.append({"seed": seed, "reason": f"occlusion {occ:.3f}: stratum "
                                    f"[{lo}, {hi}] already holds its {quotas[k]}"})
                    continue
                taken[k] += 1
                accepted.append((seed, scene, occ))
                if log is not None:
                    log(f"arrangement {len(accepted)}/{count}: seed {seed}, occlusion {occ:.2f}")
    finally:
        if pool is not None:
            pool.shutdown()
    if sum(taken) < count:
        have = ", ".join(f"{t} of {q}" for t, q in zip(taken, quotas))
        raise ValueError(
            f"seeds {first_seed}..{first_seed + budget - 1} gave {have} arrangement(s)"
            + (" per occlusion stratum (<0.3, 0.3-0.7, >0.7)" if stratified else "")
            + f"; {len(skipped)} seeds were skipped")
    return accepted, skipped, names, next_seed


def make_cases(folder, cfg: CaseSetConfig, log=None) -> list:
    """``cfg.count`` settled cases in ``folder`` (``case_NN.txt`` and ``manifest.json``,
    atomic writes), from seeds ``cfg.seed``, ``cfg.seed + 1``, ... (``draw_arrangements``):
    a seed whose arrangement cannot be settled, or (``stratified``) whose occlusion falls in a
    full stratum, is skipped and the manifest says why. Raises ``ValueError`` naming the
    setting, and writes nothing, when the folder already holds cases (without ``replace``) or
    ``max_seeds`` seeds do not give the count. Returns the scenes in file order."""
    from apeg_mjx.scene_gen.case_file import write_case

    folder = pathlib.Path(folder)
    old = sorted(folder.glob("case_*.txt"))
    if old and not cfg.replace:
        raise ValueError(f"{folder} already holds {len(old)} case files; pass --make-replace to "
                         "replace them, or choose another folder")
    try:
        accepted, skipped, names, _ = draw_arrangements(
            cfg.num_objects, cfg.level, cfg.seed, cfg.seed_budget, cfg.quotas(), cfg.stratified,
            workers=cfg.workers, log=log)
    except ValueError as e:
        raise ValueError(f"--make-count {cfg.count} (--make-max-seeds {cfg.seed_budget}): "
                         f"{e}. Allow more seeds, ask for fewer cases or objects, or drop "
                         "--make-stratified; nothing was written") from e
    eye = start_eye()
    accepted.sort(key=lambda a: a[0])
    cases = []
    for k, (seed, scene, occ) in enumerate(accepted):
        name = f"case_{k:02d}.txt"
        write_case(scene, folder / name)
        cases.append({"file": name, "seed": seed, "initial_occlusion": round(float(occ), 6)})
    for f in old:  # stale files of a replaced set
        if f.name not in {c["file"] for c in cases}:
            f.unlink()
    manifest = {"version": CASES_VERSION, "level": cfg.level, "objects": cfg.num_objects,
                "count": cfg.count, "seed": cfg.seed, "stratified": cfg.stratified,
                "strata": [list(s) for s in OCCLUSION_STRATA] if cfg.stratified else None,
                "object_names": list(names), "cases": cases, "skipped": skipped,
                "drawn": "seeds in order; each settled by scene_gen.generate_scene on the first "
                         "seed's object set; occlusion by scene_gen.occlusion.target_occlusion "
                         "from the start view's camera (occlusion_eye, world m)",
                "occlusion_eye": [round(x, 6) for x in eye],
                **_provenance(), "command": cfg.command(folder.parent)}
    atomic_write_text(folder / "manifest.json", json.dumps(manifest, indent=2) + "\n")
    return [a[1] for a in accepted]


def load_cases(folder):
    """The scenes of ``folder``'s case files, in file order; they must share one object set."""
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
