"""MJX-Warp behind ``GraspEnv``: MuJoCo Warp's kernels inside jit (``mujoco-mjx``'s
``impl="warp"``), offered where warp-lang imports.

The operations and their meaning are ``physics.Physics``'s. The env's state is the compact
``CData`` (as with ``c``): every physics call fills a Warp ``mjx.Data`` template with it and
reads it back, so that nothing outside this module sees Warp's data, whose contact arrays are
shared by all envs of a call (``naconmax`` slots) rather than batched per env. The collision
check and ``held`` read the contact sensors of the C model
(``contact_sensors.add_collision_sensors``, evaluated by Warp in the same step as its
contacts); the depth image casts MJX-JAX's ``ray`` over the geom poses that Warp computed.
"""

from __future__ import annotations

import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from apeg_mjx.contact_sensors import sensor_collided, sensor_held
from apeg_mjx.physics import C_FIELDS, CData, Physics, compact_template

# Contact slots per env in the arena all envs of a call share: a settled 20-30 object pile has
# 70-180 contacts (MuJoCo C, the packaged cases); Warp warns when a step overflows it.
CONTACTS_PER_ENV = 256
# Contacts a contact sensor weighs per world (Warp's ``Option.contact_sensor_maxmatch``; MuJoCo C
# weighs all). Warp's default, 64, overflowed in clutter grasps (thousands of warnings a
# benchmark on the H100 and on the CPU), dropping contacts from the deepest-contact and
# nearest-contact readings that the collision check and ``held`` use; a world's sensor cannot
# match more contacts than the world has.
CONTACT_SENSOR_MATCHES = CONTACTS_PER_ENV


def warp_model(m: mujoco.MjModel):
    """The MJX-Warp model of ``m``, its contact sensors weighing ``CONTACT_SENSOR_MATCHES``."""
    from mujoco import mjx

    mx = mjx.put_model(m, impl="warp")
    return mx.replace(opt=mx.opt.replace(_impl=mx.opt._impl.replace(
        contact_sensor_maxmatch=CONTACT_SENSOR_MATCHES)))


class WarpPhysics(Physics):
    """MJX-Warp on JAX's default device for calls of at most ``envs`` envs, ``constraints``
    constraint rows per env, and island sleeping where ``sleep_tolerance`` > 0.

    Sleeping: every tree starts each simulation awake (Warp refuses ``mjSLEEP_INIT``; the
    compact state carries no sleep state) and one at rest falls asleep after MuJoCo's 10
    steps; the arm, actuated, never sleeps. ``awake_log``: a list here gets, per simulated
    step, the number of awake trees of every env (``jax.debug.callback``; experiments)."""

    impl = "warp"

    def __init__(self, world, collision_checks: int, collision_depth: float, sim_dt: float,
                 envs: int, constraints: int, sleep_tolerance: float = 0.0,
                 noslip_iterations: int = 0):
        from mujoco import mjx

        from apeg_mjx.camera import pixel_rays

        super().__init__(world, collision_checks, collision_depth, sim_dt, noslip_iterations)
        m = self.cmodel = copy.copy(world.c_model)
        m.opt.timestep = sim_dt
        # Warp never resets a diverged world itself, and refuses the flag that says so
        m.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
        if sleep_tolerance > 0:
            m.opt.enableflags |= int(mujoco.mjtEnableBit.mjENBL_SLEEP)
            m.opt.sleep_tolerance = sleep_tolerance
        self.awake_log: list | None = None
        self.mx = warp_model(m)
        self.full0 = mjx.make_data(m, impl="warp", naconmax=CONTACTS_PER_ENV * int(envs),
                                   njmax=int(constraints))
        self.data0 = compact_template(m)
        self.ray_data0 = mjx.make_data(world.mx)  # MJX-JAX data: mjx.ray reads geom poses
        self.rays, self.z_per_m = pixel_rays(world.camera)
        mx = self.mx
        self.forward = lambda d: d  # derived quantities are computed where needed
        self._forward = jax.jit(lambda d: mjx.forward(mx, d))
        self.step = jax.jit(lambda d: mjx.step(mx, d))  # one physics step (benchmarks time it)
        # the same model with MuJoCo's no-slip solver, for the steps from ``noslip_from`` on
        self.step_noslip = self.step
        if self.noslip_iterations:
            m_noslip = copy.copy(m)
            m_noslip.opt.noslip_iterations = self.noslip_iterations
            mx_noslip = warp_model(m_noslip)
            self.step_noslip = jax.jit(lambda d: mjx.step(mx_noslip, d))

    def full(self, data: CData):
        """The Warp ``mjx.Data`` holding the compact state ``data``."""
        return self.full0.replace(**{f: getattr(data, f) for f in C_FIELDS})

    @staticmethod
    def compact(d) -> CData:
        return CData(*(getattr(d, f) for f in C_FIELDS))

    def _hit(self, d):
        return sensor_collided(d.sensordata, self.collision_depth, jnp)

    def _hit_logging_awake(self, d):
        if self.awake_log is not None:
            jax.debug.callback(lambda n: self.awake_log.append(np.array(n).ravel()),
                               d._impl.ntree_awake)
        return self._hit(d)

    def kinematic_move(self, data, q_from, q_to, check: bool = True):
        moved = self.placed(data, q_to)
        if not check:
            return moved, jnp.array(False)
        alphas = jnp.asarray(self._alphas(), jnp.float32)

        def hit_at(q):  # one waypoint: sensors at the arm's pose q
            return self._hit(self._forward(self.full(
                data.replace(qpos=data.qpos.at[self.arm_qadr].set(q)))))

        # lax.map, not vmap: the waypoints of all envs do not share one contact arena
        hits = jax.lax.map(hit_at, q_from + alphas[:, None] * (q_to - q_from))
        return moved, jnp.any(hits)

    def simulate(self, data, starts, targets, grip, active=None, noslip_from=None):
        split = len(grip) if noslip_from is None or not self.noslip_iterations else noslip_from
        d, hit = self.driven_steps(self.full(data), starts[:split], targets[:split],
                                   grip[:split], self._hit_logging_awake)
        if split < len(grip):
            d, hit_noslip = self.driven_steps(d, starts[split:], targets[split:], grip[split:],
                                              self._hit_logging_awake, self.step_noslip)
            hit = hit | hit_noslip
        return self.compact(d), hit, sensor_held(d.sensordata, jnp)

    def render(self, data, chunks: int = 1):
        from apeg_mjx.camera import RAY_GEOMGROUP, render_depth

        w = self.world
        d = self._forward(self.full(data))
        pos, mat = d.cam_xpos[w.camera_id], d.cam_xmat[w.camera_id]
        posed = self.ray_data0.replace(geom_xpos=d.geom_xpos, geom_xmat=d.geom_xmat)
        depth, seg = render_depth(w.mx, posed, pos, mat, self.rays, self.z_per_m,
                                  w.geom_object, RAY_GEOMGROUP, w.camera.near, w.camera.far,
                                  w.camera.resolution, chunks)
        return depth, seg, pos, mat

