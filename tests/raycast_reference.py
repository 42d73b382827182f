"""A plain numpy / Python-loop reference of the occlusion and semantic volumes and view gains.

Independent of the JAX code's voxel traversal (a DDA): each ray is cut at every voxel plane it
crosses and the pieces' voxels are listed in order.
"""

import numpy as np


def ray_voxels(o, d, origin, shape, voxel):
    """Voxels crossed by the ray o + t d (t >= 0), in order: the ray is cut at every voxel
    plane it crosses, and each piece's midpoint names a voxel."""
    o, d = np.asarray(o, float), np.asarray(d, float)
    lo = np.asarray(origin, float)
    hi = lo + np.asarray(shape) * voxel
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / d, (hi - o) / d
    t_enter = np.max(np.minimum(t1, t2))
    t_exit = np.min(np.maximum(t1, t2))
    t0 = max(t_enter, 0.0)
    if not t_exit > t0:
        return []
    cuts = [t0, t_exit]
    for k in range(3):
        if abs(d[k]) < 1e-12:
            continue
        for i in range(shape[k] + 1):
            t = (lo[k] + i * voxel - o[k]) / d[k]
            if t0 < t < t_exit:
                cuts.append(t)
    cuts = sorted(cuts)
    out = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        if b - a < 1e-12:
            continue
        c = tuple(int(v) for v in np.floor((o + 0.5 * (a + b) * d - lo) / voxel))
        if all(0 <= c[k] < shape[k] for k in range(3)) and (not out or out[-1] != c):
            out.append(c)
    return out


def volumes(points, valid, scores, cam, origin, shape, voxel):
    surface = np.zeros(shape, bool)
    s_sem = np.zeros(shape)
    for p, ok, s in zip(points, valid, scores):
        c = np.floor((p - np.asarray(origin)) / voxel).astype(int)
        if ok and np.all(c >= 0) and np.all(c < shape):
            surface[tuple(c)] = True
            s_sem[tuple(c)] = max(s_sem[tuple(c)], s)
    occ = np.zeros(shape)
    sem = np.zeros(shape)
    for p, ok in zip(points, valid):
        if not ok:
            continue
        d = (p - cam) / np.linalg.norm(p - cam)
        cells = ray_voxels(cam, d, origin, shape, voxel)
        first = next((k for k, c in enumerate(cells) if surface[c]), None)
        if first is None:
            continue
        for k, c in enumerate(cells):
            sem[c] = max(sem[c], s_sem[cells[first]])
            if k > first:
                occ[c] = 1.0
    occ[surface] = 0.0
    return surface, occ, sem


def gain(volume, surface, pos, R, rays_cam, origin, shape, voxel):
    total = 0.0
    for r in rays_cam:
        d = R @ r
        for c in ray_voxels(pos, d, origin, shape, voxel):
            if surface[c]:
                break
            total += volume[c]
    return total
