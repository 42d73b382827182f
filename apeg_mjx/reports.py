"""Tables I and II (Markdown) and Figures 4 and 5 (PNG) from episode rows (``metrics``)."""

from __future__ import annotations

import io
import os
import pathlib
import sys

import numpy as np

from apeg_mjx.io_utils import atomic_write_bytes
from apeg_mjx.methods import METHODS
from apeg_mjx.metrics import paired_difference

TABLE1 = ("apeg", "breyer_nbv", "random_nbv", "fixed_view", "scan6")
TABLE2 = (("none", "fixed_view"), ("OVO", "breyer_nbv"), ("OVO + SVO", "joint_confidence"),
          ("OVO + SVO + G-RL", "apeg"))


def console(width: int = 160):
    """The rich Console commands print through: the terminal's width on a terminal; else
    ``$COLUMNS`` or ``width`` columns, so a log file's long lines are not wrapped at 80."""
    from rich.console import Console

    if sys.stdout.isatty() and "COLUMNS" not in os.environ:
        return Console()
    return Console(width=int(os.environ.get("COLUMNS", width)))


def fmt_mean_std(ms) -> str:
    """``(mean, std)`` as ``0.123 ± 0.045``."""
    return f"{ms[0]:.3f} ± {ms[1]:.3f}"


def fmt_difference(d) -> str:
    """``(difference, low, high)`` as ``+0.062 [-0.010, +0.135]``."""
    return f"{d[0]:+.3f} [{d[1]:+.3f}, {d[2]:+.3f}]"


def table1_md(summary, levels, timing, policy_note: str = "") -> str:
    lines = ["# Table I: target success (TSR), grasp attempts (AGM), grasp success (GSR), "
             "task time (ACT, s)", "",
             "| method | level | TSR | AGM | GSR | ACT (s) | episodes |",
             "|---|---|---|---|---|---|---|"]
    for m in TABLE1:
        for lv in levels:
            s = summary.get((lv, m))
            if s:
                cells = " | ".join(fmt_mean_std(s[k]) for k in ("TSR", "AGM", "GSR", "ACT"))
                lines.append(f"| {m} | {lv} | {cells} | {s['episodes']} |")
    lines += ["", "Mean ± std over rounds. Per-cycle compute time (one env, on the machine that "
              "ran the level; timing.json): "
              + ", ".join(f"{k} {v * 1000:.1f} ms" for k, v in timing.items()), ""]
    if policy_note:
        lines += [f"Policy of apeg: {policy_note}", ""]
    return "\n".join(lines)


def table2_md(summary, levels, rows=()) -> str:
    """Table II from eval's summary; with the episode ``rows``, also what the RL policy adds:
    apeg minus joint_confidence (the same loop, the confidence pick instead of the policy),
    paired by (round, case), with its 95 % interval over cases (``metrics.paired_difference``)."""
    lines = ["# Table II: ablations (TSR / AGM)", "", "| modules | method | " +
             " | ".join(f"{lv} TSR | {lv} AGM" for lv in levels) + " |",
             "|---|---|" + "---|---|" * len(levels)]
    for label, m in TABLE2:
        cells = []
        for lv in levels:
            s = summary.get((lv, m))
            cells += [fmt_mean_std(s["TSR"]), fmt_mean_std(s["AGM"])] if s else ["-", "-"]
        lines.append(f"| {label} | {m} | " + " | ".join(cells) + " |")
    lines += ["", "Mean ± std over rounds."]
    added = []
    for lv in levels if rows else ():
        try:
            added.append((lv, paired_difference(rows, "apeg", "joint_confidence", lv)))
        except ValueError:  # not both methods on one case yet (a level part-way through)
            pass
    if added:
        lines += ["", "What G-RL adds (apeg - joint_confidence, paired by round and case; "
                  "difference [95 % interval, a bootstrap over cases]):", "",
                  "| level | TSR | GSR | paired episodes | cases |", "|---|---|---|---|---|"]
        lines += [f"| {lv} | {fmt_difference(d['TSR'])} | {fmt_difference(d['GSR'])} | "
                  f"{d['pairs']} | {d['clusters']} |" for lv, d in added]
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


def learning_curve(path: pathlib.Path, rows: list[dict]) -> None:
    """A training run's curve as a PNG at ``path``: grasp success, episode target success,
    reward, losses and temperature, the policy's entropy and the critic's diagnostics
    (``trainer.critic_diagnostics``) per iteration (``rows``: train's metrics.jsonl lines)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    it = np.array([r["iteration"] for r in rows])
    fig, ax = plt.subplots(1, 4, figsize=(17, 3.6))
    gsr = np.array([r["grasp_success_rate"] for r in rows], float)
    ax[0].plot(it, gsr, ".", alpha=0.4, label="grasp success (iteration)")
    cum = np.cumsum([r["grasp_successes"] for r in rows]) / np.maximum(
        np.cumsum([r["grasps"] for r in rows]), 1)
    ax[0].plot(it, cum, "-", label="grasp success (cumulative)")
    tsr = np.cumsum([r["target_successes"] for r in rows]) / np.maximum(
        np.cumsum([r["episodes"] for r in rows]), 1)
    ax[0].plot(it, tsr, "-", label="target success per episode (cumulative)")
    ax[0].set_ylim(0, 1)
    ax[0].set_xlabel("iteration")
    ax[0].legend(fontsize=7)
    ax[1].plot(it, [r["reward"] for r in rows])
    ax[1].set_title("mean reward per cycle")
    ax[1].set_xlabel("iteration")
    for k in ("critic_loss", "actor_loss"):
        ax[2].plot(it, [r[k] for r in rows], label=k)
    ax[2].set_xlabel("iteration")
    ax[2].legend(fontsize=7, loc="upper left")
    temperature = ax[2].twinx()  # alpha is about 0.1, the losses tens
    temperature.plot(it, [r["alpha"] for r in rows], color="tab:green", label="alpha (right)")
    temperature.legend(fontsize=7, loc="upper right")
    for k in ("entropy", "kl_prior", "q_spread", "q_chosen", "replay_positive",
              "confidence_agreement"):  # trainer's diagnostics
        ax[3].plot(it, [r.get(k, np.nan) for r in rows], label=k)
    ax[3].set_xlabel("iteration")
    ax[3].legend(fontsize=7)
    fig.tight_layout()
    atomic_write_bytes(path, _png(fig))
