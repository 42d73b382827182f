"""MJX-Warp behind ``GraspEnv``: MuJoCo Warp's kernels inside jit (``mujoco-mjx``'s
``impl="warp"``), offered where warp-lang imports.

The operations and their meaning are ``physics.Physics``'s. The env's state is the compact
``CData`` (as with ``c``): every physics call fills a Warp ``mjx.Data`` template with it and
reads it back, so that nothing outside this module sees Warp's data, whose contact arrays are
shared by all envs of a call (``naconmax`` slots) rather than batched per env. The collision
check and ``held`` read the contact sensors of the C model (``physics.add_collision_sensors``,
evaluated by Warp in the same step as its contacts); the depth image casts MJX-JAX's ``ray``
over the geom poses that Warp computed.
"""

from __future__ import annotations

import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from apeg_mjx.physics import (
    C_FIELDS,
    CData,
    Physics,
    compact_template,
    sensor_collided,
    sensor_held,
)

# Contact slots per env in the arena all envs of a call share: a settled 20-30 object pile has
# 70-180 contacts (MuJoCo C, the packaged cases); Warp warns when a step overflows it.
CONTACTS_PER_ENV = 256


class WarpPhysics(Physics):
    """MJX-Warp on JAX's default device for calls of at most ``envs`` envs, ``constraints``
    constraint rows per env, and island sleeping where ``sleep_tolerance`` > 0.

    Sleeping: every tree starts each simulation awake (Warp refuses ``mjSLEEP_INIT``; the
    compact state carries no sleep state) and one at rest falls asleep after MuJoCo's 10
    steps; the arm, actuated, never sleeps. ``awake_log``: a list here gets, per simulated
    step, the number of awake trees of every env (``jax.debug.callback``; experiments)."""

    impl = "warp"

    def __init__(self, world, collision_checks: int, collision_depth: float, sim_dt: float,
                 envs: int, constraints: int, sleep_tolerance: float = 0.0):
        from mujoco import mjx

        from apeg_mjx.camera import pixel_rays

        super().__init__(world, collision_checks, collision_depth, sim_dt)
        m = self.cmodel = copy.copy(world.c_model)
        m.opt.timestep = sim_dt
        # Warp never resets a diverged world itself, and refuses the flag that says so
        m.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
        if sleep_tolerance > 0:
            m.opt.enableflags |= int(mujoco.mjtEnableBit.mjENBL_SLEEP)
            m.opt.sleep_tolerance = sleep_tolerance
        self.awake_log: list | None = None
        self.mx = mjx.put_model(m, impl="warp")
        self.full0 = mjx.make_data(m, impl="warp", naconmax=CONTACTS_PER_ENV * int(envs),
                                   njmax=int(constraints))
        self.data0 = compact_template(m)
        self.ray_data0 = mjx.make_data(world.mx)  # MJX-JAX data: mjx.ray reads geom poses
        self.rays, self.z_per_m = pixel_rays(world.camera)
        mx = self.mx
        self.forward = lambda d: d  # derived quantities are computed where needed
        self._forward = jax.jit(lambda d: mjx.forward(mx, d))
        self.step = jax.jit(lambda d: mjx.step(mx, d))  # one physics step (benchmarks time it)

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
        # MJX-Warp has no no-slip solver: ``noslip_from`` changes nothing here.
        d, hit = self.driven_steps(self.full(data), starts, targets, grip,
                                   self._hit_logging_awake)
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

