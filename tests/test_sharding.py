"""The env axis sharded over 2 devices (CPU devices faked with
``--xla_force_host_platform_device_count=2``) gives the one-device results.

The sharded runs happen in a subprocess (the device count is fixed when JAX starts); the
one-device references run here. Tolerances: training matches to float reduction order (the
gradient mean becomes a cross-device sum), so parameters agree to 1e-4 after 2 iterations of
updates; episodes (integer outcomes, object choices) must agree exactly.
"""

import json
import os
import pathlib
import subprocess
import sys

import jax
import numpy as np
import pytest

from apeg_mjx.sharding import DistConfig, make_mesh
from apeg_mjx.train import TrainConfig, run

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
    "qpos_shard_rows": [s.data.shape[0] for s in qpos.addressable_shards]}))
(out / "agent.msgpack").write_bytes(serialization.to_bytes(jax.device_get(carry.agent)))
np.savez(out / "eval_start.npz", **eval_start(out / "cases", devices=2))
"""


def eval_start(case_dir: pathlib.Path, devices: int) -> dict:
    """The first proposals of EVAL_CASES quick episodes (APeG's view choice, the grasp
    candidates, the policy's pick) with the episode batch over ``devices``, padded as
    ``run_level`` pads it."""
    from apeg_mjx.eval import QUICK_LEVELS, EvalConfig, LevelRunner, make_cases
    from apeg_mjx.sharding import put

    scenes = make_cases(case_dir, "moderate", 2, 0, QUICK_LEVELS["moderate"])
    runner = LevelRunner(scenes, EvalConfig(quick=True, policy=""), mesh=make_mesh(devices))
    n = EVAL_CASES + (-EVAL_CASES % devices)
    cases = np.arange(n) % len(scenes)
    nbv, scan = np.zeros(n, np.int32), np.zeros(n, bool)
    st, prop = runner.start(jax.random.PRNGKey(3), *put(
        (cases.astype(np.int32), nbv, scan), runner.batch_sharding))
    st, prop = jax.device_get((st, prop))
    keep = slice(0, EVAL_CASES)
    return {"score": prop.score[keep], "mask": prop.mask[keep], "view": prop.view[keep],
            "depth": st.obs.depth[keep]}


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
    assert int(agent.step) == int(carry.agent.step) >= 1
    for x, y in zip(jax.tree_util.tree_leaves(carry.agent), jax.tree_util.tree_leaves(agent)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-4)


def test_sharded_eval_episodes_match_one_device(sharded):
    ref = eval_start(sharded / "cases_ref", devices=1)
    got = dict(np.load(sharded / "eval_start.npz"))
    np.testing.assert_array_equal(got["mask"], ref["mask"])
    np.testing.assert_array_equal(got["view"], ref["view"])
    np.testing.assert_allclose(got["score"], ref["score"], atol=1e-5)
    np.testing.assert_allclose(got["depth"], ref["depth"], atol=1e-5)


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
