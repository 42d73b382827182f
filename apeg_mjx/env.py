"""The batched grasp environment: reset / step on a flax.struct State, vmapped over envs.

One env step is one grasp-observe cycle: execute a 6-DoF grasp, then move the camera to the
chosen view and observe. Style of mujoco_playground / brax: ``reset(rng) -> State``,
``reset_to(rng, k)`` (arrangement k of the bank) and ``step(state, action) -> State`` are pure
and jittable for one env; ``BatchedGraspEnv`` vmaps them; ``mj_model`` is the MuJoCo model and
``sim_dt`` the physics step (s). The physics runs on the backend ``EnvConfig.impl`` names
(``apeg_mjx.physics``: MuJoCo C on host threads, or MJX), with the same meaning on each.

Grasp execution (documented simplification): moves between poses far apart (view -> the
episode's start joints -> pre-grasp with ``via_start``, lift -> next view) are kinematic: the
arm is placed at the target joints, with the straight joint-space path checked for collisions
at ``collision_checks`` waypoints. The approach (10 cm
along the gripper axis), closing, lift (20 cm up), hold and release (the gripper opens, what it
let go of settles) are simulated: the arm is driven
kinematically (its joint positions and velocities prescribed every physics step along the
straight joint path; heavy armature keeps the engine's arm motion equal to the prescribed one,
see ``assets/ur5e_robotiq``), the gripper by its own actuator and linkage, and the objects by
contact physics, which decide the outcome. Outcomes:

- ``SUCCESS``: an object rose at least ``lift_success`` (10 cm) above where it lay and is still
  up after the hold, with both pads touching the scene (it is pinched, not riding on the
  fingers); it then leaves the scene (parked far away on the table plane);
- ``FAILURE``: nothing was lifted;
- ``INFEASIBLE``: an IK failure, or during the motion an arm link (not the fingers) touched
  anything, or any robot geom touched the table. (The paper checks the final pose only.)
- ``NO_GRASP``: the action carried no grasp (``execute`` false: the grasp module had no
  candidate); the arm only moves to the next view. Reward -1, like a failed grasp: a lost cycle.

A non-finite physics state marks that env failed and resets it (``metrics['nonfinite']``).
Motion time is the joint-space distance over the UR5e's speed limits, summed over the segments.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from apeg_mjx.assets import ur5e_robotiq as robot
from apeg_mjx.camera import add_depth_noise
from apeg_mjx.config import check_choice, check_range, field
from apeg_mjx.ik import make_jax_ik
from apeg_mjx.physics import IMPLS, check_impl
from apeg_mjx.world import World, initial_qpos

SUCCESS, FAILURE, INFEASIBLE, NO_GRASP = 0, 1, 2, 3
OUTCOME_NAMES = ("success", "failure", "infeasible", "no_grasp")
GRIPPER_OPEN, GRIPPER_CLOSED = 0.0, 255.0  # 2F-85 actuator control range

GRASP_PHASES = ("approach", "close", "lift", "hold")  # simulated, in this order
MOTION_PROFILES = ("min_jerk", "linear")
PARK_XY = (5.0, 5.0)  # m: removed objects rest on the table plane far from everything


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Grasp-execution settings (seconds of simulated time, metres)."""

    impl: str = field("auto", "physics backend: c (MuJoCo C on host threads), jax (MJX), "
                      "warp (MJX-Warp, needs warp-lang), auto (c; see physics.AUTO_IMPL)",
                      choices=IMPLS)
    threads: int = field(0, "CPU threads of the c backend (0 = all cores)")
    sim_dt: float = field(0.0, "physics timestep, s; 0 = the backend's (c 0.003, jax 0.002: "
                          "physics.DEFAULT_SIM_DT)")
    approach_distance: float = field(0.10, "pre-grasp offset along the gripper axis, m")
    lift_height: float = field(0.20, "lift after closing, m (a long object pinched off its "
                               "centre must pivot clear of the table)")
    lift_success: float = field(0.10, "an object this much above its start is lifted, m")
    approach_seconds: float = field(0.15, "simulated approach time")
    close_seconds: float = field(0.30, "simulated closing time")
    lift_seconds: float = field(0.35, "simulated lift time")
    hold_seconds: float = field(0.10, "simulated hold time after the lift")
    release_seconds: float = field(0.30, "simulated time after the gripper opens (arm at the "
                                   "lift pose), so that what it released or disturbed comes "
                                   "to rest before the next image")
    settle_seconds: float = field(0.6, "most simulated time added after the release, a "
                                  "release-long piece at a time while an object still moves "
                                  "faster than settle_speed, so that the camera looks at a "
                                  "pile at rest (0 = none)")
    settle_speed: float = field(0.01, "speed under which an object is at rest, m/s")
    noslip_iterations: int = field(3, "iterations of MuJoCo's no-slip solver from the closing "
                                   "on (c and warp; MJX-JAX has none): a pinched object does not "
                                   "creep out of the soft pad contacts")
    motion_profile: str = field("min_jerk", "path timing of the simulated approach and lift: "
                                "min_jerk (starts and stops at rest) or linear (constant "
                                "speed, a step in velocity at each end)",
                                choices=MOTION_PROFILES)
    collision_checks: int = field(8, "waypoints checked on each kinematic move")
    collision_depth: float = field(0.002, "penetration that counts as a collision, m")
    via_start: bool = field(True, "reach each grasp from the episode's start joints (the IK "
                            "seed, and a via point of the move from the view): fewer "
                            "infeasible picks from low views")
    warp_envs: int = field(64, "most envs one call steps (warp: sizes MJX-Warp's contact "
                           "arena, which all envs of a call share: 256 contacts an env; train "
                           "and eval set it to their batch)")
    warp_constraints: int = field(2048, "constraint rows per env (warp: MJX-Warp's njmax)")
    sleep: bool = field(False, "island sleeping (mjENBL_SLEEP; c, or warp on a CUDA device): a "
                        "tree at rest stops being integrated until touched; every tree starts "
                        "each simulation awake (c: one MjData per env, 43 MB at 30 objects)")
    sleep_tolerance: float = field(1e-3, "speed under which a tree falls asleep (with --sleep; "
                                   "MuJoCo's opt.sleep_tolerance)")
    render_chunks: int = field(8, "pixel blocks a depth image is cast in, one after another "
                               "(the same image; MJX backends): more blocks, less memory")

    def __post_init__(self):
        check_impl("EnvConfig.impl", self.impl)
        check_range("EnvConfig.threads", self.threads, 0, 4096)
        if self.sim_dt:
            check_range("EnvConfig.sim_dt", self.sim_dt, 0.0005, 0.01)
        check_range("EnvConfig.approach_distance", self.approach_distance, 0.0, 0.3)
        check_range("EnvConfig.lift_height", self.lift_height, 0.0, 0.5)
        check_range("EnvConfig.lift_success", self.lift_success, 0.0, self.lift_height)
        for name in ("approach_seconds", "close_seconds", "lift_seconds", "hold_seconds",
                     "release_seconds"):
            check_range(f"EnvConfig.{name}", getattr(self, name), 0.01, 5.0)
        check_range("EnvConfig.settle_seconds", self.settle_seconds, 0.0, 5.0)
        check_range("EnvConfig.settle_speed", self.settle_speed, 1e-4, 1.0)
        check_choice("EnvConfig.motion_profile", self.motion_profile, MOTION_PROFILES)
        check_range("EnvConfig.noslip_iterations", self.noslip_iterations, 0, 100)
        check_range("EnvConfig.collision_checks", self.collision_checks, 1, 64)
        check_range("EnvConfig.render_chunks", self.render_chunks, 1, 4096)
        check_range("EnvConfig.warp_envs", self.warp_envs, 1, 1 << 20)
        check_range("EnvConfig.warp_constraints", self.warp_constraints, 1, 1 << 20)
        check_range("EnvConfig.sleep_tolerance", self.sleep_tolerance, 1e-8, 1.0)
        if self.sleep and self.impl == "jax":
            raise ValueError("EnvConfig.sleep needs impl='c' or 'warp', not 'jax': MJX-JAX "
                             "steps every tree")
        if self.sleep and self.impl == "warp" and jax.default_backend() == "cpu":
            raise ValueError("EnvConfig.sleep needs a CUDA device: on MJX-Warp's CPU kernels "
                             "island sleeping is not reproducible run to run (a whole call's "
                             "grasps fail in some runs); run warp awake or use impl='c'")


@struct.dataclass
class Observation:
    depth: jax.Array  # (H, W) float32, m, 0 = no data
    seg: jax.Array  # (H, W) int32, object index, -1 = table / none
    cam_pos: jax.Array  # (3,) world, m
    cam_mat: jax.Array  # (3, 3) camera-to-world rotation (camera looks along -z)


@struct.dataclass
class GraspAction:
    """A grasp at the pinch point and the view to move to afterwards (world frame).

    ``rot`` columns: gripper x, closing direction (y), approach direction (z).
    """

    pos: jax.Array  # (3,) m
    rot: jax.Array  # (3, 3)
    width: jax.Array  # () m, object width across the fingers (<= 0.085); the fingers open fully
    view_q: jax.Array  # (6,) arm joints of the next view, rad
    execute: jax.Array  # () bool: False = no grasp this cycle, only the view move


@struct.dataclass
class State:
    data: object  # mjx.Data
    obs: Observation
    reward: jax.Array
    done: jax.Array
    metrics: dict
    info: dict


def make_physics(world, impl: str, collision_checks: int, collision_depth: float,
                 threads: int = 0, sim_dt: float = 0.0, noslip_iterations: int = 0,
                 warp_envs: int = 64, warp_constraints: int = 2048, sleep_tolerance: float = 0.0):
    """The backend ``impl`` ("auto", "c", "jax", "warp") for ``world``, stepping ``sim_dt``
    seconds (0: the backend's ``DEFAULT_SIM_DT``); ``noslip_iterations`` of MuJoCo's no-slip
    solver where a simulation asks for it (``c`` and ``warp``: MJX-JAX has none); for MJX-Warp
    the most envs one call steps and the constraint rows per env; where ``sleep_tolerance`` is
    above 0, island sleeping at that tolerance (``c``, ``warp``)."""
    from apeg_mjx.physics import DEFAULT_SIM_DT, CPhysics, MjxPhysics, resolve_impl

    impl = resolve_impl(impl)
    dt = sim_dt or DEFAULT_SIM_DT[impl]
    if impl == "c":
        return CPhysics(world, collision_checks, collision_depth, dt, threads, noslip_iterations,
                        sleep_tolerance)
    if impl == "warp":
        from apeg_mjx.physics_warp import WarpPhysics

        return WarpPhysics(world, collision_checks, collision_depth, dt, warp_envs,
                           warp_constraints, sleep_tolerance, noslip_iterations)
    return MjxPhysics(world, collision_checks, collision_depth, dt)


class GraspEnv:
    """One env over a ``World`` and a bank of scene arrangements of the same objects."""

    def __init__(self, world: World, bank_qpos: np.ndarray, bank_targets: np.ndarray,
                 cfg: EnvConfig = EnvConfig()):
        if bank_qpos.ndim != 2 or bank_qpos.shape[1] != world.model.nq:
            raise ValueError(f"bank_qpos has shape {bank_qpos.shape}, expected "
                             f"(B, {world.model.nq})")
        if bank_targets.shape != (bank_qpos.shape[0], world.num_objects):
            raise ValueError(f"bank_targets has shape {bank_targets.shape}, expected "
                             f"({bank_qpos.shape[0]}, {world.num_objects})")
        self.world, self.cfg = world, cfg
        m = world.model
        self.physics = make_physics(world, cfg.impl, cfg.collision_checks, cfg.collision_depth,
                                    cfg.threads, cfg.sim_dt, cfg.noslip_iterations,
                                    cfg.warp_envs, cfg.warp_constraints,
                                    cfg.sleep_tolerance if cfg.sleep else 0.0)
        self.impl = self.physics.impl
        self.mj_model = m
        self.bank_qpos = jnp.asarray(bank_qpos, jnp.float32)
        self.bank_targets = jnp.asarray(bank_targets, bool)
        self.ik = make_jax_ik(world.camera, robot.PINCH_SITE)
        self.sim_dt = self.dt = self.physics.dt
        self.finger_act = self.physics.finger_act
        self.arm_act = jnp.asarray(self.physics.arm_act)
        self.object_qadr = jnp.asarray(world.object_qadr)
        self.object_vadr = jnp.asarray(world.object_vadr)
        self.arm_qadr = jnp.asarray(world.arm_qadr)
        self.arm_vadr = jnp.asarray(world.arm_vadr)
        self.home_q = jnp.asarray(robot.HOME_Q, jnp.float32)
        # The helpers that every program calls, several times each, are jitted once here: a
        # nested jit is traced once per argument shapes (under vmap, the unbatched ones) and the
        # trace is reused, where a plain call re-traces MJX every time.
        forward = self.physics.forward
        self.forward = jax.jit(lambda d: _depending_on(forward(d), d.qpos))
        self.observe = jax.jit(self.observe, static_argnames="chunks")
        self.ik = jax.jit(self.ik)
        self.reset_to = jax.jit(self._reset_to)
        self._kinematic_move = jax.jit(self.physics.kinematic_move, static_argnames="check")

    # --- observation ------------------------------------------------------------------------

    def observe(self, data, rng=None, chunks: int | None = None) -> Observation:
        """The wrist camera's noisy (with ``rng``) depth and segmentation at ``data``'s arm pose,
        cast in ``chunks`` pixel blocks (default ``EnvConfig.render_chunks``; MJX only)."""
        w = self.world
        depth, seg, pos, mat = self.physics.render(data, chunks or self.cfg.render_chunks)
        if rng is not None and (w.camera.noise_a > 0 or w.camera.noise_b > 0):
            depth = add_depth_noise(rng, depth, w.camera.noise_a, w.camera.noise_b)
        return Observation(depth, seg, pos, mat)

    # --- reset ------------------------------------------------------------------------------

    def reset(self, rng) -> State:
        rng, pick = jax.random.split(rng)
        k = jax.random.randint(pick, (), 0, self.bank_qpos.shape[0])
        return self.reset_to(rng, k)

    def _scene_data(self, k):
        """Physics state of arrangement ``k`` of the bank, at rest."""
        q = self.bank_qpos[k]
        data = _depending_on(self.physics.data0, k)
        data = data.replace(qpos=q, ctrl=data.ctrl.at[self.arm_act].set(q[self.arm_qadr]))
        return self.forward(data)

    def _reset_to(self, rng, k) -> State:
        """A fresh episode on arrangement ``k`` of the bank (the first observation is noisy
        like every later one). Public as ``reset_to``: jitted, vmap it over envs."""
        data = self._scene_data(k)
        rng, obs_rng = jax.random.split(rng)
        n = self.world.num_objects
        info = {"rng": rng, "scene": k, "targets": self.bank_targets[k],
                "removed": jnp.zeros(n, bool), "grasps": jnp.zeros((), jnp.int32),
                "outcome": jnp.full((), -1, jnp.int32), "grasped": jnp.full((), -1, jnp.int32),
                "motion_time": jnp.zeros(())}
        metrics = {"nonfinite": jnp.zeros((), jnp.int32), "success": jnp.zeros(()),
                   "target_success": jnp.zeros(())}
        return State(data, self.observe(data, obs_rng), jnp.zeros(()), jnp.zeros((), bool),
                     metrics, info)

    # --- motion helpers ---------------------------------------------------------------------

    def _simulate(self, data, waypoints, phases, active=None, noslip_phase=None):
        """Drive the arm through joint ``waypoints`` (K+1, 6) in ``phases`` of (seconds, gripper).

        Phase k moves along the straight joint path from waypoint k to k+1 with the gripper
        control given, timed by ``motion_profile`` (min_jerk: the fraction of the path done
        is 10u^3 - 15u^4 + 6u^5 at time fraction u, so the arm starts and stops at rest and a
        pinched object is not jerked out of the pads); every physics step starts at the path's
        point and moves at the velocity reaching the next one (the engine integrates the same
        motion: ARM_ARMATURE). Returns the data, whether the robot hit the scene (arm links,
        or the table) on the way, and whether both pads touch the scene at the end (``held``).
        ``active`` false: the result will be discarded (the C backend then skips the
        simulation). From phase ``noslip_phase`` on the no-slip solver runs (``c``, ``warp``).
        """
        counts = [self.steps_of(sec) for sec, _ in phases]
        seg = np.concatenate([np.full(c, k) for k, c in enumerate(counts)])
        alpha = np.concatenate([(np.arange(c) + 1) / c for c in counts])
        if self.cfg.motion_profile == "min_jerk":
            alpha = alpha ** 3 * (10.0 - 15.0 * alpha + 6.0 * alpha ** 2)
        grip = jnp.concatenate([jnp.full(c, g, jnp.float32) for c, (_, g) in zip(counts, phases)])
        targets = waypoints[seg] + alpha[:, None] * (waypoints[seg + 1] - waypoints[seg])
        starts = jnp.concatenate([waypoints[:1], targets[:-1]])
        noslip_from = None if noslip_phase is None else int(sum(counts[:noslip_phase]))
        data, hit, held = self.physics.simulate(data, starts, targets, grip, active,
                                                noslip_from)
        data = data.replace(qpos=data.qpos.at[self.arm_qadr].set(waypoints[-1]),
                            qvel=data.qvel.at[self.arm_vadr].set(0.0))
        return data, hit, held

    def fastest_object_speed(self, data) -> jax.Array:
        """The fastest object's linear speed, m/s (its free joint's, world frame)."""
        v = data.qvel[self.object_vadr[:, None] + jnp.arange(3)]
        return jnp.max(jnp.linalg.norm(v, axis=-1))

    def _release(self, data, q_arm, active):
        """The gripper open and the arm held at ``q_arm`` for ``release_seconds``, then for up
        to ``settle_seconds`` more, a release-long piece at a time, while an object still moves
        faster than ``settle_speed`` (only where ``active``): a pile disturbed by a grasp keeps
        sliding after the release, and candidates planned on an image of it are stale by the
        time the arm gets there. One piece's program serves every piece (one compile); a
        batch stops simulating once none of its envs moves."""
        cfg = self.cfg
        pieces = 1 + int(round(cfg.settle_seconds / cfg.release_seconds))

        def runs(i, d):
            moving = self.fastest_object_speed(d) > cfg.settle_speed
            return active & (i < pieces) & ((i == 0) | moving)

        def piece(carry):
            i, d = carry
            run = runs(i, d)
            nxt, _, _ = self._simulate(d, jnp.stack([q_arm, q_arm]),
                                       [(cfg.release_seconds, GRIPPER_OPEN)], active=run)
            return i + 1, jax.tree_util.tree_map(lambda a, b: jnp.where(run, a, b), nxt, d)

        # A while loop, not a fixed count: batched, it ends once no env is still moving.
        return jax.lax.while_loop(lambda c: runs(*c), piece, (jnp.int32(0), data))[1]

    def steps_of(self, seconds: float) -> int:
        """Physics steps of a simulated phase lasting ``seconds`` (at least one)."""
        return max(int(round(seconds / self.dt)), 1)

    def grasp_phase_steps(self) -> dict[str, int]:
        """Physics steps of each simulated grasp phase, in order (approach, close, lift, hold):
        where a trace of the grasp's simulation (``CPhysics.qpos_trace``) changes phase."""
        c = self.cfg
        return {name: self.steps_of(getattr(c, f"{name}_seconds")) for name in GRASP_PHASES}

    def motion_time(self, *qs) -> jax.Array:
        """Seconds to move through joint waypoints at the UR5e speed limits."""
        vmax = jnp.asarray(robot.JOINT_SPEED_LIMIT)
        return sum(jnp.max(jnp.abs(b - a) / vmax) for a, b in zip(qs[:-1], qs[1:]))

    # --- step -------------------------------------------------------------------------------

    def step(self, state: State, action: GraspAction) -> State:
        cfg = self.cfg
        data = state.data
        q_now = data.qpos[self.arm_qadr]
        # The episode's start joints (in the loop the highest view, above the table): seeded
        # from a low view the IK lands in arm configurations whose approach sweeps the scene
        # (experiments/infeasible_by_view.py).
        q_start = self.bank_qpos[state.info["scene"]][self.arm_qadr]
        q_seed = q_start if cfg.via_start else q_now
        approach = action.rot[:, 2]
        pre = action.pos - cfg.approach_distance * approach
        lift = action.pos + jnp.array([0.0, 0.0, cfg.lift_height])
        # One vmapped IK (one compile) for pre-grasp, grasp and lift, all from one seed.
        qs, oks, _, _ = jax.vmap(self.ik, in_axes=(None, 0, None))(
            q_seed, jnp.stack([pre, action.pos, lift]), action.rot)
        q_pre, q_grasp, q_lift = qs[0], qs[1], qs[2]
        reachable = jnp.all(oks)
        # The fingers open fully (to the 85 mm stroke, while the arm travels) for every
        # approach; the grasp width serves the candidate generator's stroke check.
        z0 = data.qpos[self.object_qadr + 2]
        if cfg.via_start:
            d, hit_up = self._kinematic_move(data, q_now, q_start)
            d, hit_down = self._kinematic_move(d, q_start, q_pre)
            hit_move = hit_up | hit_down
            route = (q_now, q_start, q_pre)
        else:
            d, hit_move = self._kinematic_move(data, q_now, q_pre)
            route = (q_now, q_pre)
        opening = GRIPPER_OPEN
        d = d.replace(ctrl=d.ctrl.at[self.finger_act].set(opening))
        execute = jnp.asarray(action.execute, bool)
        d, hit_sim, held = self._simulate(
            d, jnp.stack([q_pre, q_grasp, q_grasp, q_lift, q_lift]),
            [(cfg.approach_seconds, opening), (cfg.close_seconds, GRIPPER_CLOSED),
             (cfg.lift_seconds, GRIPPER_CLOSED), (cfg.hold_seconds, GRIPPER_CLOSED)],
            active=reachable & ~hit_move & execute, noslip_phase=1)
        rise = d.qpos[self.object_qadr + 2] - z0
        rise = jnp.where(state.info["removed"], -jnp.inf, rise)
        grasped = jnp.argmax(rise)
        # Lifted: risen and, after the hold, still between the pads (one riding on the fingers
        # or sliding down between them while the pads touch nothing is not held).
        lifted = (rise[grasped] >= cfg.lift_success) & held
        collided = hit_move | hit_sim
        feasible = reachable & ~collided & execute
        outcome = jnp.where(~execute, NO_GRASP, jnp.where(
            ~feasible, INFEASIBLE, jnp.where(lifted, SUCCESS, FAILURE)))
        # An infeasible (or absent) grasp leaves the scene as it was (no motion executed).
        d = jax.tree_util.tree_map(lambda a, b: jnp.where(feasible, a, b), d, data)
        # The grasped object leaves the scene; the gripper opens; the arm goes to the next view.
        success = outcome == SUCCESS
        park = jnp.array([PARK_XY[0] + 0.5 * grasped, PARK_XY[1], 0.1, 1.0, 0.0, 0.0, 0.0])
        qadr = self.object_qadr[grasped]
        new_obj = jnp.where(success, park, jax.lax.dynamic_slice(d.qpos, (qadr,), (7,)))
        qpos = jax.lax.dynamic_update_slice(d.qpos, new_obj, (qadr,))
        vadr = self.object_vadr[grasped]
        qvel = jnp.where(success, jax.lax.dynamic_update_slice(d.qvel, jnp.zeros(6), (vadr,)),
                         d.qvel)
        d = d.replace(qpos=qpos, qvel=qvel, ctrl=d.ctrl.at[self.finger_act].set(GRIPPER_OPEN))
        # The gripper opens above the scene and what it let go of (a failed grasp's object
        # held up, neighbours it disturbed) settles before the camera looks again, so that no
        # grasp is planned on an object in mid-air.
        d = self._release(d, q_lift, feasible)
        q_end = d.qpos[self.arm_qadr]
        d, _ = self._kinematic_move(d, q_end, action.view_q, check=False)
        # A non-finite (diverged) simulation: this env restarts its scene, counted.
        finite = jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
        d = jax.tree_util.tree_map(lambda a, b: jnp.where(finite, a, b), d,
                                   self._scene_data(state.info["scene"]))
        d = self.forward(d)
        outcome = jnp.where(finite, outcome, FAILURE)
        success = success & finite
        removed = jnp.where(finite, state.info["removed"], False) | (
            success & (jnp.arange(self.world.num_objects) == grasped))
        target_hit = success & state.info["targets"][grasped]
        motion = jnp.where(feasible, self.motion_time(*route, q_grasp, q_lift, action.view_q),
                           self.motion_time(q_now, action.view_q))
        rng, obs_rng = jax.random.split(state.info["rng"])
        info = {**state.info, "rng": rng, "removed": removed, "grasps": state.info["grasps"] + 1,
                "outcome": outcome.astype(jnp.int32),
                "grasped": jnp.where(success, grasped, -1).astype(jnp.int32),
                "motion_time": motion}
        # The paper's grasp reward (eq. 11): +10 a successful grasp, -1 a failed one, -2 an
        # infeasible motion. The task is done when a target was grasped.
        # float32 explicitly: from Python scalars alone jnp.where gives a weak type, and a state
        # whose reward is weak-typed after a step but not after reset made every jitted loop
        # over steps (the eval cycle) compile twice.
        reward = jnp.where(success, 10.0, jnp.where(outcome == INFEASIBLE, -2.0, -1.0)
                           ).astype(jnp.float32)
        metrics = {**state.metrics, "success": success.astype(jnp.float32),
                   "target_success": target_hit.astype(jnp.float32),
                   "nonfinite": state.metrics["nonfinite"] + (~finite).astype(jnp.int32)}
        return State(d, self.observe(d, obs_rng), reward, target_hit | ~finite, metrics, info)


# The fields of an mjx.Data that physics reads (MuJoCo's mjSTATE_FULLPHYSICS and the user
# inputs); every other field is recomputed from them by the next kinematics / forward / step.
DATA_INPUTS = ("time", "qpos", "qvel", "act", "history", "qacc_warmstart", "plugin_state", "ctrl",
               "qfrc_applied", "xfrc_applied", "eq_active", "mocap_pos", "mocap_quat",
               "userdata")


def compact_state(state: State) -> State:
    """``state`` with its mjx.Data cut to ``DATA_INPUTS`` (a dict): what a saved state needs.
    For eval's 300 moderate envs (20 objects) the whole Data is 1.73 GB, the inputs 0.98 MB
    (severe, 30 objects: 2.63 GB, 1.35 MB; sizes of ``mjx.make_data``): the contact and
    constraint arrays are nearly all of it."""
    return state.replace(data={k: getattr(state.data, k) for k in DATA_INPUTS
                               if hasattr(state.data, k)})


def expand_state(compact: State, template: State) -> State:
    """``compact_state``'s inverse on a ``template`` state of the same shapes: its Data with the
    saved inputs. The other fields keep the template's values until the next env step
    recomputes them: GraspEnv.step reads none of them first, so it steps such a state as it
    steps the whole one, bit for bit (tests/test_robot_env.py checks it)."""
    return compact.replace(data=template.data.replace(**compact.data))


def _depending_on(tree, x):
    """``tree`` unchanged, every leaf made to depend on the traced ``x``.

    Under a sharded jit an array computed from an input carries the input's abstract mesh in
    its type and one made from constants does not, so a fresh state (from the template) and a
    stepped one would be two argument types for the env's nested jits, each traced twice.
    """
    anchor = jnp.all(jnp.asarray(x) == jnp.asarray(x))  # either way the leaf is returned
    return jax.tree_util.tree_map(
        lambda a: jax.lax.select(jnp.broadcast_to(anchor, jnp.shape(a)), a, a), tree)


class BatchedGraspEnv:
    """vmap over envs of GraspEnv.reset / step, jitted once each."""

    def __init__(self, env: GraspEnv):
        self.env = env
        self.reset = jax.jit(jax.vmap(env.reset))
        self.step = jax.jit(jax.vmap(env.step))


def scene_bank(world: World, scenes) -> tuple[np.ndarray, np.ndarray]:
    """(qpos (B, nq), targets (B, N)) for scenes of the world's object list, arm at home."""
    qs, ts = [], []
    for sc in scenes:
        if sc.object_names != world.scene.object_names:
            raise ValueError("every scene of a bank must hold the world's objects in its order; "
                             "a new object set needs a new World (and a recompile)")
        qs.append(initial_qpos(dataclasses.replace(world, scene=sc)))
        t = np.zeros(world.num_objects, bool)
        t[list(sc.target_ids)] = True
        ts.append(t)
    return np.stack(qs), np.stack(ts)

