"""The evaluation: metrics against hand-computed values, every method on a short CPU run, the
rerun recording read back with rerun's reader, resume skipping finished episodes."""

import csv

import numpy as np
import pytest

from apeg_mjx.env import FAILURE, INFEASIBLE, NO_GRASP, SUCCESS
from apeg_mjx.eval import main, run
from apeg_mjx.methods import METHODS
from apeg_mjx.metrics import episode_metrics, summarize, value_auc
from apeg_mjx.protocol import EvalConfig

pytestmark = pytest.mark.slow  # compiles the closed loop / runs whole evaluations or trainings


def test_episode_metrics_match_a_hand_made_log():
    # failed grasp, wrong object lifted, infeasible, target lifted, (a cycle after the end)
    m = episode_metrics([FAILURE, SUCCESS, INFEASIBLE, SUCCESS, SUCCESS],
                        [False, False, False, True, True], [1.0, 2.0, 0.5, 3.0, 9.0],
                        compute_time_s=0.1, max_attempts=10)
    assert m == {"target_success": 1, "attempts": 4, "grasps": 4, "grasp_successes": 2,
                 "infeasible": 1, "no_grasp": 0, "motion_time_s": 6.5,
                 "compute_time_s": pytest.approx(0.4), "act_s": pytest.approx(6.9),
                 "outcomes": "FSIT"}
    # The attempt limit ends an episode without the target; a no-grasp cycle is not a grasp.
    m = episode_metrics([NO_GRASP, FAILURE, SUCCESS], [False, False, True], [1, 1, 1], 0.0, 2)
    assert (m["target_success"], m["attempts"], m["grasps"], m["no_grasp"]) == (0, 2, 1, 1)
    assert m["outcomes"] == "NF"


def test_value_auc_counts_pairs_ranked_right():
    # successes 3 and 1 against the failure 2 and the infeasible 0: 3>2, 3>0, 1>0 right, 1<2
    # wrong; the no-grasp cycle (value 9) is no grasp; a tie counts half
    assert value_auc([3, 2, 1, 0, 9], [SUCCESS, FAILURE, SUCCESS, INFEASIBLE, NO_GRASP]) == 0.75
    assert value_auc([1, 1], [SUCCESS, FAILURE]) == 0.5
    assert value_auc([1, 2], [FAILURE, FAILURE]) != value_auc([1, 2], [FAILURE, FAILURE])  # NaN


def test_summary_means_and_stds_over_rounds():
    def row(r, ok, attempts, grasps, succ):
        return {"level": "moderate", "method": "apeg", "round": r, "target_success": ok,
                "attempts": attempts, "grasps": grasps, "grasp_successes": succ, "act_s": 10.0}

    rows = [row(0, 1, 2, 2, 1), row(0, 0, 4, 4, 0), row(1, 1, 1, 1, 1), row(1, 1, 3, 2, 2)]
    s = summarize(rows)[("moderate", "apeg")]
    # round 0: TSR 0.5, AGM 3, GSR 1/6; round 1: TSR 1, AGM 2, GSR 3/3
    assert s["TSR"] == pytest.approx((0.75, 0.25))
    assert s["AGM"] == pytest.approx((2.5, 0.5))
    assert s["GSR"] == pytest.approx(((1 / 6 + 1) / 2, (1 - 1 / 6) / 2))
    assert s["episodes"] == 4


def test_paired_difference_of_a_hand_made_log_and_against_the_normal_interval():
    from apeg_mjx.metrics import paired_difference

    def row(m, case, ok, succ, grasps, level="moderate", rnd=0):
        return {"level": level, "method": m, "round": rnd, "case": case,
                "target_success": ok, "grasp_successes": succ, "grasps": grasps}

    rows = [row("a", 0, 1, 1, 1), row("a", 1, 1, 1, 2), row("a", 2, 1, 1, 1), row("a", 3, 0, 0, 2),
            row("b", 0, 0, 0, 2), row("b", 1, 1, 1, 1), row("b", 2, 1, 1, 1), row("b", 3, 0, 0, 1),
            row("a", 9, 0, 0, 5), row("b", 0, 1, 1, 1, level="severe")]  # unpaired: left out
    d = paired_difference(rows, "a", "b", "moderate")
    assert d["pairs"] == 4
    assert d["TSR"][0] == pytest.approx(0.25)  # 3/4 - 2/4
    assert d["GSR"][0] == pytest.approx(3 / 6 - 2 / 5)  # pooled over the paired episodes
    for lo_hi in (d["TSR"][1:], d["GSR"][1:]):
        assert -1 <= lo_hi[0] <= lo_hi[1] <= 1
    assert d["TSR"][1] <= 0.25 <= d["TSR"][2]
    # the same difference in every pair: no spread, the interval is the point
    same = [row("a", c, 1, 1, 1) for c in range(5)] + [row("b", c, 0, 0, 1) for c in range(5)]
    assert paired_difference(same, "a", "b", "moderate")["TSR"] == (1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="'a' and 'c' share no"):
        paired_difference(rows, "a", "c", "moderate")
    # many pairs: the bootstrap interval of TSR is the normal one, mean +- 1.96 sd / sqrt(n)
    rng = np.random.default_rng(3)
    n = 600
    ok_a, ok_b = rng.random(n) < 0.8, rng.random(n) < 0.7
    big = [row("a", c, int(ok_a[c]), 0, 1) for c in range(n)] + [
        row("b", c, int(ok_b[c]), 0, 1) for c in range(n)]
    d = paired_difference(big, "a", "b", "moderate", samples=4000)
    diff = ok_a.astype(float) - ok_b
    half = 1.96 * diff.std() / np.sqrt(n)
    assert d["TSR"][0] == pytest.approx(diff.mean())
    assert d["TSR"][1] == pytest.approx(diff.mean() - half, abs=0.01)
    assert d["TSR"][2] == pytest.approx(diff.mean() + half, abs=0.01)
    # rounds repeating each case's outcome: drawing whole cases widens the interval by about
    # sqrt(rounds) over drawing single pairs, the point estimate the same
    wins = [1, 1, 1, 1, 1, 1, 0, 0, 0, 0]  # per case, 'a' succeeds where 'b' fails, or both fail
    rep = [row(m, c, int(m == "a" and w), 0, 1, rnd=r) for m in "ab" for c, w in enumerate(wins)
           for r in range(5)]
    by_case = paired_difference(rep, "a", "b", "moderate", samples=4000)
    by_pair = paired_difference(rep, "a", "b", "moderate", samples=4000, cluster=None)
    assert by_case["pairs"] == by_pair["pairs"] == 50 and by_case["clusters"] == 10
    assert by_case["TSR"][0] == by_pair["TSR"][0] == pytest.approx(0.6)
    width = [d["TSR"][2] - d["TSR"][1] for d in (by_case, by_pair)]
    assert width[0] / width[1] == pytest.approx(np.sqrt(5), rel=0.2)
    # Table II of a level part-way through (the two methods on no common case yet) leaves the
    # difference out instead of failing; once they share one, it is there
    from apeg_mjx.reports import table2_md

    part = [{**row(m, c, 1, 1, 1), "attempts": 1, "act_s": 1.0}
            for m, c in (("apeg", 0), ("joint_confidence", 1))]
    assert "What G-RL adds" not in table2_md(summarize(part), ["moderate"], part)
    part[1]["case"] = 0
    assert "| moderate | +0.000 [+0.000, +0.000] |" in table2_md(summarize(part), ["moderate"],
                                                                 part)


QUICK_TIMEOUT_S = 2400  # measured on the 2-core CPU: 19 min 18 s cold with another job beside it


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """The quick evaluation of the moderate level with the shipped policy (the embedded
    default), run as the command, in a subprocess: a hang (the XLA CPU deadlock that
    apeg_mjx/__init__.py explains and avoids) fails the test instead of stalling the suite.
    Its 12 episodes run in two batches of 6 (``--batch-episodes``), as a protocol level's
    hundreds do."""
    import subprocess
    import sys

    out = tmp_path_factory.mktemp("eval")
    cmd = [sys.executable, "-m", "apeg_mjx.eval", "--quick", "--levels", "moderate",
           "--rounds", "1", "--batch-episodes", "6", "--out", str(out),
           "--record", str(out / "episodes.rrd")]

    def call(extra=()):
        try:
            done = subprocess.run(cmd + list(extra), capture_output=True, text=True,
                                  timeout=QUICK_TIMEOUT_S)
        except subprocess.TimeoutExpired as e:
            pytest.fail(f"the quick evaluation did not finish in {QUICK_TIMEOUT_S} s; its last "
                        f"output: {(e.stderr or b'')[-2000:]!r}")
        assert done.returncode == 0, done.stderr[-3000:]
        return done

    # Cut short after its first cycle (a call always runs at least one), then continued.
    first = call(["--time-limit", "0.001"])
    partial = out / "partial_moderate.msgpack"
    assert partial.stat().st_size > 0 and "run the same command again" in first.stdout
    assert not (out / "episodes.csv").exists()
    assert "moderate: cycle 1/3 of batch 1/2" in first.stdout
    assert "moderate: cycle 2/" not in first.stdout
    second = call()
    assert not partial.exists()
    # The continuation starts at the cycle the first call stopped before, then runs batch 2.
    assert "moderate: cycle 2/3 of batch 1/2" in second.stdout
    assert "moderate: cycle 1/3 of batch 1/2" not in second.stdout
    assert "moderate: cycle 3/3 of batch 2/2" in second.stdout
    cfg = EvalConfig(out=str(out), quick=True, levels=("moderate",), rounds=1, batch_episodes=6)
    with (out / "episodes.csv").open() as f:
        summary = summarize(list(csv.DictReader(f)))
    return out, cfg, summary


def test_every_method_runs_a_short_episode(quick_run):
    out, _, summary = quick_run
    with (out / "episodes.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert {r["method"] for r in rows} == set(METHODS)
    assert len(rows) == 2 * len(METHODS)  # 2 cases per method
    for r in rows:
        assert 1 <= int(r["attempts"]) <= 3  # 6 objects: at most 3 attempts
        assert 0.0 <= float(r["initial_occlusion"]) <= 1.0
        assert float(r["act_s"]) >= float(r["motion_time_s"]) > 0
    for name in ("table1.md", "table2.md", "fig5_tsr_vs_occlusion.png", "fig4_outcomes.png",
                 "timing.json"):
        assert (out / name).stat().st_size > 0
    assert "| apeg | moderate |" in (out / "table1.md").read_text()
    table2 = (out / "table2.md").read_text()
    assert "OVO + SVO + G-RL" in table2
    # what the policy adds, paired over the 2 cases both ran
    assert "What G-RL adds" in table2 and table2.rstrip().endswith("| 2 | 2 |")
    assert all(("moderate", m) in summary for m in METHODS)


def test_recording_reads_back_with_the_expected_entities(quick_run):
    from rerun.chunk import RrdReader

    out, _, _ = quick_run
    paths = {str(c.entity_path) for c in RrdReader(str(out / "episodes.rrd")).stream()}
    for method in METHODS:
        base = f"/moderate/{method}/case0"
        for leaf in ("camera", "camera/depth", "cloud", "volumes/occluded", "volumes/semantic",
                     "views", "views/chosen", "robot", "objects", "instruction", "outcome"):
            assert f"{base}/{leaf}" in paths, (base, leaf, sorted(paths)[:20])


def test_resume_skips_finished_episodes(quick_run, capsys):
    out, cfg, _ = quick_run
    before = (out / "episodes.csv").read_text()
    import dataclasses

    run(dataclasses.replace(cfg, record=""), progress=False)  # nothing left to do: no rerun
    assert (out / "episodes.csv").read_text() == before


def test_episode_keys_depend_on_the_episode_alone():
    import jax
    import numpy as np

    from apeg_mjx.protocol import episode_ids, episode_keys

    grid = np.array([(r, c) for r in range(5) for c in range(30)])
    ids = episode_ids(grid[:, 0], grid[:, 1], 30)
    assert len(set(ids.tolist())) == len(grid)  # unique per (round, case): every method's alike
    rng = jax.random.PRNGKey(0)
    full = np.asarray(episode_keys(rng, ids))
    some = np.array([7, 123, 3, 149])  # another batch: other episodes, other order
    assert np.array_equal(np.asarray(episode_keys(rng, ids[some])), full[some])


def test_bad_flags_are_clear_errors(capsys, tmp_path):
    with pytest.raises(SystemExit) as e:
        main(["--methods", "apeg", "magic"])
    assert e.value.code == 2
    assert "argument --methods: invalid choice: 'magic'" in capsys.readouterr().err
    with pytest.raises(ValueError, match="EvalConfig.methods: 'magic' is not one of"):
        EvalConfig(methods=("apeg", "magic"))
    assert main(["--cases", "/nonexistent", "--levels", "moderate",
                 "--out", str(tmp_path / "x")]) == 2
    assert "no case files" in capsys.readouterr().err
    assert main(["--time-limit", "-1"]) == 2
    assert "EvalConfig.time_limit" in capsys.readouterr().err
    assert main(["--impl", "jax", "--sleep-tolerance", "0.03"]) == 2
    assert "EnvConfig.sleep needs impl='c' or 'warp', not 'jax'" in capsys.readouterr().err
    assert main(["--sleep-tolerance", "2"]) == 2
    assert "EvalConfig.sleep_tolerance" in capsys.readouterr().err
    bad = tmp_path / "policy.msgpack"
    bad.write_bytes(b"not a checkpoint")
    from apeg_mjx.protocol import load_policy

    with pytest.raises(ValueError, match="policy.msgpack is not an actor checkpoint"):
        load_policy(str(bad), {"params": {}})


@pytest.mark.slow
def test_an_evaluation_killed_at_random_moments_ends_with_the_same_episodes(quick_run, tmp_path):
    """The quick evaluation killed (SIGKILL) three times at random moments and restarted each
    time ends with the episodes of the uninterrupted run (compute times aside, which are
    measured anew by each call)."""
    import random
    import signal
    import subprocess
    import sys
    import time

    ref_out, _, _ = quick_run
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "apeg_mjx.eval", "--quick", "--levels", "moderate",
           "--rounds", "1", "--batch-episodes", "6", "--out", str(out)]
    rng = random.Random(0)
    for _ in range(3):
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(5.0, 45.0))
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
        proc.wait()
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=QUICK_TIMEOUT_S)
    assert done.returncode == 0, done.stderr[-3000:]
    assert not (out / "partial_moderate.msgpack").exists() and not list(out.glob(".*.tmp"))
    timed = {"compute_time_s", "act_s"}

    def rows(folder):
        with (folder / "episodes.csv").open() as f:
            return [{k: v for k, v in r.items() if k not in timed} for r in csv.DictReader(f)]

    assert rows(out) == rows(ref_out)


def test_eval_observes_as_the_policy_was_trained(tmp_path):
    """The actor's input settings (local cloud size and radius, grasp features) and network
    (feature path, encoder) come from train's config.json beside the policy; eval's own
    choices (the view rule) and the training-only SAC settings do not; a bad value names the
    file."""
    import json

    from apeg_mjx.dsac.agent import DSACConfig
    from apeg_mjx.loop import LoopConfig
    from apeg_mjx.protocol import policy_configs

    policy = tmp_path / "policy.msgpack"
    defaults = (LoopConfig(), DSACConfig())
    assert policy_configs(str(policy)) == defaults  # no config.json: the defaults
    assert policy_configs("") == defaults
    (tmp_path / "config.json").write_text(json.dumps(
        {"loop": {"cloud_points": 64, "cloud_radius": 0.05, "grasp_geometry": True,
                  "nbv": "random"},
         "dsac": {"feature_path": 10.0, "encoder": False, "gamma": 0.5}}))
    got, net = policy_configs(str(policy))
    assert (got.cloud_points, got.cloud_radius, got.nbv) == (64, 0.05, LoopConfig().nbv)
    assert got.grasp_features == 8
    assert (net.feature_path, net.encoder, net.gamma) == (10.0, False, DSACConfig().gamma)
    (tmp_path / "config.json").write_text(json.dumps({"loop": {"cloud_radius": 0.9}}))
    with pytest.raises(ValueError, match=r"config\.json.*cloud_radius=0\.9"):
        policy_configs(str(policy))
    (tmp_path / "config.json").write_text(json.dumps({"dsac": {"encoder": False}}))
    with pytest.raises(ValueError, match=r"config\.json.*encoder=False.*feature-path"):
        policy_configs(str(policy))
