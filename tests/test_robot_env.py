"""Robot model, wrist camera, IK and the batched grasp environment (CPU, 2 envs)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import BACKENDS, WARP

from apeg_mjx.assets import ur5e_robotiq as robot
from apeg_mjx.camera import RAY_GEOMGROUP
from apeg_mjx.ik import POS_TOL, ROT_TOL, MinkIK, look_at, make_jax_ik, rotation_angle
from apeg_mjx.scene_gen.scene import Scene
from apeg_mjx.world import build_world, initial_qpos

TOP_DOWN = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])  # columns: x, closing y, approach z


@pytest.fixture(scope="session")
def mink_ik():
    return MinkIK()


@pytest.fixture(scope="session")
def view_q(mink_ik):
    res = mink_ik.solve(robot.CAMERA_SITE, [0, 0, 0.5], look_at([0, 0, 0.5], [0, 0, 0]),
                        robot.HOME_Q)
    assert res.ok
    return res.q


def test_world_goes_into_mjx(moderate_scene):
    world = build_world(moderate_scene)
    m = world.model
    assert world.mx.ngeom == m.ngeom
    # Only primitives collide (no meshes, no cylinders), robot geoms in group 4.
    colliding = (m.geom_contype != 0) | (m.geom_conaffinity != 0)
    assert {int(t) for t in m.geom_type[colliding]} <= {
        int(mujoco.mjtGeom.mjGEOM_PLANE), int(mujoco.mjtGeom.mjGEOM_BOX),
        int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_SPHERE)}
    assert np.all(m.geom_group[(world.geom_object < 0) & colliding & (m.geom_bodyid > 0)] == 4)


def test_depth_and_segmentation_match_mujoco_c(moderate_scene, view_q):
    from mujoco import mjx

    from apeg_mjx.camera import pixel_rays, render_depth

    world = build_world(moderate_scene)
    m = world.model
    d = mujoco.MjData(m)
    d.qpos[:] = initial_qpos(world, view_q)
    mujoco.mj_forward(m, d)
    rays, z_per_m = pixel_rays(world.camera)
    cam = world.camera_id
    def render(chunks):
        return jax.jit(lambda dx: render_depth(
            world.mx, dx, dx.cam_xpos[cam], dx.cam_xmat[cam], rays, z_per_m, world.geom_object,
            RAY_GEOMGROUP, world.camera.near, world.camera.far, world.camera.resolution,
            chunks))(mjx.put_data(m, d))

    depth, seg = render(1)
    # Cast in 5 blocks (4096 pixels do not split evenly): the same image, bit for bit.
    depth5, seg5 = render(5)
    np.testing.assert_array_equal(np.asarray(depth5), np.asarray(depth))
    np.testing.assert_array_equal(np.asarray(seg5), np.asarray(seg))
    depth, seg = np.asarray(depth).ravel(), np.asarray(seg).ravel()
    R, p = d.cam_xmat[cam].reshape(3, 3), d.cam_xpos[cam]
    gid = np.zeros(1, np.int32)
    groups = np.array(RAY_GEOMGROUP, np.uint8)
    for k in np.random.default_rng(0).choice(len(rays), 300, replace=False):
        dist = mujoco.mj_ray(m, d, p, R @ rays[k], groups, 1, -1, gid)
        ref = dist * z_per_m[k] if dist >= 0 else 0.0
        assert abs(depth[k] - ref) < 0.002
        assert seg[k] == (world.geom_object[gid[0]] if dist >= 0 else -1)
    assert len(np.unique(seg[seg >= 0])) >= 5  # the camera sees the pile
    # Intrinsics: D435 depth's 58 degree vertical field of view over 64 pixels.
    f = world.camera.focal_px
    assert np.isclose(f, 32 / np.tan(np.radians(29.0)))


@pytest.mark.parametrize("impl", ["jax", WARP])
def test_backends_render_the_same_depth_and_segmentation(moderate_scene, view_q, impl):
    """The env's wrist image from the c backend (``Batch.ray``) and an MJX one (``mjx.ray``)
    agree within 1e-4 m and in every segment id, and c's equals MuJoCo C's ``mj_multiRay``."""
    from apeg_mjx.camera import render_depth_c
    from apeg_mjx.env import make_physics

    world = build_world(moderate_scene)
    q = initial_qpos(world, view_q)
    images = {}
    for name in ("c", impl):
        phys = make_physics(world, name, 8, 0.002, warp_envs=2)
        data = phys.data0.replace(qpos=jnp.asarray(q, jnp.float32))
        # Two envs (vmapped: the c backend gets the batch in one call).
        depth, seg, pos, mat = jax.jit(jax.vmap(phys.render))(
            jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), data))
        images[name] = np.asarray(depth[1]), np.asarray(seg[1])
    ref_depth, ref_seg, _, _ = render_depth_c(world, q.astype(np.float32))
    np.testing.assert_allclose(images["c"][0], ref_depth, atol=1e-6)
    np.testing.assert_array_equal(images["c"][1], ref_seg)
    assert np.abs(images["c"][0] - images[impl][0]).max() < 1e-4
    np.testing.assert_array_equal(images["c"][1], images[impl][1])
    assert len(np.unique(ref_seg[ref_seg >= 0])) >= 5  # the camera sees the pile


@pytest.mark.parametrize("impl", ["c", WARP])
def test_noslip_acts_from_noslip_from_on(moderate_scene, view_q, impl):
    """MuJoCo's no-slip solver (c and warp) runs from step ``noslip_from`` on and only there: a
    split after the last step equals no split bit for bit; from step 0 the pile's contact
    forces, and so its objects' states, change. On a GPU Warp's contacts come in run-to-run
    order (atomic counters), so there the split equals no split within 1e-5 (qpos units), under
    a tenth of what no-slip from step 0 changes (6.7e-4 at most here on the CPU)."""
    from apeg_mjx.env import make_physics

    world = build_world(moderate_scene)
    phys = make_physics(world, impl, 8, 0.002, noslip_iterations=3, warp_envs=2)
    q = jnp.asarray(initial_qpos(world, view_q), jnp.float32)
    data = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), phys.data0.replace(qpos=q))
    steps = 12
    arm = jnp.tile(q[jnp.asarray(phys.arm_qadr)], (steps, 1))
    grip = jnp.zeros(steps)

    def run(noslip_from):
        sim = jax.vmap(lambda d: phys.simulate(d, arm, arm, grip, noslip_from=noslip_from))
        return np.asarray(jax.jit(sim)(data)[0].qpos[0])

    plain = run(None)
    if impl.startswith("warp") and jax.default_backend() != "cpu":
        spread = np.abs(run(None) - plain).max()
        split = np.abs(run(steps) - plain).max()
        assert split <= 1e-5, f"the split moved qpos {split} (no split run twice: {spread})"
        assert np.abs(run(0) - plain).max() > 1e-4
    else:
        np.testing.assert_array_equal(run(steps), plain)
        assert np.abs(run(0) - plain).max() > 0


def test_c_counts_one_step_per_active_simulation(moderate_scene, view_q):
    """``host_steps`` (the benchmarks' steps per grasp) counts each active simulation's steps
    and none of an inactive one's."""
    from apeg_mjx.env import make_physics

    world = build_world(moderate_scene)
    phys = make_physics(world, "c", 8, 0.002)
    q = jnp.asarray(initial_qpos(world, view_q), jnp.float32)
    data = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), phys.data0.replace(qpos=q))
    steps = 5
    arm = jnp.tile(q[jnp.asarray(phys.arm_qadr)], (steps, 1))
    sim = jax.vmap(lambda d, a: phys.simulate(d, arm, arm, jnp.zeros(steps), a))
    jax.block_until_ready(jax.jit(sim)(data, jnp.array([True, False])))
    assert phys.host_steps == steps


def test_mink_ik_reaches_fk_targets_and_reports_unreachable(mink_ik, view_q):
    rng = np.random.default_rng(1)
    for _ in range(8):
        q = np.asarray(view_q) + rng.uniform(-0.3, 0.3, 6)
        pos, R = mink_ik.fk(q, robot.PINCH_SITE)
        res = mink_ik.solve(robot.PINCH_SITE, pos, R, view_q)
        assert res.ok
        p2, R2 = mink_ik.fk(res.q, robot.PINCH_SITE)
        assert np.linalg.norm(p2 - pos) < POS_TOL and rotation_angle(R2, R) < ROT_TOL
    far = mink_ik.solve(robot.PINCH_SITE, [1.6, 0.0, 0.05], TOP_DOWN, view_q)
    assert not far.ok and far.pos_err > 0.1


def test_jax_ik_agrees_with_mink(mink_ik, view_q):
    solve = jax.jit(jax.vmap(make_jax_ik(), in_axes=(None, 0, 0)))
    rng = np.random.default_rng(2)
    targets = [mink_ik.fk(np.asarray(view_q) + rng.uniform(-0.25, 0.25, 6), robot.PINCH_SITE)
               for _ in range(6)]
    pos = jnp.asarray(np.stack([t[0] for t in targets]), jnp.float32)
    rot = jnp.asarray(np.stack([t[1] for t in targets]), jnp.float32)
    q, ok, _, _ = solve(jnp.asarray(view_q, jnp.float32), pos, rot)
    assert bool(jnp.all(ok))
    for k, (p, R) in enumerate(targets):
        ref = mink_ik.solve(robot.PINCH_SITE, p, R, view_q)
        pj, Rj = mink_ik.fk(np.asarray(q[k], np.float64), robot.PINCH_SITE)
        pm, Rm = mink_ik.fk(ref.q, robot.PINCH_SITE)
        assert np.linalg.norm(pj - pm) < POS_TOL and rotation_angle(Rj, Rm) < ROT_TOL


def test_gpu_tf32_products_leave_the_jax_ik_unchanged(mink_ik, view_q, experiment_script):
    """The package multiplies at 'highest' precision: under the CPU emulation of a GPU's TF32
    products (experiments/matmul_precision.py) the IK gives the float32 answer bit for bit;
    at JAX's own default precision the emulation moves it (it reaches the IK's products)."""
    import apeg_mjx

    emulate = experiment_script("matmul_precision").tf32_products
    rng = np.random.default_rng(3)
    targets = [mink_ik.fk(np.asarray(view_q) + rng.uniform(-0.25, 0.25, 6), robot.PINCH_SITE)
               for _ in range(4)]
    pos = jnp.asarray(np.stack([t[0] for t in targets]), jnp.float32)
    rot = jnp.asarray(np.stack([t[1] for t in targets]), jnp.float32)

    def solve():
        f = jax.jit(jax.vmap(make_jax_ik(), in_axes=(None, 0, 0)))
        return np.asarray(f(jnp.asarray(view_q, jnp.float32), pos, rot)[2])  # pos_err, m

    assert apeg_mjx.MATMUL_PRECISION == jax.config.jax_default_matmul_precision == "highest"
    ref = solve()
    with emulate():
        np.testing.assert_array_equal(solve(), ref)
    with emulate(None):
        assert not np.array_equal(solve(), ref)


def test_view_table_keeps_only_reachable_views(mink_ik, tmp_path, monkeypatch):
    from apeg_mjx.views import ViewConfig, fibonacci_hemisphere, view_table

    monkeypatch.setenv("APEG_MJX_CACHE", str(tmp_path))
    cfg = ViewConfig(density=12)
    pts = fibonacci_hemisphere(cfg)
    assert np.allclose(np.linalg.norm(pts, axis=1), cfg.radius)
    assert np.all(pts[:, 2] >= cfg.radius * np.sin(np.radians(cfg.min_elevation_deg)) - 1e-9)
    table = view_table(cfg)
    assert 0 < len(table) <= table.candidates == len(pts)
    for p, R, q in zip(table.positions, table.rotations, table.joints):
        p2, R2 = mink_ik.fk(q, robot.CAMERA_SITE)
        assert np.linalg.norm(p2 - p) < POS_TOL and rotation_angle(R2, R) < ROT_TOL
    assert len(list((tmp_path / "views").glob("*.npz"))) == 1
    again = view_table(cfg)  # from the cache
    np.testing.assert_array_equal(again.joints, table.joints)


def _box_env(impl: str, **env_kw):
    from apeg_mjx.env import BatchedGraspEnv, EnvConfig, GraspEnv, scene_bank

    scene = Scene("Give me the block", "block", ("block_red",),
                  np.array([[0.05, 0.0, 0.02, 1.0, 0.0, 0.0, 0.0]]), (0,))
    world = build_world(scene)
    bank_q, bank_t = scene_bank(world, [scene])
    return BatchedGraspEnv(GraspEnv(world, bank_q, bank_t, EnvConfig(impl=impl, warp_envs=2,
                                                                  **env_kw)))


@pytest.fixture(scope="session", params=BACKENDS)
def box_env(request):
    """The isolated 4 cm box, 2 envs, on each physics backend (warp awake: its sleeping run is
    test_grasp_physics's)."""
    return _box_env(request.param)


def _action(positions, view_q):
    from apeg_mjx.env import GraspAction

    n = len(positions)
    R = jnp.asarray(TOP_DOWN, jnp.float32)
    return GraspAction(pos=jnp.asarray(positions, jnp.float32), rot=jnp.stack([R] * n),
                       width=jnp.full((n,), 0.085), execute=jnp.ones(n, bool),
                       view_q=jnp.stack([jnp.asarray(view_q, jnp.float32)] * n))


def test_grasp_box_succeeds_empty_table_fails(box_env, view_q):
    from apeg_mjx.env import FAILURE, SUCCESS

    state = box_env.reset(jax.random.split(jax.random.PRNGKey(0), 2))
    out = box_env.step(state, _action([[0.05, 0.0, 0.025], [0.2, 0.15, 0.025]], view_q))
    assert out.info["outcome"].tolist() == [SUCCESS, FAILURE]
    assert out.reward.tolist() == [10.0, -1.0]
    # A step gives back the types it was given (weak types included), so a loop that feeds
    # its output to the next step compiles once.
    def types(s):
        return [(jax.tree_util.keystr(p), x.shape, x.dtype, x.aval.weak_type)
                for p, x in jax.tree_util.tree_flatten_with_path(s)[0]]
    assert types(out) == types(state)
    assert out.info["grasped"].tolist() == [0, -1]
    # The grasped object left the scene; the other env's box lies where it was.
    assert out.info["removed"].tolist() == [[True], [False]]
    qpos = np.asarray(out.data.qpos)
    assert qpos[0, 0] > 4.0 and np.allclose(qpos[1, :3], [0.05, 0.0, 0.02], atol=0.005)
    assert np.all(np.asarray(out.info["motion_time"]) > 0)
    # The camera is at the next view and sees the box in env 1 only.
    seg = np.asarray(out.obs.seg)
    assert not np.any(seg[0] == 0) and np.any(seg[1] == 0)


# not on warp: its env state is the compact one already, as c's (run here)
@pytest.mark.parametrize("box_env", BACKENDS[:2], indirect=True)
def test_a_state_cut_to_its_physics_inputs_steps_the_same(box_env, view_q):
    """What eval's partial file keeps (``compact_state``): expanded on a template state whose
    other Data fields are stale (a fresh reset's), the next grasp step gives the same state,
    bit for bit, as the whole state did."""
    from apeg_mjx.env import compact_state, expand_state

    keys = jax.random.split(jax.random.PRNGKey(2), 2)
    state = box_env.step(box_env.reset(keys),
                         _action([[0.2, 0.15, 0.025], [0.05, 0.0, 0.025]], view_q))
    small = compact_state(state)
    if box_env.env.impl == "jax":  # the c backend's state holds only its inputs already
        assert sum(x.size for x in jax.tree_util.tree_leaves(small.data)) < 0.2 * sum(
            x.size for x in jax.tree_util.tree_leaves(state.data))
    again = expand_state(small, box_env.reset(keys))
    act = _action([[0.05, 0.0, 0.025], [0.2, 0.15, 0.025]], view_q)
    a, b = box_env.step(state, act), box_env.step(again, act)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_unreachable_grasp_is_infeasible_and_nan_resets_only_its_env(box_env, view_q):
    from apeg_mjx.env import INFEASIBLE

    state = box_env.reset(jax.random.split(jax.random.PRNGKey(1), 2))
    qvel = state.data.qvel.at[1, 0].set(jnp.nan)
    state = state.replace(data=state.data.replace(qvel=qvel))
    out = box_env.step(state, _action([[1.6, 0.0, 0.025], [0.05, 0.0, 0.025]], view_q))
    assert int(out.info["outcome"][0]) == INFEASIBLE and float(out.reward[0]) == -2.0
    assert out.metrics["nonfinite"].tolist() == [0, 1]
    assert bool(jnp.all(jnp.isfinite(out.data.qpos))) and bool(jnp.all(jnp.isfinite(out.data.qvel)))
    # Env 0 keeps its box in place (an infeasible grasp is not executed); env 1 was reset.
    qpos = np.asarray(out.data.qpos)
    assert np.allclose(qpos[0, :3], [0.05, 0.0, 0.02], atol=0.005)
    assert np.allclose(qpos[1, :3], [0.05, 0.0, 0.02], atol=0.005)
    assert bool(out.done[1]) and not bool(out.done[0])


@pytest.mark.parametrize("box_env", ["c"], indirect=True)
def test_a_diverged_but_finite_simulation_resets_only_its_env(box_env, view_q):
    """A box thrown at 2e10 m/s stays finite (float32) over the grasp, but MuJoCo warns of a bad
    qvel (above mjMAXVAL) at once: that env is reset and counted, the other grasps as usual."""
    from apeg_mjx.env import SUCCESS

    state = box_env.reset(jax.random.split(jax.random.PRNGKey(1), 2))
    vx = int(box_env.env.object_vadr[0])
    state = state.replace(data=state.data.replace(qvel=state.data.qvel.at[1, vx].set(2e10)))
    out = box_env.step(state, _action([[0.05, 0.0, 0.025], [0.05, 0.0, 0.025]], view_q))
    assert out.metrics["nonfinite"].tolist() == [0, 1]
    assert int(out.info["outcome"][0]) == SUCCESS and bool(out.done[1])
    qpos = np.asarray(out.data.qpos)
    assert np.all(np.abs(qpos) < 10.0)  # env 1 back at its scene's start, box on the table
    assert np.allclose(qpos[1, :3], [0.05, 0.0, 0.02], atol=0.005)


def test_the_release_waits_until_the_scene_is_at_rest():
    """After the release piece, the env keeps simulating a release-long piece at a time while
    an object moves faster than ``settle_speed``, up to ``settle_seconds``: a box thrown up at
    4 m/s (in the air about 0.82 s) ends at rest after the first piece end that finds it so,
    a box at rest gets the release alone, and an inactive env is left as it was (c backend)."""
    from apeg_mjx.env import EnvConfig

    release = EnvConfig().release_seconds
    batched = _box_env("c", settle_seconds=4 * release)
    env = batched.env
    state = batched.reset(jax.random.split(jax.random.PRNGKey(0), 2))
    vz = int(env.object_vadr[0]) + 2
    data = state.data.replace(qvel=state.data.qvel.at[0, vz].set(4.0))
    q_arm = data.qpos[:, env.arm_qadr]

    def release_of(active):
        return jax.jit(jax.vmap(env._release))(data, q_arm, jnp.asarray(active))

    out = release_of([True, True])
    speed = np.asarray(jax.vmap(env.fastest_object_speed)(out))
    pieces = np.asarray(out.time - data.time) / release
    np.testing.assert_allclose(pieces, np.round(pieces), atol=1e-6)
    assert int(round(pieces[1])) == 1 and speed[1] <= env.cfg.settle_speed
    assert 3 <= int(round(pieces[0])) < 5 and speed[0] <= env.cfg.settle_speed
    # one piece short of that, the box was still moving
    short = _box_env("c", settle_seconds=(round(pieces[0]) - 2) * release).env
    before = jax.jit(jax.vmap(short._release))(data, q_arm, jnp.ones(2, bool))
    assert float(short.fastest_object_speed(jax.tree_util.tree_map(lambda x: x[0], before))) \
        > env.cfg.settle_speed
    idle = release_of([False, False])
    for x, y in zip(jax.tree_util.tree_leaves(idle), jax.tree_util.tree_leaves(data)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_scene_bank_holds_arrangements_of_one_object_set():
    from apeg_mjx.env import scene_bank
    from apeg_mjx.scene_gen.scene import SceneConfig, SceneGenerationError, generate_scene

    names = ("banana", "mug_red", "apple_green", "block_blue", "marker_black")
    scenes = [generate_scene(SceneConfig(seed=s, settle_seconds=0.5), object_names=names)
              for s in (0, 1, 2)]
    assert all(sc.object_names == names for sc in scenes)
    assert not np.allclose(scenes[0].poses, scenes[1].poses)
    assert len({sc.keyword for sc in scenes}) >= 2  # instructions differ too
    world = build_world(scenes[0])
    qpos, targets = scene_bank(world, scenes)
    assert qpos.shape == (3, world.model.nq) and targets.shape == (3, len(names))
    for k, sc in enumerate(scenes):
        assert targets[k].tolist() == [i in sc.target_ids for i in range(len(names))]
        np.testing.assert_array_equal(qpos[k, world.object_qadr[0]:world.object_qadr[0] + 7],
                                      sc.poses[0])
    other = generate_scene(SceneConfig(objects=5, seed=3, settle_seconds=0.5))
    with pytest.raises(ValueError, match="new World"):
        scene_bank(world, [other])
    with pytest.raises(SceneGenerationError, match="names no object of the fixed set"):
        generate_scene(SceneConfig(instruction="Give me the hammer"), object_names=names)


def test_whole_workspace_is_reachable_top_down(mink_ik, view_q):
    """Top-down grasps at the corners, edge centres and centre of the 40 x 40 cm workspace."""
    for x in (-0.2, 0.0, 0.2):
        for y in (-0.2, 0.0, 0.2):
            for z in (0.02, 0.15):
                for yaw in (0.0, np.pi / 2):
                    c, s = np.cos(yaw), np.sin(yaw)
                    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ TOP_DOWN
                    seed = np.asarray(view_q) + np.array([0, 0, 0, 0, 0, yaw])
                    res = mink_ik.solve(robot.PINCH_SITE, [x, y, z], R, seed,
                                        extra_seeds=[view_q, robot.HOME_Q])
                    assert res.ok, (x, y, z, yaw, res.pos_err, res.rot_err)



def test_a_simulation_mujoco_raises_in_resets_only_its_env(view_q, monkeypatch):
    """C backend (MJX raises no such errors): when MuJoCo raises in one simulation of a batch
    step (``SimulationError``, e.g. an exploding pile overflowing its arena), that env goes
    back diverged and restarts its scene alone, counted as non-finite; the other env's grasp
    completes."""
    from mujoco.batch import Batch, SimulationError

    from apeg_mjx.env import SUCCESS

    real_step, calls = Batch.step, []

    def step(self, ids=None, *a, **kw):
        calls.append(1)
        if len(calls) == 20:  # inside the first grasp's simulated approach
            real_step(self, ids[ids != 1], *a, **kw)  # the other sims run; sim 1 keeps its state
            raise SimulationError(np.array([1]), "injected: stack overflow", len(ids))
        return real_step(self, ids, *a, **kw)

    monkeypatch.setattr(Batch, "step", step)
    box_env = _box_env("c")
    state = box_env.reset(jax.random.split(jax.random.PRNGKey(3), 2))
    out = box_env.step(state, _action([[0.05, 0.0, 0.025], [0.05, 0.0, 0.025]], view_q))
    assert len(calls) > 20
    assert out.metrics["nonfinite"].tolist() == [0, 1]
    assert int(out.info["outcome"][0]) == SUCCESS and bool(out.done[1])
    assert bool(jnp.all(jnp.isfinite(out.data.qpos)))
    np.testing.assert_allclose(np.asarray(out.data.qpos)[1, :3], [0.05, 0.0, 0.02], atol=0.005)


def test_warp_is_offered_only_where_warp_lang_imports():
    """Without warp-lang (blocked here in a fresh interpreter) the backend list leaves warp out,
    and asking for it is an error that says what to install; c and jax are unaffected."""
    import subprocess
    import sys

    code = ("import sys; sys.modules['warp'] = None\n"
            "from apeg_mjx.physics import IMPLS\n"
            "from apeg_mjx.env import EnvConfig\n"
            "print(','.join(IMPLS)); EnvConfig(impl='c'); EnvConfig(impl='jax')\n"
            "try:\n    EnvConfig(impl='warp')\nexcept ValueError as e:\n    print(e)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    impls, error = r.stdout.strip().splitlines()
    assert impls == "auto,c,jax"
    assert "EnvConfig.impl='warp' needs the warp-lang package" in error
