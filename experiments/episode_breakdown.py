"""Per-method breakdown of an eval's ``episodes.csv``: where the attempts went.

    python experiments/episode_breakdown.py RUN/episodes.csv [OLD/episodes.csv] [--level severe]

Prints, per level and method, per-episode means of TSR, attempts, infeasible picks, "no grasp"
cycles and successful grasps, and TSR by initial target occlusion (bins of 0.25); with a second
file, each figure as ``old -> new`` (methods and levels present in both).
"""

from __future__ import annotations

import argparse
import csv
import pathlib
import sys

import numpy as np

COLUMNS = ("target_success", "attempts", "infeasible", "no_grasp", "grasp_successes")
HEADER = ("TSR", "attempts", "infeasible", "no grasp", "grasp successes")
OCCLUSION_BINS = (0.0, 0.25, 0.5, 0.75, 1.0001)


def read(path: pathlib.Path) -> list[dict]:
    if not path.is_file():
        raise SystemExit(f"episode_breakdown: {path} is not a file (an eval's episodes.csv)")
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    missing = [c for c in (*COLUMNS, "level", "method", "initial_occlusion")
               if rows and c not in rows[0]]
    if not rows or missing:
        raise SystemExit(f"episode_breakdown: {path} has no episodes or lacks columns {missing}")
    return rows


def means(rows, level: str) -> dict:
    """``{method: {column: mean over episodes, 'episodes': n, 'bins': [(TSR, n) per bin]}}``"""
    out = {}
    for m in sorted({r["method"] for r in rows if r["level"] == level}):
        sel = [r for r in rows if r["level"] == level and r["method"] == m]
        col = {c: float(np.mean([float(r[c]) for r in sel])) for c in COLUMNS}
        occ = np.array([float(r["initial_occlusion"]) for r in sel])
        ok = np.array([float(r["target_success"]) for r in sel])
        idx = np.digitize(occ, OCCLUSION_BINS[1:-1])
        col["bins"] = [(float(ok[idx == b].mean()) if (idx == b).any() else float("nan"),
                        int((idx == b).sum())) for b in range(len(OCCLUSION_BINS) - 1)]
        col["episodes"] = len(sel)
        out[m] = col
    return out


def table(new: dict, old: dict | None = None) -> str:
    def cell(m, c, fmt):
        v = fmt.format(new[m][c])
        return v if old is None or m not in old else fmt.format(old[m][c]) + " -> " + v

    bins = [f"TSR occl. {a:.2f}-{min(b, 1):.2f} (n)" for a, b in
            zip(OCCLUSION_BINS[:-1], OCCLUSION_BINS[1:])]
    lines = ["| method | episodes | " + " | ".join(HEADER + tuple(bins)) + " |",
             "|---" * (2 + len(HEADER) + len(bins)) + "|"]
    for m in new:
        cells = [cell(m, c, "{:.2f}") for c in COLUMNS]
        cells += ["-" if n == 0 else f"{t:.2f} ({n})" for t, n in new[m]["bins"]]
        lines.append(f"| {m} | {new[m]['episodes']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("episodes", type=pathlib.Path, help="an eval's episodes.csv")
    p.add_argument("old", type=pathlib.Path, nargs="?", help="an earlier run's, to compare")
    p.add_argument("--level", action="append", help="levels to show (default: all in the file)")
    a = p.parse_args(argv)
    rows = read(a.episodes)
    old_rows = read(a.old) if a.old else None
    levels = a.level or sorted({r["level"] for r in rows})
    for level in levels:
        new = means(rows, level)
        if not new:
            raise SystemExit(f"episode_breakdown: no {level!r} episodes in {a.episodes}")
        old = means(old_rows, level) if old_rows else None
        print(f"## {level}" + (f" ({a.old} -> {a.episodes})" if old else "") + "\n")
        print(table(new, old or None) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
