"""Grasp candidates from a target region's local point cloud (standing in for the closed LoG).

Jittable for one region (vmap it over envs). World frame, metres. A grasp is the pinch-point
pose of the 2F-85 (rotation columns: x, closing direction y, approach z) and an opening width,
the paper's g = (x, y, z, theta, gamma, beta, w) as (pos, rot, width).

1. Farthest point sampling picks ``num_seeds`` seeds on the region's points.
2. Each seed's surface normal is the smallest principal axis of its ``k`` nearest neighbours,
   turned toward the camera.
3. Per seed, two approach directions (against the normal, and straight down) times ``num_yaw``
   rotations of the closing axis about the approach give the candidates; the pinch point sits
   ``grasp_depth`` below the seed along the approach (less where the fingertips would come
   within ``min_pinch_height`` of the table).
4. Width: the extent along the closing axis of the region's points between the pads (the pad
   slab: the pads' width across, their length along the approach), plus a margin; wider than
   the 85 mm stroke is invalid.
5. Collision: the fingers open fully for every approach, so no observed point (of the whole
   scene) may lie inside the open gripper's collision geometry (pads, finger links, linkage,
   base: ``open_gripper_boxes``, grown by ``collision_margin``), and no other object's point
   (nor the table's) inside the closing region the pads sweep between them: the pads would
   close on it instead. Such candidates are invalid.
6. Confidence in [0, 1]: antipodal quality (each jaw meets a flat face spread over the pad's
   width, not a corner; the seed normal across the closing axis), centrality (the fingers'
   centre near the region's centroid: no corner cuts), approach (cos^4 of the tilt from
   vertical: top-down grasps are the reliable ones) and clearance (room around the fingers),
   weighted 0.3 / 0.3 / 0.25 / 0.15.

An empty or tiny region (fewer than ``min_points`` points) yields no valid candidate: all-false
mask, finite arrays, never an error.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from apeg_mjx.assets.ur5e_robotiq import FINGER_STROKE, open_gripper_boxes
from apeg_mjx.config import check_range, field

FINGER_LENGTH = 0.045  # m, along the approach, from the pinch point up (clearance score)
W_ANTIPODAL, W_CENTRAL, W_APPROACH, W_CLEARANCE = 0.3, 0.3, 0.25, 0.15  # confidence weights


@dataclasses.dataclass(frozen=True)
class GraspConfig:
    num_seeds: int = field(16, "farthest-point seeds on the region")
    num_yaw: int = field(4, "closing-axis rotations about each approach")
    k: int = field(16, "neighbours for the normals")
    grasp_depth: float = field(0.03, "pinch point below the seed along the approach, m")
    min_pinch_height: float = field(0.012, "the pinch stays this far above the table (z = 0), m")
    width_margin: float = field(0.01, "added to the measured width, m")
    min_points: int = field(10, "regions with fewer points give no candidates")
    collision_margin: float = field(0.003, "the gripper's geometry grown by this for the "
                                    "observed-cloud collision check, m")

    def __post_init__(self):
        check_range("GraspConfig.num_seeds", self.num_seeds, 1, 512)
        check_range("GraspConfig.num_yaw", self.num_yaw, 1, 32)
        check_range("GraspConfig.k", self.k, 3, 128)
        check_range("GraspConfig.grasp_depth", self.grasp_depth, 0.0, 0.08)
        check_range("GraspConfig.min_pinch_height", self.min_pinch_height, 0.0, 0.1)
        check_range("GraspConfig.collision_margin", self.collision_margin, 0.0, 0.05)

    @property
    def num_candidates(self) -> int:
        return 2 * self.num_seeds * self.num_yaw


def farthest_point_sampling(points, mask, num: int):
    """Indices (num,) of farthest-point seeds among masked points (repeats if too few)."""
    first = jnp.argmax(mask)
    d = jnp.where(mask, jnp.sum((points - points[first]) ** 2, -1), -1.0)

    def body(carry, _):
        d, last = carry
        nxt = jnp.argmax(d)
        d = jnp.where(mask, jnp.minimum(d, jnp.sum((points - points[nxt]) ** 2, -1)), -1.0)
        return (d, nxt), nxt

    _, rest = jax.lax.scan(body, (d, first), None, length=num - 1)
    return jnp.concatenate([first[None], rest])


def estimate_normals(points, mask, seeds, cam_pos, k: int):
    """Unit normals (S, 3) at the seed points, facing the camera: ``cam_pos`` (3,) one camera
    position (world, m) for all points, or (P, 3) the position of the camera that saw each
    point (a cloud fused from several views)."""
    cam = cam_pos if cam_pos.ndim == 1 else cam_pos[seeds]
    d2 = jnp.sum((points[seeds][:, None] - points[None]) ** 2, -1)
    d2 = jnp.where(mask[None], d2, jnp.inf)
    _, nbr = jax.lax.top_k(-d2, k)
    nb = points[nbr]
    centred = nb - nb.mean(1, keepdims=True)
    cov = jnp.einsum("ski,skj->sij", centred, centred)
    _, vecs = jnp.linalg.eigh(cov)
    n = vecs[..., 0]
    toward = jnp.sum(n * (cam - points[seeds]), -1) < 0
    return jnp.where(toward[:, None], -n, n)


def _frames(approach, yaw):
    """Rotation (3, 3) with z = approach and the closing axis y turned by ``yaw`` about it."""
    ref = jnp.where(jnp.abs(approach[0]) < 0.9, jnp.array([1.0, 0, 0]), jnp.array([0, 1.0, 0]))
    y0 = jnp.cross(approach, ref)
    y0 = y0 / jnp.linalg.norm(y0)
    x0 = jnp.cross(y0, approach)
    y = jnp.cos(yaw) * y0 + jnp.sin(yaw) * x0
    x = jnp.cross(y, approach)
    return jnp.stack([x, y, approach], axis=1)


def _in_box(local, centre, half):
    return jnp.all(jnp.abs(local - centre) <= half, axis=-1)


def pad_slab() -> tuple[float, float, float, float]:
    """The region between the open pads in the grasp frame (m): (half width along x, inner
    half gap along y, lowest z, highest z; z along the approach, + deeper than the pinch)."""
    c, h = open_gripper_boxes()["pads"]
    lo, hi = c - h, c + h
    return (float(h[:, 0].min()), float(np.min(np.abs(c[:, 1]) - h[:, 1])),
            float(lo[:, 2].max()), float(hi[:, 2].min()))


def generate_grasps(points, region_mask, valid, cam_pos, cfg: GraspConfig = GraspConfig()):
    """Candidates of one region of an observed cloud ``points`` (P, 3) with ``valid`` (P,)
    points, the region ``region_mask`` (P,): pos (K, 3), rot (K, 3, 3), width (K,), score (K,),
    mask (K,)."""
    enough = jnp.sum(region_mask) >= cfg.min_points
    pad_x, pad_y, pad_z0, pad_z1 = pad_slab()
    boxes = [open_gripper_boxes()[k] for k in ("pads", "links")]
    box_c = jnp.asarray(np.concatenate([b[0] for b in boxes]), jnp.float32)
    box_h = jnp.asarray(np.concatenate([b[1] for b in boxes]) + cfg.collision_margin,
                        jnp.float32)
    seeds = farthest_point_sampling(points, region_mask, cfg.num_seeds)
    normals = estimate_normals(points, region_mask, seeds, cam_pos, cfg.k)
    down = jnp.broadcast_to(jnp.array([0.0, 0.0, -1.0]), normals.shape)
    approaches = jnp.concatenate([-normals, down])  # (2S, 3)
    seed_pts = jnp.concatenate([points[seeds], points[seeds]])
    seed_n = jnp.concatenate([normals, normals])
    yaws = jnp.arange(cfg.num_yaw) * (jnp.pi / cfg.num_yaw)
    rot = jax.vmap(lambda a: jax.vmap(lambda y: _frames(a, y))(yaws))(approaches)
    rot = rot.reshape(-1, 3, 3)
    base = jnp.repeat(seed_pts, cfg.num_yaw, axis=0)
    n_at = jnp.repeat(seed_n, cfg.num_yaw, axis=0)
    # Deep enough for the pads to reach a round object's widest slice, but the fingertips stay
    # above the table (z = 0): the depth shrinks for seeds low on the table.
    # On a tilted approach the open fingers' lowest corners sit below the pinch point.
    below = pad_y * jnp.abs(rot[:, 2, 1]) + pad_x * jnp.abs(rot[:, 2, 0])
    down_rate = jnp.maximum(-rot[:, 2, 2], 1e-3)
    depth = jnp.clip((base[:, 2] - below - cfg.min_pinch_height) / down_rate, 0.0,
                     cfg.grasp_depth)
    pos = base + depth[:, None] * rot[:, :, 2]

    def evaluate(p, R, n_seed):
        local_region = (points - p) @ R  # region points in the grasp frame
        between = region_mask & (jnp.abs(local_region[:, 0]) <= pad_x) & \
            (local_region[:, 2] >= pad_z0) & (local_region[:, 2] <= pad_z1)
        y = local_region[:, 1]
        lo = jnp.min(jnp.where(between, y, jnp.inf))
        hi = jnp.max(jnp.where(between, y, -jnp.inf))
        has = jnp.any(between)
        width = jnp.where(has, hi - lo + cfg.width_margin, jnp.inf)
        centre_shift = jnp.where(has, 0.5 * (hi + lo), 0.0)
        p = p + centre_shift * R[:, 1]  # centre the fingers on the object
        local = (points - p) @ R
        hits = _in_box(local, box_c[0], box_h[0])
        for b in range(1, box_c.shape[0]):
            hits = hits | _in_box(local, box_c[b], box_h[b])
        closing = _in_box(local, jnp.array([0.0, 0.0, 0.5 * (pad_z0 + pad_z1)]),
                          jnp.array([pad_x, pad_y, 0.5 * (pad_z1 - pad_z0)]))
        collides = jnp.any((hits & valid) | (closing & others))
        # Antipodal: each jaw should meet a flat face across the whole pad, not a corner: the
        # points within 5 mm of each jaw's contact should spread over the pad's width.
        x_loc = local_region[:, 0]

        def spread(near):
            return (jnp.max(jnp.where(near, x_loc, -jnp.inf))
                    - jnp.min(jnp.where(near, x_loc, jnp.inf)))

        near_lo = between & (y <= lo + 0.005)
        near_hi = between & (y >= hi - 0.005)
        contact = jnp.clip(jnp.minimum(spread(near_lo), spread(near_hi)) / (1.6 * pad_x),
                           0.0, 1.0)
        antipodal = jnp.where(has, contact, 0.0) * \
            (0.5 + 0.5 * (1.0 - jnp.abs(jnp.dot(n_seed, R[:, 1]))))
        approach = jnp.clip(-R[2, 2], 0.0, 1.0) ** 4  # 1 top-down, 0.45 at 35 deg tilt
        margin = jnp.min(jnp.where(valid, jnp.linalg.norm(local - jnp.array(
            [0.0, 0.0, -FINGER_LENGTH]), axis=-1), jnp.inf))
        clearance = jnp.clip(margin / 0.05, 0.0, 1.0)
        off = p - centroid
        off = off - jnp.dot(off, R[:, 2]) * R[:, 2]  # offset across the approach axis
        centrality = jnp.clip(1.0 - jnp.linalg.norm(off) / 0.05, 0.0, 1.0)
        score = (W_ANTIPODAL * antipodal + W_CENTRAL * centrality + W_APPROACH * approach
                 + W_CLEARANCE * clearance)
        ok = has & (width <= FINGER_STROKE) & ~collides
        return p, jnp.minimum(width, FINGER_STROKE), jnp.where(ok, score, 0.0), ok

    centroid = jnp.sum(jnp.where(region_mask[:, None], points, 0.0), 0) / jnp.maximum(
        jnp.sum(region_mask), 1)
    others = valid & ~region_mask  # other objects' and the table's points
    pos, width, score, ok = jax.vmap(evaluate)(pos, rot, n_at)
    ok = ok & enough
    score = jnp.where(ok, score, 0.0)
    pos = jnp.where(jnp.isfinite(pos), pos, 0.0)
    return pos, rot, width, score, ok


def best_region(points, valid, region_masks, region_tiers, cam_pos,
                cfg: GraspConfig = GraspConfig()):
    """Candidates of one of several regions: (region index, pos, rot, width, score, mask) as
    ``generate_grasps``. ``region_masks`` (R, P); ``region_tiers`` (R,) ints, lower first: the
    lowest tier with a valid candidate wins, within it the region whose best candidate is the
    most confident; region 0 if none has one.

    The regions are generated one after another (``lax.map``), so trying R of them costs R
    times the time of one but not R times the memory.
    """
    out = jax.lax.map(lambda m: generate_grasps(points, m, valid, cam_pos, cfg),
                      region_masks)
    score, mask = out[3], out[4]
    best = jnp.max(jnp.where(mask, score, -1.0), axis=-1)  # confidence is in [0, 1]
    rank = jnp.where(best >= 0, best - 2.0 * jnp.asarray(region_tiers), -jnp.inf)
    pick = jnp.where(jnp.any(best >= 0), jnp.argmax(rank), 0)
    return (pick,) + tuple(x[pick] for x in out)
