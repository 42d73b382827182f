"""The contact sensors that the MuJoCo C model (and MJX-Warp, which evaluates them too) adds
for the grasp's checks: one per arm link and one robot-table for the collision check of the
kinematic moves, one per pad for ``held``; and how their readings are read."""

from __future__ import annotations

import mujoco
import numpy as np

from apeg_mjx.assets import ur5e_robotiq as robot

PAD_BODIES = tuple(robot.GRIPPER + f"{side}_pad" for side in ("left", "right"))
HOLD_DISTANCE = 0.001  # m: a pad within this of a scene geom touches it (held)


def add_collision_sensors(spec: mujoco.MjSpec, model: mujoco.MjModel) -> None:
    """Turns ``spec`` (compiled as ``model``) into the world for MuJoCo C: contact sensors for
    the collision check (``found`` and ``dist`` of the deepest contact: one per arm link, then
    robot vs table), then one per pad (its nearest contact with anything: ``held``), and no
    automatic reset of a diverged state. Bodies, geoms and the state
    layout stay ``model``'s; robot geoms never touch each other (contype 2, conaffinity 1), so
    every contact of an arm link is one with the scene."""
    m = model
    gripper_first = m.body(robot.GRIPPER + "base_mount").id
    base = m.body(robot.PREFIX + "base").id
    found_dist = 1 | 8  # mjtConDataBit: found, dist
    for b in range(base, gripper_first):
        spec.add_sensor(name=f"collide_{m.body(b).name}", type=mujoco.mjtSensor.mjSENS_CONTACT,
                        objtype=mujoco.mjtObj.mjOBJ_BODY, objname=m.body(b).name,
                        intprm=[found_dist, 1, 1])  # reduce = mindist, num = 1
    spec.add_sensor(name="collide_table", type=mujoco.mjtSensor.mjSENS_CONTACT,
                    objtype=mujoco.mjtObj.mjOBJ_XBODY, objname=robot.PREFIX + "base",
                    reftype=mujoco.mjtObj.mjOBJ_BODY, refname="world",
                    intprm=[found_dist, 1, 1])
    for pad in PAD_BODIES:
        spec.add_sensor(name=f"held_{pad.split('/')[-1]}", type=mujoco.mjtSensor.mjSENS_CONTACT,
                        objtype=mujoco.mjtObj.mjOBJ_BODY, objname=pad,
                        intprm=[found_dist, 1, 1])
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET


def sensor_collided(sensordata, depth: float, xp=np):
    """Per simulation (..., nsensordata): whether an arm link or the robot-table sensor of
    ``add_collision_sensors`` found a contact deeper than ``depth`` m (``xp``: np or jnp)."""
    found, dist = sensordata[..., 0:-4:2], sensordata[..., 1:-4:2]  # the last 2: the pads
    return xp.any((found > 0) & (dist < -depth), axis=-1)


def sensor_held(sensordata, xp=np):
    """Per simulation: whether both pad sensors found a contact within ``HOLD_DISTANCE``."""
    found, dist = sensordata[..., -4::2], sensordata[..., -3::2]
    return xp.all((found > 0) & (dist < HOLD_DISTANCE), axis=-1)
