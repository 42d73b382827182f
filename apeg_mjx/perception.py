"""The active-perception step for one env, jittable: observation -> volumes -> next best view.

depth + segmentation + per-object relevance -> world points, heatmap, target region, the
surface / occlusion / semantic volumes (eqs. 1-5, 7) and the gain of every candidate view
(eq. 8), with v* = argmax (eq. 9). ``mode`` picks the method: "joint" (APeG: V_os), "occlusion"
(Breyer-style: V_occ) or "random" (a uniformly random candidate).
"""

from __future__ import annotations

import jax

from apeg_mjx import raycast
from apeg_mjx.grounding import heatmap

MODES = ("joint", "occlusion", "random")


def perceive(depth, seg, K, cam_pos, cam_mat, object_scores, grid: raycast.GridConfig):
    """Points, heatmap and volumes of one observation (see raycast.observation_volumes)."""
    points, valid = raycast.depth_to_points(depth, K, cam_pos, cam_mat)
    h = heatmap(seg, object_scores).reshape(-1)
    labels, v_occ, v_sem, s_sem = raycast.observation_volumes(points, valid, h, cam_pos, grid)
    return {"points": points, "valid": valid, "heatmap": h, "labels": labels, "v_occ": v_occ,
            "v_sem": v_sem, "v_os": v_occ * v_sem, "s_sem": s_sem}


def next_best_view(rng, vol, view_pos, view_mat, rays_cam, grid: raycast.GridConfig,
                   mode: str = "joint"):
    """(chosen view index, gains (K,)) for ``mode`` in MODES."""
    if mode not in MODES:
        raise ValueError(f"mode={mode!r} is not one of {MODES}")
    surface = vol["labels"] == raycast.SURFACE
    volume = vol["v_os"] if mode == "joint" else vol["v_occ"]
    best, gains = raycast.best_view(volume, surface, view_pos, view_mat, rays_cam, grid)
    if mode == "random":
        best = jax.random.randint(rng, (), 0, view_pos.shape[0])
    return best, gains


def perception_step(rng, depth, seg, K, cam_pos, cam_mat, object_scores, view_pos, view_mat,
                    rays_cam, grid: raycast.GridConfig, mode: str = "joint"):
    """The whole module for one env: volumes, gains over all candidates, v*."""
    vol = perceive(depth, seg, K, cam_pos, cam_mat, object_scores, grid)
    best, gains = next_best_view(rng, vol, view_pos, view_mat, rays_cam, grid, mode)
    return best, gains, vol
