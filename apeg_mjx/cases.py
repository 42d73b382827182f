"""Evaluation cases: settled clutter arrangements of one object set per level, as case files.

A level's folder holds ``case_NN.txt`` files (``scene_gen.case_file``) and a ``manifest.json``
saying how they were made; every case of a level shares one object set, so one compiled world
serves the level.
"""

from __future__ import annotations

import json
import pathlib

from apeg_mjx.io_utils import atomic_write_text

LEVELS = {"moderate": 20, "severe": 30}
QUICK_LEVELS = {"moderate": 6, "severe": 8}
CASES_VERSION = 1
DEFAULT_CASES = pathlib.Path("experiments") / "cases"  # in the checkout, versioned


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
