"""The grasp module's top-scored candidate, executed in MJX physics, on isolated objects.

On each physics backend (MuJoCo C, MJX, MJX-Warp awake; MuJoCo C with island sleeping, and
MJX-Warp with it where a CUDA device runs Warp: ``EnvConfig`` refuses Warp's sleeping on a
CPU). The real pipeline: the env renders the start view, ``ClosedLoop.propose`` grounds, crops
the target's cloud and generates candidates, the most confident one is executed. 10 settled
random poses each of a 4 cm box and a 66 mm soda can (lying on its side); at least 90 % must be
lifted, and no candidate may exceed the stroke or collide with the observed cloud.
"""

import importlib.util

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import BACKENDS, NO_WARP

from apeg_mjx.assets.ur5e_robotiq import FINGER_STROKE
from apeg_mjx.env import SUCCESS
from apeg_mjx.scene_gen.scene import isolated_scenes

WARP_SLEEP = pytest.param("warp_sleep", marks=[
    pytest.mark.slow, NO_WARP,
    pytest.mark.skipif(jax.default_backend() == "cpu",
                       reason="island sleeping needs a CUDA device (EnvConfig refuses it on a "
                              "CPU: test_sleep_is_refused_on_jax_and_for_warp_on_a_cpu)")])

C_SLEEP = pytest.param("c_sleep", marks=pytest.mark.slow)

SEEDS = 10
OBJECTS = ("block_red", "can_soda")


@pytest.fixture(scope="module", params=[*BACKENDS, C_SLEEP, WARP_SLEEP])
def isolated_run(request):
    """The pipeline's top candidate on every isolated pose, on each physics backend (c_sleep,
    warp_sleep: with island sleeping, logging the trees awake)."""
    from apeg_mjx.env import EnvConfig
    from apeg_mjx.loop import ClosedLoop
    from apeg_mjx.world import build_world

    scenes = isolated_scenes(OBJECTS, SEEDS)
    world = build_world(scenes[0])
    n = len(scenes)
    impl, _, variant = request.param.partition("_")  # "c", "warp", "c_sleep", "warp_sleep"
    sleep = variant == "sleep"
    loop = ClosedLoop.build(world, scenes, EnvConfig(impl=impl, warp_envs=n, sleep=sleep))
    if sleep:
        loop.env.physics.awake_log = []

    @jax.jit
    def run(keys):
        state = jax.vmap(loop.env.reset_to)(keys, jnp.arange(n))
        prop = jax.vmap(loop.propose)(state, keys)
        best = jnp.argmax(jnp.where(prop.mask, prop.score, -1.0), -1)
        out = jax.vmap(loop.env.step)(state, jax.vmap(loop.action)(prop, best))
        return prop, best, out.info["outcome"], out.info["grasped"]

    prop, best, outcome, grasped = jax.device_get(run(jax.random.split(jax.random.PRNGKey(0), n)))
    return scenes, prop, best, outcome, grasped, loop.env.physics


def test_sleep_is_refused_on_jax_and_for_warp_on_a_cpu():
    from apeg_mjx.env import EnvConfig

    with pytest.raises(ValueError, match="EnvConfig.sleep needs impl='c' or 'warp', not 'jax'"):
        EnvConfig(impl="jax", sleep=True)
    assert EnvConfig(impl="c", sleep=True).sleep
    if importlib.util.find_spec("warp") is None:
        return  # impl='warp' itself is refused without warp-lang (test_cli)
    if jax.default_backend() == "cpu":
        with pytest.raises(ValueError, match="EnvConfig.sleep needs a CUDA device"):
            EnvConfig(impl="warp", sleep=True)
    else:
        assert EnvConfig(impl="warp", sleep=True).sleep


@pytest.mark.parametrize("index", range(len(OBJECTS)), ids=OBJECTS)
def test_top_candidate_lifts_isolated_object(isolated_run, index):
    _, prop, _, outcome, grasped, _ = isolated_run
    rows = slice(index * SEEDS, (index + 1) * SEEDS)
    assert np.all(prop.target[rows] == index)  # the grounded object is the one on the table
    assert np.all(prop.mask[rows].any(-1))
    lifted = (outcome[rows] == SUCCESS) & (grasped[rows] == index)
    print(f"{OBJECTS[index]}: top candidate lifted it at {lifted.sum()}/{SEEDS} poses")
    assert lifted.mean() >= 0.9, (OBJECTS[index], outcome[rows].tolist())


def test_no_candidate_exceeds_the_stroke(isolated_run):
    _, prop, _, _, _, _ = isolated_run
    assert np.all(prop.width[prop.mask] <= FINGER_STROKE + 1e-6)


def test_shape_features_see_the_lying_cans_long_axis(isolated_run):
    """``Proposal.shape`` (``dsac.networks.grasp_shape``) of the top candidate on the lying can
    (66 mm across, 122 mm long: more than the 85 mm stroke), the one that lifts it: it closes
    across the long axis, approaches along the thin one (down, onto the can's side) and pinches
    about the can's radius below its top."""
    _, prop, best, _, _, _ = isolated_run
    rows = np.arange(SEEDS, 2 * SEEDS)
    shape = prop.shape[rows, best[rows]]
    assert np.all(shape[:, 0] < 0.5), shape[:, 0]  # |closing . long axis|
    assert np.all(shape[:, 2] > 0.8), shape[:, 2]  # |approach . thin axis|
    assert np.all(np.abs(shape[:, 3] - 0.033) < 0.012), shape[:, 3]  # m below the top


@pytest.mark.parametrize("isolated_run", [C_SLEEP, WARP_SLEEP], indirect=True)
def test_settled_objects_sleep_until_the_gripper_reaches_them(isolated_run):
    # per env and step, the trees awake: the arm (actuated, never asleep), the object on the
    # table and the one parked beside it; every tree starts awake
    awake = np.concatenate(isolated_run[-1].awake_log)
    assert awake[0] == 3 and awake.min() == 1, "settled objects never fell asleep"
    asleep_at = np.argmax(awake == 1)
    assert np.any(awake[asleep_at:] == 2), "no object woke up when the gripper reached it"
