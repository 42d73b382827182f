"""Physics backends behind ``GraspEnv``: MJX inside jit, or MuJoCo C on host threads.

Every backend offers the same jittable operations on one env's physics state (vmap them over
envs), with the same meaning:

- ``data0``: the state template; ``forward(d)``: derived quantities at ``d``'s state;
- ``kinematic_move(d, q_from, q_to, check)``: the arm placed at ``q_to``, and whether the
  straight joint path hit the scene at ``collision_checks`` waypoints (``check``);
- ``simulate(d, starts, targets, grip, active, noslip_from)``: the kinematically driven arm (per
  physics step its joints start at ``starts[t]`` and move at the velocity that reaches
  ``targets[t]``), the gripper control ``grip[t]`` and contact physics for every object;
  returns the state, whether the robot hit the scene (an arm link touching anything, or any
  robot geom touching the table, deeper than ``collision_depth``) on any step, and whether at
  the last step both pads touch a scene geom (``held``: what is lifted is pinched, not riding
  on the gripper);
  ``noslip_from`` (a Python int, or None): from this step on MuJoCo's no-slip solver runs
  ``noslip_iterations`` (``c`` and ``warp``; MJX-JAX has no no-slip solver and ignores it);
- ``render(d)``: the wrist camera's depth (z-depth, m, 0 = no return) and segmentation (object
  index, -1 = table or none), camera position and camera-to-world rotation.

``c`` runs MuJoCo C through ``mujoco.batch.Batch`` (MuJoCo's own thread pool across
simulations, float64) behind ``jax.pure_callback``: the jitted programs stay whole, and only
the compact state (qpos, qvel, act, ctrl, warm start, time: float32) and the images cross
between device and host. The collision check reads contact sensors added to the C model (one
per arm link, one robot-table, one per pad), which MuJoCo evaluates in the same step as MJX's
contact list.
MuJoCo's automatic reset on a diverged state is disabled: a simulation whose bad-qpos, qvel or
qacc warnings rise during a grasp, or whose state turns non-finite (as MJX's do), fails, and
the env resets that one env. ``jax`` is ``MjxPhysics`` here; ``warp`` is
``physics_warp.WarpPhysics``; ``env.make_physics`` picks one.
"""

from __future__ import annotations

import copy
import functools
import importlib.util
import os
import threading
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from apeg_mjx.assets import ur5e_robotiq as robot
from apeg_mjx.contact_sensors import HOLD_DISTANCE, PAD_BODIES, sensor_collided, sensor_held

# "warp" is offered only where warp-lang imports (mujoco-mjx's "warp" extra).
IMPLS = ("auto", "c", "jax") + (("warp",) if importlib.util.find_spec("warp") else ())
# What ``impl="auto"`` picks, by JAX's default backend (experiments/bench_backends.py).
AUTO_IMPL = {"cpu": "c", "gpu": "c", "cuda": "c", "tpu": "jax"}
# Each backend's physics timestep (s) when ``EnvConfig.sim_dt`` is 0. The rule: the largest
# whose grasp outcomes agree with the 2 ms reference on at least 95 % of fixed clutter grasps
# (experiments/grasp_steps.py, experiments/README.md "Steps per grasp"): c and warp 3 ms, each
# against its own 2 ms run. MJX-JAX keeps the reference until measured the same way.
DEFAULT_SIM_DT = {"c": 0.003, "jax": 0.002, "warp": 0.003}


def check_impl(name: str, impl: str) -> None:
    """A ``ValueError`` naming ``name`` unless ``impl`` is a backend offered here."""
    if impl == "warp" and impl not in IMPLS:
        raise ValueError(f"{name}='warp' needs the warp-lang package (mujoco-mjx's 'warp' "
                         "extra), which is not installed here; use 'c' or 'jax'")
    if impl not in IMPLS:
        raise ValueError(f"{name}={impl!r} is not one of {IMPLS}")


def resolve_impl(impl: str) -> str:
    """The concrete backend for ``impl`` ("auto": by JAX's default device, ``AUTO_IMPL``)."""
    check_impl("EnvConfig.impl", impl)
    if impl == "auto":
        return AUTO_IMPL.get(jax.default_backend(), "c")
    return impl


def default_threads() -> int:
    """The CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def robot_geom_masks(m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bool masks (ngeom,) of a world model's geoms: the robot's, the arm links' (robot, not
    gripper) and the table's (world body): what counts as a collision."""
    robot_body = np.zeros(m.nbody, bool)
    robot_body[m.body(robot.PREFIX + "base").id:] = True  # the robot is attached last
    gripper_first = m.body(robot.GRIPPER + "base_mount").id
    robot_geom = robot_body[m.geom_bodyid]
    return robot_geom, robot_geom & (m.geom_bodyid < gripper_first), m.geom_bodyid == 0


def pad_geom_masks(m) -> np.ndarray:
    """Bool (2, ngeom): the left and the right pad's geoms."""
    return np.stack([m.geom_bodyid == m.body(b).id for b in PAD_BODIES])


@struct.dataclass
class CData:
    """One simulation's integration state for the C backend (float32 in JAX, float64 in C)."""

    time: jax.Array  # ()
    qpos: jax.Array  # (nq,)
    qvel: jax.Array  # (nv,)
    act: jax.Array  # (na,)
    ctrl: jax.Array  # (nu,)
    qacc_warmstart: jax.Array  # (nv,)


C_FIELDS = ("time", "qpos", "qvel", "act", "ctrl", "qacc_warmstart")
_W = mujoco.mjtWarning  # a diverged simulation: a bad qpos, qvel or qacc (mj_checkPos, ...)
DIVERGED_WARNINGS = [int(_W.mjWARN_BADQPOS), int(_W.mjWARN_BADQVEL), int(_W.mjWARN_BADQACC)]


class Physics:
    """What the backends share: the world, the robot's index arrays, the check settings."""

    def __init__(self, world, collision_checks: int, collision_depth: float, sim_dt: float,
                 noslip_iterations: int = 0):
        m = world.model
        self.world = world
        self.noslip_iterations = int(noslip_iterations)
        self.collision_checks, self.collision_depth = collision_checks, collision_depth
        self.dt = float(sim_dt)
        self.arm_qadr = np.asarray(world.arm_qadr)
        self.arm_vadr = np.asarray(world.arm_vadr)
        self.arm_act = np.asarray([m.actuator(robot.PREFIX + a).id for a in (
            "shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")])
        self.finger_act = m.actuator(robot.GRIPPER + "fingers_actuator").id

    def placed(self, data, q):
        """``data`` with the arm at joints ``q``, at rest, its position servos holding ``q``."""
        return data.replace(qpos=data.qpos.at[self.arm_qadr].set(q),
                            qvel=data.qvel.at[self.arm_vadr].set(0.0),
                            ctrl=data.ctrl.at[self.arm_act].set(q))

    def driven_steps(self, data, starts, targets, grip, hit_of, step=None):
        """``step`` (default ``self.step``) once per row of ``starts``, ``targets`` (T, 6) and
        ``grip`` (T,) with the arm driven as ``simulate`` says (jittable: MJX backends);
        returns the state and whether ``hit_of(state)`` was true after any step."""
        step = step or self.step

        def body(carry, x):
            d, hit = carry
            q_start, q_target, g = x
            d = d.replace(qpos=d.qpos.at[self.arm_qadr].set(q_start),
                          qvel=d.qvel.at[self.arm_vadr].set((q_target - q_start) / self.dt),
                          ctrl=d.ctrl.at[self.arm_act].set(q_target).at[self.finger_act].set(g))
            d = step(d)
            return (d, hit | hit_of(d)), None

        (data, hit), _ = jax.lax.scan(body, (data, jnp.array(False)), (starts, targets, grip))
        return data, hit

    def _alphas(self) -> np.ndarray:
        """Fractions of a straight joint path checked for collisions (the end included)."""
        return np.linspace(0.0, 1.0, self.collision_checks + 1)[1:]


class MjxPhysics(Physics):
    """MJX-JAX inside jit (``physics_warp.WarpPhysics`` is MJX-Warp)."""

    impl = "jax"

    def __init__(self, world, collision_checks: int, collision_depth: float, sim_dt: float):
        from mujoco import mjx

        from apeg_mjx.camera import pixel_rays

        super().__init__(world, collision_checks, collision_depth, sim_dt)
        if sim_dt == world.model.opt.timestep:
            self.mx = world.mx
        else:
            m = copy.copy(world.model)
            m.opt.timestep = sim_dt
            self.mx = mjx.put_model(m)
        self.data0 = mjx.make_data(self.mx)
        self.rays, self.z_per_m = pixel_rays(world.camera)
        self.robot_geom, self.arm_geom, self.table_geom = (
            jnp.asarray(g) for g in robot_geom_masks(world.model))
        self.pad_geom = jnp.asarray(pad_geom_masks(world.model))
        mx = self.mx
        # Nested jits: traced once per argument shapes and reused (a plain call re-traces MJX).
        self.forward = jax.jit(lambda d: mjx.forward(mx, d))
        self.step = jax.jit(lambda d: mjx.step(mx, d))  # one physics step (benchmarks time it)
        self._check = jax.jit(self._check)

    def _collides(self, data):
        c = data._impl.contact
        g1, g2 = c.geom[:, 0], c.geom[:, 1]
        deep = c.dist < -self.collision_depth
        robot_scene = self.robot_geom[g1] ^ self.robot_geom[g2]
        bad = self.arm_geom[g1] | self.arm_geom[g2] | self.table_geom[g1] | self.table_geom[g2]
        return jnp.any(deep & robot_scene & bad)

    def _held(self, data):
        c = data._impl.contact
        g1, g2 = c.geom[:, 0], c.geom[:, 1]
        near = c.dist < HOLD_DISTANCE
        pads = (self.pad_geom[:, g1] & ~self.robot_geom[g2]) | (
            self.pad_geom[:, g2] & ~self.robot_geom[g1])  # (2, ncon)
        return jnp.all(jnp.any(pads & near, axis=1))

    def _check(self, data, q):
        from mujoco import mjx

        d = mjx.kinematics(self.mx, data.replace(qpos=data.qpos.at[self.arm_qadr].set(q)))
        return self._collides(mjx.collision(self.mx, d))

    def kinematic_move(self, data, q_from, q_to, check: bool = True):
        hit = jnp.array(False)
        if check:
            alphas = jnp.asarray(self._alphas(), jnp.float32)
            qs = q_from + alphas[:, None] * (q_to - q_from)
            hit = jnp.any(jax.vmap(self._check, in_axes=(None, 0))(data, qs))
        return self.placed(data, q_to), hit

    def simulate(self, data, starts, targets, grip, active=None, noslip_from=None):
        # MJX-JAX has no no-slip solver: ``noslip_from`` changes nothing here.
        data, hit = self.driven_steps(data, starts, targets, grip, self._collides)
        return data, hit, self._held(data)

    def render(self, data, chunks: int = 1):
        from mujoco import mjx

        from apeg_mjx.camera import RAY_GEOMGROUP, render_depth

        w = self.world
        d = mjx.camlight(self.mx, mjx.kinematics(self.mx, data))
        pos, mat = d.cam_xpos[w.camera_id], d.cam_xmat[w.camera_id]
        depth, seg = render_depth(self.mx, d, pos, mat, self.rays, self.z_per_m, w.geom_object,
                                  RAY_GEOMGROUP, w.camera.near, w.camera.far,
                                  w.camera.resolution, chunks)
        return depth, seg, pos, mat


def compact_template(m: mujoco.MjModel) -> CData:
    """The compact state at ``m``'s reference configuration (float32, JAX)."""
    return CData(time=jnp.zeros((), jnp.float32), qpos=jnp.asarray(m.qpos0, jnp.float32),
                 qvel=jnp.zeros(m.nv, jnp.float32), act=jnp.zeros(m.na, jnp.float32),
                 ctrl=jnp.zeros(m.nu, jnp.float32),
                 qacc_warmstart=jnp.zeros(m.nv, jnp.float32))


def _lead(x: np.ndarray, ndim: int) -> tuple:
    return x.shape[:x.ndim - ndim]


class CPhysics(Physics):
    """MuJoCo C through ``mujoco.batch.Batch`` on ``threads`` host threads, behind
    ``jax.pure_callback`` (vmapped callers hand it the whole batch at once)."""

    impl = "c"

    def __init__(self, world, collision_checks: int, collision_depth: float, sim_dt: float,
                 threads: int = 0, noslip_iterations: int = 0, sleep_tolerance: float = 0.0):
        from apeg_mjx.camera import RAY_GEOMGROUP, pixel_rays

        super().__init__(world, collision_checks, collision_depth, sim_dt, noslip_iterations)
        self.threads = threads or default_threads()
        m = self.cmodel = copy.copy(world.c_model)
        m.opt.timestep = sim_dt
        # Island sleeping: MuJoCo keeps each simulation's sleep bookkeeping in its own MjData
        # (a persistent Batch); every call starts from a reset one, all trees awake, and a
        # tree at rest for MuJoCo's 10 steps sleeps until something touches it.
        self.sleep = sleep_tolerance > 0
        if self.sleep:
            m.opt.enableflags |= int(mujoco.mjtEnableBit.mjENBL_SLEEP)
            m.opt.sleep_tolerance = sleep_tolerance
        # The same model with MuJoCo's no-slip solver on: swapped in (``Batch.set_models``)
        # for the steps of a simulation from ``noslip_from`` on.
        self.noslip_model = copy.copy(m)
        self.noslip_model.opt.noslip_iterations = self.noslip_iterations
        self.data0 = compact_template(m)
        rays, self.z_per_m = pixel_rays(world.camera)
        self.rays = np.asarray(rays, np.float64)
        self.geomgroup = np.asarray(RAY_GEOMGROUP, np.uint8)
        self._batches: dict[int, object] = {}
        self._lock = threading.Lock()
        self.host_seconds = 0.0  # spent in MuJoCo C calls (and their copies), for benchmarks
        self.host_steps = 0  # simulation steps run (one per simulation and step), likewise
        # With sleeping, a list here gets per simulated step the trees awake of every simulation
        # of the call (experiments, tests), as WarpPhysics.awake_log.
        self.awake_log: list | None = None
        # Diagnostics (experiments/grasp_failures.py): a list here makes every simulate call
        # append (batch size, active sim ids (A,), qpos after each step (A, steps, nq) float64).
        self.qpos_trace: list | None = None
        self.forward = lambda d: d  # derived quantities are computed in C where needed

    # --- host side ---------------------------------------------------------------------------

    def batch(self, n: int):
        """The cached ``Batch`` of ``n`` simulations and its bound state views."""
        if n not in self._batches:
            from mujoco.batch import Batch

            b = Batch(self.cmodel, n, min(self.threads, n), persistent=self.sleep)
            views = {f: b.bind(f) for f in C_FIELDS}
            if self.sleep:
                views["tree_asleep"] = b.bind("tree_asleep")  # < 0: awake
            self._batches[n] = (b, views, b.bind("sensordata"), b.bind("cam_xpos"),
                                b.bind("cam_xmat"))
        return self._batches[n]

    def _load(self, fields: dict) -> tuple:
        """Writes a batch of states (leading dims flattened) into a Batch; returns it, its
        views, the leading shape and the count."""
        lead = _lead(fields["qpos"], 1)
        n = int(np.prod(lead))
        b = self.batch(n)
        if self.sleep:  # another state than the sleep bookkeeping's: every tree awake
            b[0].reset(stage=mujoco.mjtStage.mjSTAGE_NONE)
        for f in C_FIELDS:
            v = np.asarray(fields[f], np.float64).reshape((n,) + b[1][f].shape[1:])
            b[1][f][:] = v
        return b, lead, n

    def _save(self, views, lead) -> tuple:
        return tuple(np.asarray(views[f], np.float32).reshape(lead + views[f].shape[1:])
                     for f in C_FIELDS)

    def _collided(self, sensordata: np.ndarray) -> np.ndarray:
        return sensor_collided(sensordata, self.collision_depth, np)

    def _held(self, sensordata: np.ndarray) -> np.ndarray:
        return sensor_held(sensordata, np)

    def _host_move(self, *args):
        fields, (q_from, q_to) = dict(zip(C_FIELDS, args[:6])), args[6:]
        (b, views, sens, _, _), lead, n = self._load(fields)
        q_from, q_to = q_from.reshape(n, 6), q_to.reshape(n, 6)
        qpos = views["qpos"]
        q_end = qpos.copy()
        q_end[:, self.arm_qadr] = q_to
        hit = np.zeros(n, bool)
        for a in self._alphas():
            qpos[:, self.arm_qadr] = q_from + a * (q_to - q_from)
            b.forward(stage=mujoco.mjtStage.mjSTAGE_POS)  # contacts and their sensors
            hit |= self._collided(sens)
        qpos[:] = q_end
        views["qvel"][:, self.arm_vadr] = 0.0
        views["ctrl"][:, self.arm_act] = q_to
        return self._save(views, lead) + (hit.reshape(lead),)

    def _host_simulate(self, noslip_from, *args):
        from mujoco.batch import SimulationError

        fields = dict(zip(C_FIELDS, args[:6]))
        starts, targets, grip, active = args[6:]
        (b, views, sens, _, _), lead, n = self._load(fields)
        steps = starts.shape[-2]
        starts, targets = starts.reshape(n, steps, 6), targets.reshape(n, steps, 6)
        grip = grip.reshape(n, steps)
        traced = ids = np.flatnonzero(active.reshape(n))
        hit, held, failed = np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, bool)
        # Without MuJoCo's automatic reset a diverged state can stay finite (an object flung
        # 1e10 m away): a simulation whose divergence warnings rise fails, as a NaN one does.
        bad_before = b.warning[:, DIVERGED_WARNINGS, 1].sum(-1)
        qpos, qvel, ctrl = views["qpos"], views["qvel"], views["ctrl"]
        trace = None
        if self.qpos_trace is not None and len(ids):
            trace = np.empty((len(ids), steps, qpos.shape[1]))
        if noslip_from is None or not self.noslip_iterations:
            noslip_from = steps
        for t in range(steps):
            if not len(ids):
                break
            if t == noslip_from:
                b.set_models(self.noslip_model)
            qpos[np.ix_(ids, self.arm_qadr)] = starts[ids, t]
            qvel[np.ix_(ids, self.arm_vadr)] = (targets[ids, t] - starts[ids, t]) / self.dt
            ctrl[np.ix_(ids, self.arm_act)] = targets[ids, t]
            ctrl[ids, self.finger_act] = grip[ids, t]
            self.host_steps += len(ids)
            try:
                b.step(ids)
            except SimulationError as e:
                # MuJoCo gave up on these (an exploding contact pile overflowed its arena):
                # they kept their state and go back diverged (NaN), as a state that turned
                # non-finite does, so the env resets them alone; the others ran the step.
                failed[e.ids] = True
                ids = ids[~failed[ids]]
            diverged = b.warning[ids][:, DIVERGED_WARNINGS, 1].sum(-1) > bad_before[ids]
            failed[ids[diverged]] = True
            ids = ids[~diverged]
            hit[ids] |= self._collided(sens[ids])
            if self.awake_log is not None and self.sleep:
                self.awake_log.append((views["tree_asleep"] < 0).sum(-1))
            if trace is not None:
                trace[:, t] = qpos[traced]
        held[ids] = self._held(sens[ids])  # at the last step
        if noslip_from < steps:
            b.set_models(None)
        if trace is not None:
            self.qpos_trace.append((n, traced, trace))
        out = self._save(views, lead)
        if failed.any():
            qpos_out = out[C_FIELDS.index("qpos")]
            qpos_out.reshape(n, -1)[failed] = np.nan
        return out + (hit.reshape(lead), held.reshape(lead))

    def _host_render(self, *args):
        fields = dict(zip(C_FIELDS, args))
        (b, _, _, cam_xpos, cam_xmat), lead, n = self._load(fields)
        b.forward(stage=mujoco.mjtStage.mjSTAGE_POS)
        cam = self.world.camera_id
        pos = cam_xpos[:, cam].copy()
        mat = cam_xmat[:, cam].reshape(n, 3, 3).copy()
        dirs = np.einsum("rj,nij->nri", self.rays, mat)
        dist, gid = b.ray(pos[:, None, :], dirs, self.geomgroup)
        camera = self.world.camera
        depth = np.where(dist >= 0, dist * self.z_per_m, 0.0)
        depth = np.where((depth >= camera.near) & (depth <= camera.far), depth, 0.0)
        seg = np.where((depth > 0) & (gid >= 0), self.world.geom_object[np.maximum(gid, 0)], -1)
        res = (camera.resolution, camera.resolution)
        return (depth.reshape(lead + res).astype(np.float32),
                seg.reshape(lead + res).astype(np.int32),
                pos.reshape(lead + (3,)).astype(np.float32),
                mat.reshape(lead + (3, 3)).astype(np.float32))

    def _call(self, fn, out, *args):
        def locked(*a):
            with self._lock:
                t0 = time.perf_counter()
                out = fn(*(np.asarray(x) for x in a))
                self.host_seconds += time.perf_counter() - t0
                return out

        return jax.pure_callback(locked, out, *args, vmap_method="broadcast_all")

    # --- jittable side -----------------------------------------------------------------------

    def _state_spec(self):
        return tuple(jax.ShapeDtypeStruct(getattr(self.data0, f).shape, jnp.float32)
                     for f in C_FIELDS)

    def _args(self, data) -> tuple:
        return tuple(jnp.asarray(getattr(data, f), jnp.float32) for f in C_FIELDS)

    def kinematic_move(self, data, q_from, q_to, check: bool = True):
        if not check:
            return self.placed(data, q_to), jnp.array(False)
        out = self._state_spec() + (jax.ShapeDtypeStruct((), jnp.bool_),)
        res = self._call(self._host_move, out, *self._args(data),
                         jnp.asarray(q_from, jnp.float32), jnp.asarray(q_to, jnp.float32))
        return CData(*res[:6]), res[6]

    def simulate(self, data, starts, targets, grip, active=None, noslip_from=None):
        active = jnp.array(True) if active is None else jnp.asarray(active, bool)
        out = self._state_spec() + (jax.ShapeDtypeStruct((), jnp.bool_),) * 2
        host = functools.partial(self._host_simulate, noslip_from)
        res = self._call(host, out, *self._args(data),
                         jnp.asarray(starts, jnp.float32), jnp.asarray(targets, jnp.float32),
                         jnp.asarray(grip, jnp.float32), active)
        return CData(*res[:6]), res[6], res[7]

    def render(self, data, chunks: int = 1):
        r = self.world.camera.resolution
        out = (jax.ShapeDtypeStruct((r, r), jnp.float32), jax.ShapeDtypeStruct((r, r), jnp.int32),
               jax.ShapeDtypeStruct((3,), jnp.float32), jax.ShapeDtypeStruct((3, 3), jnp.float32))
        return self._call(self._host_render, out, *self._args(data))

