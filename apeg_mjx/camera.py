"""The wrist depth camera rendered inside jit: one ``mjx.ray`` per pixel, batched with vmap.

Frames: MuJoCo cameras look along their -z axis with +y up and +x right. Pixel (row v, col u)
has its centre at (u + 0.5, v + 0.5); row 0 is the top of the image. Depth is the z-depth along
the optical axis in metres (what a RealSense reports), 0 where there is no return (a miss, or
outside [near, far]). Segmentation is the object index (0..N-1) of the hit geom, -1 for the table
and for no return.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from apeg_mjx.assets.ur5e_robotiq import CameraConfig
from apeg_mjx.scene_gen.scene import COLLISION_GROUP

# Camera rays see the table (group 0) and the objects' primitives (COLLISION_GROUP), not the
# robot (group 4) nor visual meshes (group 2).
RAY_GEOMGROUP = tuple(int(g in (0, COLLISION_GROUP)) for g in range(6))


def pixel_rays(camera: CameraConfig) -> tuple[np.ndarray, np.ndarray]:
    """Unit ray directions (H*W, 3) in the camera frame and each ray's z-depth per unit length."""
    from apeg_mjx.raycast import view_rays

    dirs = view_rays(camera.resolution, camera.fovy_deg)
    return dirs, -dirs[:, 2]  # the camera looks along -z


def render_depth(mx, data, cam_pos, cam_mat, rays_cam, z_per_m, geom_object, geomgroup,
                 near: float, far: float, resolution: int, chunks: int = 1):
    """(depth (H, W) float32 m, seg (H, W) int32) from a camera at world (cam_pos, cam_mat).

    ``chunks`` > 1 casts the pixels in that many blocks one after another (``lax.map``): the
    same image, with about 1 / chunks of the ray-geom temporaries, which at thousands of envs
    per device are most of the render's memory."""
    from mujoco import mjx

    dirs = jnp.asarray(rays_cam) @ cam_mat.T  # camera -> world

    def cast(v):
        return mjx.ray(mx, data, cam_pos, v, geomgroup)

    if chunks > 1:
        dist, geom = jax.lax.map(cast, dirs, batch_size=-(-dirs.shape[0] // chunks))
    else:
        dist, geom = jax.vmap(cast)(dirs)
    depth = jnp.where(dist >= 0, dist * jnp.asarray(z_per_m), 0.0)
    valid = (depth >= near) & (depth <= far)
    depth = jnp.where(valid, depth, 0.0)
    seg = jnp.where(valid & (geom >= 0), jnp.asarray(geom_object)[jnp.maximum(geom, 0)], -1)
    shape = (resolution, resolution)
    return depth.reshape(shape).astype(jnp.float32), seg.reshape(shape).astype(jnp.int32)


def add_depth_noise(rng, depth, a: float, b: float):
    """Gaussian depth noise with std a + b z^2 (m) on valid pixels; zeros stay zero."""
    std = a + b * depth ** 2
    noisy = depth + std * jax.random.normal(rng, depth.shape)
    return jnp.where(depth > 0, noisy, 0.0)


def render_depth_c(world, qpos):
    """MuJoCo C's view of the same camera (``mj_multiRay``, one CPU thread), the reference for
    ``render_depth``: (depth (H, W) float32 m, seg (H, W) int32, cam_pos (3,), cam_mat (3, 3))
    with the world's qpos set to ``qpos``; world frame, same conventions as ``render_depth``."""
    import mujoco


    m, d = world.model, mujoco.MjData(world.model)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    R, p = d.cam_xmat[world.camera_id].reshape(3, 3).copy(), d.cam_xpos[world.camera_id].copy()
    camera = world.camera
    rays, z_per_m = pixel_rays(camera)
    n = len(rays)
    dist, gid = np.zeros(n), np.zeros(n, np.int32)
    mujoco.mj_multiRay(m, d, p, (rays @ R.T).ravel(), np.array(RAY_GEOMGROUP, np.uint8), 1, -1,
                       gid, dist, None, n, mujoco.mjMAXVAL)
    depth = np.where(dist >= 0, dist * z_per_m, 0.0)
    depth = np.where((depth >= camera.near) & (depth <= camera.far), depth, 0.0)
    seg = np.where((depth > 0) & (gid >= 0), world.geom_object[np.maximum(gid, 0)], -1)
    res = camera.resolution
    return (depth.reshape(res, res).astype(np.float32), seg.reshape(res, res).astype(np.int32),
            p, R)
