"""The env axis sharded over 2 devices (CPU devices faked with
``--xla_force_host_platform_device_count=2``) gives the one-device results.

The sharded runs happen in a subprocess (the device count is fixed when JAX starts); the
one-device references run here. Tolerances: training matches up to float summation order (the
gradient mean becomes a cross-device sum): losses and metrics to 1e-4 relative, env joint
positions to 1e-4, the actor's update from its initial parameters in the same direction (cosine
> 0.99; see the test for why not elementwise); episodes: views and candidate masks exactly,
scores to 1e-4, depth to 0.1 mm.
"""

import json
import os
import pathlib
import subprocess
import sys

import jax
import jax.flatten_util
import numpy as np
import pytest

import apeg_mjx.train as train_module
from apeg_mjx.sharding import DistConfig, make_mesh
from apeg_mjx.train import TrainConfig, run

pytestmark = pytest.mark.slow  # compiles the closed loop / runs whole evaluations or trainings

TINY = dict(num_envs=2, objects=2, scenes=2, eval_scenes=1, updates_per_iteration=1,
            batch_size=2, replay_capacity=16, warmup_iterations=1, checkpoint_every=1,
            eval_rounds=0, iterations=2, plot=False)
EVAL_CASES = 3  # padded to 4 on 2 devices

SHARDED = """
import json, pathlib, sys
import numpy as np
import apeg_mjx
import jax
from flax import serialization
from apeg_mjx.sharding import DistConfig
from apeg_mjx.train import TrainConfig, run
from tests.test_sharding import TINY, eval_start

out = pathlib.Path(sys.argv[1])
assert jax.device_count() == 2, jax.devices()
carry, rows, summary = run(TrainConfig(out=str(out / "train"), **TINY), progress=False,
                           dist=DistConfig(devices=2))
qpos = carry.env.data.qpos
(out / "train.json").write_text(json.dumps({
    "rows": rows, "summary": summary,
    "qpos_devices": len(qpos.sharding.device_set),
    "qpos_shard_rows": [s.data.shape[0] for s in qpos.addressable_shards],
    "qpos": np.asarray(qpos).tolist()}))
(out / "agent.msgpack").write_bytes(serialization.to_bytes(jax.device_get(carry.agent)))
np.savez(out / "eval_start.npz", **eval_start(out / "cases", devices=2))
"""


def eval_start(case_dir: pathlib.Path, devices: int) -> dict:
    """The first proposals of EVAL_CASES quick episodes (APeG's view choice, the grasp
    candidates, the policy's pick) with the episode batch over ``devices``, padded as
    ``run_level`` pads it."""
    from apeg_mjx.cases import QUICK_LEVELS, CaseSetConfig, make_cases
    from apeg_mjx.protocol import EvalConfig, LevelRunner
    from apeg_mjx.sharding import put

    scenes = make_cases(case_dir, CaseSetConfig("moderate", 2, 0, QUICK_LEVELS["moderate"]))
    runner = LevelRunner(scenes, EvalConfig(quick=True, policy=""), mesh=make_mesh(devices))
    n = EVAL_CASES + (-EVAL_CASES % devices)
    cases = np.arange(n) % len(scenes)
    nbv, scan = np.zeros(n, np.int32), np.zeros(n, bool)
    ids = np.arange(n, dtype=np.int32)  # keys follow the episode id, not the batch size
    st, prop = runner.start(jax.random.PRNGKey(3), *put(
        (ids, cases.astype(np.int32), nbv, scan), runner.batch_sharding))
    # The actor template's observation, taken from the first episode of the (sharded) batch.
    example_mask = np.asarray(runner.example_obs(prop)["mask"])
    st, prop = jax.device_get((st, prop))
    keep = slice(0, EVAL_CASES)
    return {"example_mask": example_mask, "score": prop.score[keep], "mask": prop.mask[keep],
            "view": prop.view[keep], "depth": st.obs.depth[keep]}


@pytest.fixture(scope="module")
def sharded(tmp_path_factory):
    out = tmp_path_factory.mktemp("sharded")
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") +
                        " --xla_force_host_platform_device_count=2").strip()
    env["PYTHONPATH"] = str(pathlib.Path(__file__).parents[1]) + os.pathsep + env.get(
        "PYTHONPATH", "")
    done = subprocess.run([sys.executable, "-c", SHARDED, str(out)], env=env, timeout=1800,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-4000:]
    return out


def test_sharded_training_matches_one_device(sharded, tmp_path):
    from flax import serialization

    carry, rows, _ = run(TrainConfig(out=str(tmp_path), **TINY), progress=False,
                         dist=DistConfig(devices=1))
    got = json.loads((sharded / "train.json").read_text())
    assert got["summary"]["devices"] == 2
    assert got["qpos_devices"] == 2 and got["qpos_shard_rows"] == [1, 1]  # one env per device
    for a, b in zip(rows, got["rows"]):
        for k in ("grasps", "grasp_successes", "infeasible", "episodes", "buffer", "reward"):
            assert a[k] == pytest.approx(b[k], abs=1e-5), k
        for k in ("critic_loss", "actor_loss", "alpha", "entropy"):
            assert a[k] == pytest.approx(b[k], rel=1e-4, abs=1e-5), k
    agent = serialization.from_bytes(jax.device_get(carry.agent),
                                     (sharded / "agent.msgpack").read_bytes())
    steps = int(carry.agent.step)
    assert int(agent.step) == steps >= 1
    # Adam moves a parameter by about lr per step whatever its gradient's size, so a gradient
    # coordinate near zero whose sign flips with the summation order moves it the other way:
    # parameters cannot be compared elementwise: their updates from the common initial
    # parameters (the one-device trainer's init, compiled already) must point the same way.
    init = next(iter(train_module._TRAINERS.values())).init(jax.random.PRNGKey(0)).agent.actor
    flat = [jax.flatten_util.ravel_pytree(jax.device_get(a))[0] for a in
            (init, carry.agent.actor, agent.actor)]
    d1, d2 = flat[1] - flat[0], flat[2] - flat[0]
    cosine = float(d1 @ d2 / (np.linalg.norm(d1) * np.linalg.norm(d2)))
    print(f"actor update cosine, 1 vs 2 devices: {cosine:.5f}")
    assert cosine > 0.99
    np.testing.assert_allclose(carry.env.data.qpos, np.asarray(got["qpos"]), atol=1e-4)


def test_sharded_eval_episodes_match_one_device(sharded):
    ref = eval_start(sharded / "cases_ref", devices=1)
    got = dict(np.load(sharded / "eval_start.npz"))
    # One unbatched observation, K candidates, the first episode's.
    np.testing.assert_array_equal(got["example_mask"], ref["mask"][0])
    np.testing.assert_array_equal(got["mask"], ref["mask"])
    np.testing.assert_array_equal(got["view"], ref["view"])
    # Scores in [0, 1] come from depths that may differ by 0.1 mm (below): 1e-4 of the range.
    # A clean-clone CI run saw 1.09e-5 (2 of 384 scores) where views and masks matched exactly.
    np.testing.assert_allclose(got["score"], ref["score"], atol=1e-4)
    np.testing.assert_allclose(got["depth"], ref["depth"], atol=1e-4)  # m: ray-cast rounding


def test_bad_device_counts_are_clear_errors():
    with pytest.raises(ValueError, match=f"only {jax.device_count()} devices are visible"):
        make_mesh(jax.device_count() + 1)
    with pytest.raises(ValueError, match="DistConfig.devices=-1 is outside"):
        DistConfig(devices=-1)
    with pytest.raises(ValueError, match="not host:port"):
        DistConfig(coordinator="localhost")


def test_num_envs_must_split_over_devices():
    from apeg_mjx.sharding import check_divisible

    fake = type("TwoDeviceMesh", (), {"devices": np.empty(2)})()
    with pytest.raises(ValueError, match="TrainConfig.num_envs=3 is not a multiple of the 2"):
        check_divisible("TrainConfig.num_envs", 3, fake)
