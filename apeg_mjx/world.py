"""Set-up of one simulated world: a scene's objects, the table and the robot, in MuJoCo and MJX.

Everything here is numpy / MjSpec work done once, outside jit. ``World`` holds the compiled
``MjModel``, its MJX twin and the index arrays that the jitted code needs (which qpos belong to
which object, which geom belongs to which object, the camera, the pinch site).
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from apeg_mjx.assets import ur5e_robotiq as robot
from apeg_mjx.scene_gen.catalog import Catalog, builtin_catalog
from apeg_mjx.scene_gen.scene import Scene, body_name, build_spec

# The MJX constraint solver's budget per physics step (Newton iterations, line-search steps):
# under vmap every env pays the slowest one's, so it is bounded well below MuJoCo's (100, 50);
# experiments/bench_solver.py checks the isolated-object grasps lift the same objects.
SOLVER_ITERATIONS = 10
LS_ITERATIONS = 6


@dataclasses.dataclass(frozen=True)
class World:
    """A compiled world and its index maps. Arrays are numpy; ``mx`` is the MJX model."""

    scene: Scene
    camera: robot.CameraConfig
    model: mujoco.MjModel
    mx: object  # mjx.Model
    c_model: mujoco.MjModel  # the same world for MuJoCo C, with the collision sensors
    object_qadr: np.ndarray  # (N,) qpos address of each object's free joint
    object_vadr: np.ndarray  # (N,) qvel address
    object_body: np.ndarray  # (N,) body id
    geom_object: np.ndarray  # (ngeom,) object index of each geom, -1 for table and robot
    arm_qadr: np.ndarray  # (6,)
    arm_vadr: np.ndarray  # (6,)
    pinch_site: int
    camera_id: int
    camera_site: int

    @property
    def num_objects(self) -> int:
        return len(self.scene.object_names)


def build_world(scene: Scene, camera: robot.CameraConfig = robot.CameraConfig(),
                catalog: Catalog | None = None, max_geom_pairs: int = 0,
                solver_iterations: int = SOLVER_ITERATIONS,
                ls_iterations: int = LS_ITERATIONS,
                gripper: robot.GripperConfig = robot.GripperConfig()) -> World:
    """Scene + robot as MjModel and mjx.Model (collision primitives only, no visual meshes).

    ``max_geom_pairs`` > 0 adds MJX's custom numeric of that name (the broadphase keeps the
    closest pairs per collision group): the main lever on MJX step time in clutter.
    ``solver_iterations`` / ``ls_iterations``: the constraint solver's budget per physics step
    (see SOLVER_ITERATIONS). ``gripper``: the 2F-85's contact and drive settings.
    """
    from mujoco import mjx

    catalog = catalog or builtin_catalog()
    spec = build_spec(scene, catalog, visual_meshes=False)
    robot.attach_robot(spec, camera, gripper)
    if max_geom_pairs:
        spec.add_numeric(name="max_geom_pairs", data=[float(max_geom_pairs)])
    if solver_iterations < 1 or ls_iterations < 1:
        raise ValueError(f"solver budget: iterations={solver_iterations} and ls_iterations="
                         f"{ls_iterations} must both be >= 1")
    spec.option.iterations = solver_iterations
    spec.option.ls_iterations = ls_iterations
    model = spec.compile()
    from apeg_mjx.contact_sensors import add_collision_sensors

    add_collision_sensors(spec, model)
    c_model = spec.compile()
    n = len(scene.object_names)
    bodies = np.array([model.body(body_name(i)).id for i in range(n)])
    joints = [model.joint(f"{body_name(i)}_free").id for i in range(n)]
    body_to_object = -np.ones(model.nbody, np.int32)
    body_to_object[bodies] = np.arange(n)
    arm_j = [model.joint(j).id for j in robot.ARM_JOINTS]
    # (model.qpos0 must stay as compiled: MuJoCo measures hinge angles from it.)
    return World(
        scene=scene, camera=camera, model=model, mx=mjx.put_model(model), c_model=c_model,
        object_qadr=model.jnt_qposadr[joints].copy(), object_vadr=model.jnt_dofadr[joints].copy(),
        object_body=bodies, geom_object=body_to_object[model.geom_bodyid],
        arm_qadr=model.jnt_qposadr[arm_j].copy(), arm_vadr=model.jnt_dofadr[arm_j].copy(),
        pinch_site=model.site(robot.PINCH_SITE).id, camera_id=model.camera(robot.CAMERA).id,
        camera_site=model.site(robot.CAMERA_SITE).id)


def initial_qpos(world: World, arm_q=robot.HOME_Q) -> np.ndarray:
    """qpos with the objects at the scene's settled poses and the arm at ``arm_q``."""
    q = world.model.qpos0.copy()
    for i, a in enumerate(world.object_qadr):
        q[a:a + 7] = world.scene.poses[i]
    q[world.arm_qadr] = arm_q
    return q

