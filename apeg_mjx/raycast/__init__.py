"""Occlusion and semantic volumes and the joint occlusion-semantic view gain (paper eqs. 1-9).

All jittable, no Python loops over rays or voxels: every ray walks the voxel grid with an exact
voxel traversal (Amanatides & Woo's DDA) unrolled by ``lax.scan`` for a fixed number of steps
(the grid's X + Y + Z, enough for any straight line through it), vmapped over rays.

Frames and units: world frame, metres. The grid covers the box [origin, origin + shape * voxel);
voxel (i, j, k) is the cube origin + voxel * [i, i+1) x [j, j+1) x [k, k+1). Cameras follow
MuJoCo: they look along their -z axis, +y up; ``cam_mat`` is the camera-to-world rotation.

Voxel labels of an observation: FREE (0, seen empty or never reached), SURFACE (1, eq. 1),
OCCLUDED (2, behind the first surface voxel of some pixel ray, eq. 3).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from apeg_mjx.config import check_range, field

FREE, SURFACE, OCCLUDED = 0, 1, 2


@dataclasses.dataclass(frozen=True)
class GridConfig:
    """The voxel grid over the workspace volume (default 40 x 40 x 25 cm, 1 cm voxels)."""

    origin: tuple[float, float, float] = field((-0.2, -0.2, 0.0), "min corner, world m")
    size: tuple[float, float, float] = field((0.40, 0.40, 0.25), "extent along x, y, z, m")
    voxel: float = field(0.01, "voxel side, m (at most 1 cm by default)")

    def __post_init__(self):
        check_range("GridConfig.voxel", self.voxel, 0.001, 0.05)
        for k, s in enumerate(self.size):
            check_range(f"GridConfig.size[{k}]", s, self.voxel, 5.0)

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(int(round(s / self.voxel)) for s in self.size)

    @property
    def max_steps(self) -> int:
        """Voxels any straight ray can cross in the grid."""
        return int(sum(self.shape))


def voxel_of(points, grid: GridConfig):
    """Integer voxel indices (N, 3) of world points, and whether each lies in the grid."""
    idx = jnp.floor((points - jnp.asarray(grid.origin)) / grid.voxel).astype(jnp.int32)
    inside = jnp.all((idx >= 0) & (idx < jnp.asarray(grid.shape)), axis=-1)
    return idx, inside


def depth_to_points(depth, K, cam_pos, cam_mat):
    """World points (H*W, 3) of a z-depth image (m) and their validity (depth > 0)."""
    h, w = depth.shape
    v, u = jnp.meshgrid(jnp.arange(h) + 0.5, jnp.arange(w) + 0.5, indexing="ij")
    x = (u - K[0, 2]) / K[0, 0] * depth
    y = -(v - K[1, 2]) / K[1, 1] * depth
    cam = jnp.stack([x, y, -depth], axis=-1).reshape(-1, 3)
    return cam @ cam_mat.T + cam_pos, depth.reshape(-1) > 0


def scatter_max(shape, idx, valid, values):
    """A grid of ``shape`` holding, per voxel, the max of ``values`` at valid ``idx`` (else 0)."""
    flat = jnp.ravel_multi_index(tuple(idx.T), shape, mode="clip")
    flat = jnp.where(valid, flat, np.prod(shape))  # out of range: dropped
    out = jnp.zeros(int(np.prod(shape)), jnp.float32)
    return out.at[flat].max(jnp.where(valid, values, 0.0).astype(jnp.float32),
                            mode="drop").reshape(shape)


def traverse(origin, direction, grid: GridConfig):
    """The voxels a ray crosses, in order: indices (S, 3) and a validity mask (S,).

    S = grid.max_steps. Exact voxel traversal from where the ray enters the grid (or from its
    origin, if inside); rays that miss the grid, start past it, or only graze an edge yield no
    valid voxel.
    """
    lo = jnp.asarray(grid.origin, jnp.float32)
    shape = jnp.asarray(grid.shape)
    hi = lo + shape * grid.voxel
    d = jnp.where(jnp.abs(direction) < 1e-12, 1e-12, direction)
    t1, t2 = (lo - origin) / d, (hi - origin) / d
    t_enter = jnp.max(jnp.minimum(t1, t2))
    t_exit = jnp.min(jnp.maximum(t1, t2))
    t0 = jnp.maximum(t_enter, 0.0)
    hits = t_exit > t0 + 1e-9
    p = origin + (t0 + 1e-7) * d
    cell = jnp.clip(jnp.floor((p - lo) / grid.voxel).astype(jnp.int32), 0, shape - 1)
    step = jnp.where(d > 0, 1, -1)
    next_boundary = lo + (cell + (step > 0)) * grid.voxel
    t_max = (next_boundary - origin) / d
    t_delta = grid.voxel / jnp.abs(d)

    def body(carry, _):
        cell, t_max, t_now = carry
        ok = hits & (t_now < t_exit) & jnp.all((cell >= 0) & (cell < shape))
        axis = jnp.argmin(t_max)
        onehot = jnp.arange(3) == axis
        new_cell = cell + jnp.where(onehot, step, 0)
        new_t = t_max[axis]
        new_t_max = t_max + jnp.where(onehot, t_delta, 0.0)
        return (new_cell, new_t_max, new_t), (cell, ok)

    _, (cells, ok) = jax.lax.scan(body, (cell, t_max, t0), None, length=grid.max_steps)
    return cells, ok


def _first_surface(surface, cells, ok):
    """Index along the ray of the first surface voxel (S if the ray meets none)."""
    on = ok & surface[cells[:, 0], cells[:, 1], cells[:, 2]]
    k_star = jnp.where(jnp.any(on), jnp.argmax(on), on.shape[0])
    return k_star


def observation_volumes(points, valid, scores, cam_pos, grid: GridConfig):
    """Surface grid S, occlusion volume V_occ and semantic volume V_sem of one observation.

    ``points`` (P, 3) world points of the depth image (one per pixel, ``valid`` where depth > 0),
    ``scores`` (P,) the heatmap's relevance score per pixel. S (eq. 1) marks voxels holding a
    point; each pixel ray from ``cam_pos`` through its point marks the voxels behind its first
    surface voxel occluded (eqs. 2-4) and copies that surface voxel's semantic score (the max
    score of its points, the surface semantic grid) to every voxel it crosses (eq. 5).
    Returns (labels int8 FREE/SURFACE/OCCLUDED, v_occ float 0/1, v_sem float, s_sem float).
    """
    shape = grid.shape
    idx, inside = voxel_of(points, grid)
    keep = valid & inside
    surface = scatter_max(shape, idx, keep, jnp.ones(points.shape[0])) > 0
    s_sem = scatter_max(shape, idx, keep, scores)
    dirs = points - cam_pos
    dirs = dirs / jnp.maximum(jnp.linalg.norm(dirs, axis=1, keepdims=True), 1e-9)

    def per_ray(direction, ray_valid):
        cells, ok = traverse(cam_pos, direction, grid)
        ok = ok & ray_valid
        k_star = _first_surface(surface, cells, ok)
        k = jnp.arange(cells.shape[0])
        hit = k_star < cells.shape[0]
        occluded = ok & hit & (k > k_star)
        sem = jnp.where(hit, s_sem[tuple(cells[jnp.minimum(k_star, cells.shape[0] - 1)])], 0.0)
        return cells, occluded, ok & hit, jnp.full(cells.shape[0], sem)

    cells, occ, on_ray, sem = jax.vmap(per_ray)(dirs, valid)
    cells, occ, on_ray, sem = (cells.reshape(-1, 3), occ.reshape(-1), on_ray.reshape(-1),
                               sem.reshape(-1))
    v_occ = scatter_max(shape, cells, occ, jnp.ones_like(sem))
    v_occ = jnp.where(surface, 0.0, v_occ)  # a seen surface is not occluded
    v_sem = scatter_max(shape, cells, on_ray, sem)
    labels = jnp.where(surface, SURFACE, jnp.where(v_occ > 0, OCCLUDED, FREE)).astype(jnp.int8)
    return labels, v_occ, v_sem, s_sem


def view_rays(resolution: int, fovy_deg: float) -> np.ndarray:
    """Unit ray directions (R, 3) in a camera frame (looking along -z) for a square pinhole."""
    f = 0.5 * resolution / np.tan(np.radians(fovy_deg) / 2)
    c = 0.5 * resolution
    v, u = np.meshgrid(np.arange(resolution) + 0.5, np.arange(resolution) + 0.5, indexing="ij")
    d = np.stack([(u - c) / f, -(v - c) / f, -np.ones_like(u)], axis=-1).reshape(-1, 3)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def view_gain(volume, surface, view_pos, view_mat, rays_cam, grid: GridConfig):
    """Eq. 8: sum over the view's rays of ``volume`` over the voxels before the first surface.

    ``volume`` is V_os for the joint gain, V_occ for the occlusion-only (Breyer-style) gain.
    A ray that meets no surface voxel sums every voxel it crosses.
    """
    def per_ray(direction):
        cells, ok = traverse(view_pos, direction, grid)
        k_star = _first_surface(surface, cells, ok)
        before = ok & (jnp.arange(cells.shape[0]) < k_star)
        return jnp.sum(jnp.where(before, volume[cells[:, 0], cells[:, 1], cells[:, 2]], 0.0))

    dirs = jnp.asarray(rays_cam) @ view_mat.T
    return jnp.sum(jax.vmap(per_ray)(dirs))


def best_view(volume, surface, view_pos, view_mat, rays_cam, grid: GridConfig):
    """Eq. 9: (argmax over the candidate views (K, 3), (K, 3, 3) of the gain, all gains (K,))."""
    gains = jax.vmap(lambda p, R: view_gain(volume, surface, p, R, rays_cam, grid))(view_pos,
                                                                                   view_mat)
    return jnp.argmax(gains), gains
