"""The closed-loop training command: a short CPU run with 2 envs trains, checkpoints and resumes
to identical parameters; bad resumes fail clearly."""

import dataclasses
import json

import jax
import numpy as np
import pytest

from apeg_mjx.checkpoint import check_tree
from apeg_mjx.train import AGENT, CHECKPOINT, CURVE, METRICS, POLICY, TrainConfig, main, run

pytestmark = pytest.mark.slow  # compiles the closed loop / runs whole evaluations or trainings

TINY = dict(num_envs=2, objects=2, scenes=2, eval_scenes=1, updates_per_iteration=1,
            batch_size=2, replay_capacity=16, warmup_iterations=1, checkpoint_every=1,
            eval_rounds=0)


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    out = tmp_path_factory.mktemp("straight")
    cfg = TrainConfig(iterations=3, out=str(out), **{**TINY, "eval_rounds": 1})
    carry, rows, summary = run(cfg, progress=False)
    return out, carry, rows, summary


def test_short_run_trains_and_writes_its_files(straight):
    out, carry, rows, summary = straight
    assert [r["iteration"] for r in rows] == [1, 2, 3]
    for method in ("policy", "policy_sample", "confidence", "random"):
        h = summary["heldout"][method]
        assert h["episodes"] == 2 and 0 <= h["TSR"][0] <= 1 and 0 <= h["GSR"][0] <= 1
        assert h["AGM"] == (1.0, 0.0)  # 2 objects: one cycle per episode
    for name in (CHECKPOINT, POLICY, METRICS, CURVE, "config.json"):
        assert (out / name).stat().st_size > 0, name
    assert (out / CURVE).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The env states are saved as their physics inputs (the c backend's state holds nothing
    # else; an mjx.Data is cut to them, tests/test_robot_env.py): no more than the carry.
    whole = sum(np.asarray(x).nbytes for x in jax.tree_util.tree_leaves(carry))
    assert (out / CHECKPOINT).stat().st_size < 1.01 * whole + 65536
    lines = (out / METRICS).read_text().splitlines()
    assert [json.loads(x)["iteration"] for x in lines] == [1, 2, 3]
    assert int(carry.agent.step) >= 1  # gradient steps ran once the buffer held a batch
    assert int(carry.buffer.size) >= 2
    for r in rows:
        assert all(np.isfinite(v) for v in r.values())
        assert 0 <= r["grasp_successes"] <= r["grasps"] <= 2
        assert r["q_spread"] >= 0 and 0 <= r["confidence_agreement"] <= 1
    # before any update the actor is its prior: its argmax is the confidence pick in every env
    assert rows[0]["confidence_agreement"] == 1.0
    # the replay's share of lifting grasps, as counted from the buffer itself
    rewards = np.asarray(carry.buffer.data["reward"])[:int(carry.buffer.size)]
    assert rows[-1]["replay_positive"] == pytest.approx(np.mean(rewards > 0))
    for h in summary["heldout"].values():
        assert np.isnan(h["critic_auc"]) or 0 <= h["critic_auc"] <= 1
    # the held-out episodes on file, and the policy's difference to the confidence pick,
    # paired over them
    from apeg_mjx.metrics import paired_difference, read_episodes
    from apeg_mjx.train import HELDOUT_EPISODES, HELDOUT_FIELDS

    episodes = read_episodes(out / HELDOUT_EPISODES, HELDOUT_FIELDS)
    assert len(episodes) == 4 * 2  # 4 methods x 2 envs x 1 round
    assert {r["scene"] for r in episodes} == {"2"}  # the bank's one held-out arrangement
    for name in ("policy", "policy_sample"):
        d = summary["heldout_difference"][f"{name} - confidence"]
        assert d == paired_difference(episodes, name, "confidence", "heldout", cluster="scene")
        assert d["pairs"] == 2 and d["TSR"][1] <= d["TSR"][0] <= d["TSR"][2]


def test_training_draws_eval_depth_noise_by_default(straight):
    """The training envs' observations carry the evaluation's depth noise (std a + b z^2)."""
    from apeg_mjx.assets.ur5e_robotiq import DEPTH_NOISE
    from apeg_mjx.trainer import Trainer

    _, carry, _, _ = straight
    assert (TrainConfig().noise_a, TrainConfig().noise_b) == DEPTH_NOISE
    env = Trainer(TrainConfig(**TINY)).loop.env  # the same loop settings as straight's
    clean = jax.jit(jax.vmap(lambda d: env.observe(d).depth))(carry.env.data)
    noisy = np.asarray(carry.env.obs.depth)
    both = (noisy > 0) & (np.asarray(clean) > 0)
    diff = (noisy - np.asarray(clean))[both]
    z = np.asarray(clean)[both]
    expected = DEPTH_NOISE[0] + DEPTH_NOISE[1] * z ** 2
    assert both.sum() > 1000
    assert 0.7 < np.std(diff) / np.sqrt(np.mean(expected ** 2)) < 1.3


def assert_resumed_run_ends_as(carry, out, **run_kw):
    """Two iterations into ``out``, then ``--resume`` to three: the metrics hold every
    iteration once, and the agent and the env states end bit for bit as ``carry`` (three
    iterations straight)."""
    run(TrainConfig(iterations=2, out=str(out), **TINY), progress=False, **run_kw)
    resumed, rows, _ = run(TrainConfig(iterations=3, out=str(out), resume=True, **TINY),
                           progress=False, **run_kw)
    assert [r["iteration"] for r in rows] == [1, 2, 3]
    assert jax.tree_util.tree_structure(carry.agent) == jax.tree_util.tree_structure(resumed.agent)
    for a, b in zip(jax.tree_util.tree_leaves(carry.agent),
                    jax.tree_util.tree_leaves(resumed.agent), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(carry.env.data.qpos, resumed.env.data.qpos)


def test_resume_gives_the_uninterrupted_result(straight, tmp_path):
    assert_resumed_run_ends_as(straight[1], tmp_path)


def test_a_resumed_sleeping_run_gives_the_uninterrupted_result(tmp_path):
    """With island sleeping on c (train.sh's GPU runs) every physics call starts from reset
    MuJoCo data, so a run resumed from its checkpoint still ends where an uninterrupted one does."""
    from apeg_mjx.env import EnvConfig

    env_cfg = EnvConfig(impl="c", sleep=True, sleep_tolerance=0.1)
    straight_run, _, _ = run(TrainConfig(iterations=3, out=str(tmp_path / "a"), **TINY),
                             env_cfg=env_cfg, progress=False)
    assert_resumed_run_ends_as(straight_run, tmp_path / "b", env_cfg=env_cfg)
    assert json.loads((tmp_path / "b" / "config.json").read_text())["env"]["sleep"] is True


def test_a_resumed_run_reads_its_scene_bank_back_instead_of_settling(tmp_path, monkeypatch):
    """OUT/scenes/ holds the bank a new run settled; --resume (or a run of the same bank's
    settings) reads the same scenes back without settling; a file missing, another seed's
    bank, or a file that is no case, and it settles again, the folder then holding that bank
    alone."""
    import apeg_mjx.train as train

    def bank(log=print, **kw):
        return train.bank_scenes(TrainConfig(out=str(tmp_path), **{**TINY, **kw}), log=log)

    scenes = bank()
    files = sorted((tmp_path / train.SCENES).glob("case_*.txt"))
    assert len(files) == len(scenes) == TINY["scenes"] + TINY["eval_scenes"]
    settled = []
    monkeypatch.setattr(train, "make_scenes", lambda c, n, log=None: settled.append(n) or scenes)
    again = bank(resume=True)
    assert settled == []
    for a, b in zip(scenes, again):
        assert a.object_names == b.object_names and a.target_ids == b.target_ids
        np.testing.assert_array_equal(np.asarray(a.poses), np.asarray(b.poses))
    files[-1].unlink()
    notes = []
    bank(resume=True, log=notes.append)
    assert settled == [len(scenes)] and "settling them again" in notes[0]
    bank()  # rewritten: whole
    assert settled == [len(scenes)]
    bank(seed=1, log=notes.append)  # the files are seed 0's bank
    assert settled == [len(scenes)] * 2 and "not this run's bank" in notes[-1]
    (tmp_path / train.SCENES / "case_0099.txt").write_text("another bank's")
    bank(log=notes.append)
    assert settled == [len(scenes)] * 3  # and the folder holds that bank alone again:
    assert len(list((tmp_path / train.SCENES).glob("case_*.txt"))) == len(scenes)


def test_a_bank_of_a_case_sets_objects_rearranges_exactly_those_objects(tmp_path, capsys):
    """--object-set DIR: every training arrangement holds DIR's objects (eval's objects, new
    arrangements: none of the case's poses, seeds in the training range); a bank of another
    object set is not read back; an object count other than DIR's is an error naming both."""
    import json

    import apeg_mjx.train as train
    from apeg_mjx.cases import TRAIN_SCENE_SEEDS
    from apeg_mjx.scene_gen.case_file import write_case
    from apeg_mjx.scene_gen.scene import SceneConfig, generate_scene

    names = ("rubber_duck", "tomato")
    case = generate_scene(SceneConfig(objects=2, seed=7), object_names=names)
    (tmp_path / "cases").mkdir()
    write_case(case, tmp_path / "cases" / "case_00.txt")
    out = tmp_path / "run"
    own = train.bank_scenes(TrainConfig(out=str(out), **TINY))
    notes = []
    cfg = TrainConfig(out=str(out), object_set=str(tmp_path / "cases"), **TINY)
    bank = train.bank_scenes(cfg, log=notes.append)
    assert own[0].object_names != names and "not this run's bank" in notes[0]
    assert {sc.object_names for sc in bank} == {names}
    assert all(json.loads(sc.settings)["seed"] >= TRAIN_SCENE_SEEDS for sc in bank)
    assert not any(np.allclose(np.asarray(sc.poses), np.asarray(case.poses)) for sc in bank)
    again = train.bank_scenes(cfg, log=notes.append)  # read back: no second note
    assert len(notes) == 1 and [a.poses.tolist() for a in again] == [b.poses.tolist()
                                                                     for b in bank]
    with pytest.raises(ValueError, match=r"hold 2 objects.*--objects 2"):
        train.make_scenes(TrainConfig(out=str(out), object_set=str(tmp_path / "cases"),
                                      **{**TINY, "objects": 3}), 1)
    assert main(["--object-set", str(tmp_path / "nowhere"), "--out", str(tmp_path / "r2")]) == 2
    assert "nowhere" in capsys.readouterr().err


def test_a_stratified_bank_holds_each_part_in_thirds_over_the_occlusion_strata(tmp_path):
    """--stratified: the training and the held-out arrangements are each a third in every
    stratum of the target's initial occlusion from the start view (measured again here), the
    held-out ones from later seeds; the bank is read back as drawn, and an unstratified run
    does not take it for its own."""
    import json

    import apeg_mjx.train as train
    from apeg_mjx.cases import start_eye, stratum
    from apeg_mjx.scene_gen.occlusion import target_occlusion

    cfg = TrainConfig(out=str(tmp_path / "run"), **{**TINY, "objects": 8, "scenes": 3,
                                                    "eval_scenes": 3}, clutter="severe",
                      stratified=True, scene_workers=1)
    bank = train.bank_scenes(cfg)
    strata = [stratum(target_occlusion(sc, eye=start_eye()), True) for sc in bank]
    seeds = [json.loads(sc.settings)["seed"] for sc in bank]
    assert sorted(strata[:3]) == [0, 1, 2] and sorted(strata[3:]) == [0, 1, 2], strata
    assert seeds[:3] == sorted(seeds[:3]) and max(seeds[:3]) < min(seeds[3:]), seeds
    notes = []
    again = train.bank_scenes(cfg, log=notes.append)
    assert not notes and [sc.settings for sc in again] == [sc.settings for sc in bank]
    plain = train.bank_scenes(dataclasses.replace(cfg, stratified=False), log=notes.append)
    assert "not this run's bank" in notes[0] and len(plain) == 6


def test_init_agent_continues_another_runs_agent_on_a_fresh_replay(straight, tmp_path, capsys):
    """Fine-tuning: --init-agent takes the agent (parameters, optimisers, update count) of
    another run's checkpoint, or of the agent file beside it (the checkpoint's agent arrays
    alone); the replay, envs and iteration count start fresh."""
    from flax import serialization

    out, carry, _, _ = straight
    assert int(carry.agent.step) >= 2  # so a fresh agent (step <= 1 after one iteration) fails
    whole, agent = (serialization.msgpack_restore((out / f).read_bytes())
                    for f in (CHECKPOINT, AGENT))
    assert set(agent) == {k for k in whole if k.startswith(".agent.")}
    for k in agent:
        np.testing.assert_array_equal(agent[k], whole[k])
    agent_bytes = sum(np.asarray(x).nbytes for x in jax.tree_util.tree_leaves(carry.agent))
    assert (out / AGENT).stat().st_size < 1.01 * agent_bytes + 65536  # no replay, no envs
    check_tree(out / AGENT, carry.agent, "--init-agent", prefix=".agent")  # what train checks
    ft, rows, _ = run(TrainConfig(iterations=1, out=str(tmp_path / "ft"),
                                  init_agent=str(out / CHECKPOINT), **TINY), progress=False)
    assert [r["iteration"] for r in rows] == [1] and int(ft.iteration) == 1
    assert int(ft.buffer.size) <= TINY["num_envs"] < int(carry.buffer.size)
    updates = TINY["updates_per_iteration"] * int(ft.buffer.size >= TINY["batch_size"])
    assert int(ft.agent.step) == int(carry.agent.step) + updates
    saved = json.loads((tmp_path / "ft" / "config.json").read_text())
    assert saved["start"]["init_agent"] == str((out / CHECKPOINT).resolve())
    # a file that is not a training checkpoint, and no file: named, before anything runs
    assert main(["--out", str(tmp_path / "bad"), "--init-agent", str(out / POLICY)]) == 2
    assert f"--init-agent: {out / POLICY} holds no 'agent' arrays" in capsys.readouterr().err
    assert main(["--out", str(tmp_path / "bad"), "--init-agent", str(tmp_path / "none")]) == 2
    assert "--init-agent: no file at" in capsys.readouterr().err
    assert not (tmp_path / "bad" / CHECKPOINT).exists()


def test_bad_resume_and_overwrite_are_errors(straight, tmp_path, capsys):
    out = straight[0]
    assert main(["--out", str(out), "--num-envs", "2", "--objects", "2"]) == 2
    assert "pass --resume" in capsys.readouterr().err
    assert main(["--out", str(tmp_path / "none"), "--resume"]) == 2
    assert "config.json is missing" in capsys.readouterr().err
    flags = [f"--{k.replace('_', '-')}={v}" for k, v in TINY.items() if k != "num_envs"]
    assert main(["--out", str(out), "--resume", "--num-envs", "4", *flags]) == 2
    assert "train.num_envs is 4 but the run" in capsys.readouterr().err
    assert main(["--num-envs", "0"]) == 2
    assert "TrainConfig.num_envs=0 is outside" in capsys.readouterr().err


def test_all_candidates_label_every_candidate_and_the_taken_one_as_executed(tmp_path):
    """--all-candidates: each replay row holds the outcome of every valid candidate executed
    alone from its state; the taken candidate's equals the grasp the env executed (the c
    backend steps every simulation alone, bit-identical at any batch); masked ones have
    none; the critics train on them (finite losses)."""
    cfg = TrainConfig(iterations=3, out=str(tmp_path), all_candidates=True,
                      **{**TINY, "objects": 3})
    carry, rows, _ = run(cfg, progress=False)
    n = int(carry.buffer.size)
    data = jax.tree_util.tree_map(lambda x: np.asarray(x)[:n], carry.buffer.data)
    taken = np.take_along_axis(data["all_reward"], data["action"][:, None], 1)[:, 0]
    np.testing.assert_array_equal(taken, data["reward"])
    mask = np.asarray(data["obs"].mask)
    assert n >= 4 and mask.sum() > n  # more than one candidate somewhere
    assert set(np.unique(data["all_reward"][mask])) <= {10.0, -1.0, -2.0}
    assert np.all(data["all_reward"][~mask] == -1.0)  # not executed: no grasp
    assert int(carry.agent.step) >= 1
    for r in rows:
        assert np.isfinite(r["critic_loss"]) and 0 <= r["candidates_lifting"] <= 1


def test_shared_loop_serves_another_batch_size_and_rejects_other_settings():
    """Trainer(loop=) (a batch-size sweep): the same env and scenes at another num_envs; a loop
    of other scenes or env settings is refused with the field named."""
    import dataclasses

    from apeg_mjx.env import EnvConfig
    from apeg_mjx.trainer import Trainer

    cfg = TrainConfig(**TINY)
    first = Trainer(cfg)
    wider = Trainer(dataclasses.replace(cfg, num_envs=4, replay_capacity=32), loop=first.loop)
    assert wider.loop is first.loop and wider.cfg.num_envs == 4
    with pytest.raises(ValueError, match="scenes of 2 objects"):
        Trainer(dataclasses.replace(cfg, objects=3), loop=first.loop)
    with pytest.raises(ValueError, match="EnvConfig"):
        Trainer(cfg, env_cfg=EnvConfig(lift_height=0.12), loop=first.loop)


@pytest.mark.slow
def test_training_killed_at_random_moments_ends_with_the_same_parameters_and_metrics(straight,
                                                                                   tmp_path):
    """The run of ``straight`` as the command, killed (SIGKILL) three times at random moments
    and continued each time (``--resume`` once a checkpoint exists), ends with the same policy
    and one metrics line per iteration, equal to the uninterrupted run's (timings aside)."""
    import random
    import signal
    import subprocess
    import sys
    import time

    ref, _, ref_rows, _ = straight
    out = tmp_path / "killed"
    flags = [f"--{k.replace('_', '-')}={v}" for k, v in TINY.items()]
    cmd = [sys.executable, "-m", "apeg_mjx.train", *flags, "--iterations=3", "--out", str(out)]

    def command():
        return cmd + (["--resume"] if (out / CHECKPOINT).exists() else [])

    rng = random.Random(1)
    for _ in range(3):
        proc = subprocess.Popen(command(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(5.0, 35.0))
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
        proc.wait()
    done = subprocess.run(command(), capture_output=True, text=True, timeout=1800)
    assert done.returncode == 0 or "nothing to do" in done.stderr, done.stderr[-3000:]
    assert (out / POLICY).read_bytes() == (ref / POLICY).read_bytes()
    timed = {"seconds", "env_steps_per_s"}
    lines = [json.loads(x) for x in (out / METRICS).read_text().splitlines()]
    assert [{k: v for k, v in r.items() if k not in timed} for r in lines] == [
        {k: v for k, v in r.items() if k not in timed} for r in ref_rows]
    assert not list(out.glob(".*.tmp"))
