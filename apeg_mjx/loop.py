"""The closed loop of one env (Sec. III of the paper), shared by ``train`` and ``eval``.

One grasp-observe cycle: the env's observation (depth + segmentation at the current view) ->
grounding heatmap -> volumes and the next best view (``perception``) -> the top-ranked object's
local cloud -> K grasp candidates (``grasping``) -> a candidate picked by the policy ->
``GraspEnv.step`` executes it and moves the camera to the chosen view.

Set-up (numpy, outside jit): ``ClosedLoop.build`` makes the env over a bank of scenes, the
per-scene object relevance from the grounder, and the view table; every episode starts at the
table's highest view (the "fixed view" of the single-view baseline). ``propose`` and ``action``
are pure and jittable for one env; vmap them over envs.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from apeg_mjx import perception, raycast
from apeg_mjx.config import check_choice, check_range, field
from apeg_mjx.dsac.networks import (
    GEOMETRY_FEATURES,
    SHAPE_FEATURES,
    canonical_grasp_points,
    grasp_as_points,
    grasp_geometry,
    grasp_shape,
)
from apeg_mjx.env import EnvConfig, GraspAction, GraspEnv, scene_bank
from apeg_mjx.grasping import GraspConfig, best_region, farthest_point_sampling
from apeg_mjx.grounding import MetadataGrounder, grasp_regions
from apeg_mjx.views import ViewConfig, view_table
from apeg_mjx.world import World

NBV_MODES = ("joint", "occlusion", "random", "fixed")


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    nbv: str = field("joint", "next-view rule: joint (APeG V_os), occlusion (Breyer V_occ), "
                     "random, fixed (stay at the start view)", choices=NBV_MODES)
    cloud_points: int = field(128, "points of the target's local cloud fed to the policy")
    cloud_radius: float = field(0.0, "the policy's local cloud: every observed point within this "
                                "distance of the grasp region's centre, m (the region's "
                                "neighbours and the table too); 0 = the region's own points")
    grasp_geometry: bool = field(False, "give the policy each grasp's geometry against its "
                                 "cloud (dsac.networks.grasp_geometry) beside width and "
                                 "confidence")
    shape_features: bool = field(False, "give the policy each grasp against its object's "
                                 "shape (dsac.networks.grasp_shape: along or across its long "
                                 "axis, off its centre, below its top)")
    gain_rays: int = field(16, "rays per side of each candidate view's gain image")
    declutter_radius: float = field(0.08, "when no target gives a grasp, grasp the object with "
                                    "the most points within this distance of it, m")
    propose_chunk: int = field(1024, "propose (perception, views, candidates) for at most this "
                               "many envs at once, in turns over larger batches: bounds the "
                               "memory of batches of thousands; the same proposals to float "
                               "rounding; 0 = all envs at once")

    def __post_init__(self):
        check_choice("LoopConfig.nbv", self.nbv, NBV_MODES)
        check_range("LoopConfig.cloud_points", self.cloud_points, 8, 4096)
        check_range("LoopConfig.cloud_radius", self.cloud_radius, 0.0, 0.4)
        check_range("LoopConfig.gain_rays", self.gain_rays, 2, 128)
        check_range("LoopConfig.declutter_radius", self.declutter_radius, 0.0, 0.4)
        check_range("LoopConfig.propose_chunk", self.propose_chunk, 0, 1 << 20)

    @property
    def grasp_features(self) -> int:
        """Per-grasp scalars the policy sees (``grasp_feat``'s last axis)."""
        return (2 + len(GEOMETRY_FEATURES) * self.grasp_geometry
                + len(SHAPE_FEATURES) * self.shape_features)


def map_envs(fn, chunk: int):
    """``jax.vmap(fn)`` over the leading (env) axis of every argument, computed in turns of at
    most ``chunk`` envs (``jax.lax.map``) where the batch is larger: vmap's values (to float
    rounding: XLA may sum a smaller batch in another order), with the peak memory of ``chunk``
    envs' intermediates. Of T turns, turn t takes envs t, t + T, t + 2T, ...: every turn spans
    the whole batch, so where the env axis is split over devices in blocks each device holds a
    share of every turn. A batch that T does not divide is padded with copies of its last env,
    dropped afterwards. ``chunk`` 0: all envs at once."""
    batched = jax.vmap(fn)

    def mapped(*args):
        B = jax.tree_util.tree_leaves(args)[0].shape[0]
        if chunk <= 0 or B <= chunk:
            return batched(*args)
        turns = -(-B // chunk)
        per = -(-B // turns)

        def split(x):
            x = jnp.concatenate([x, jnp.repeat(x[-1:], per * turns - B, 0)])
            return x.reshape(per, turns, *x.shape[1:]).swapaxes(0, 1)

        out = jax.lax.map(lambda a: batched(*a), jax.tree_util.tree_map(split, args))
        return jax.tree_util.tree_map(
            lambda y: y.swapaxes(0, 1).reshape(per * turns, *y.shape[2:])[:B], out)

    return mapped


@struct.dataclass
class Proposal:
    """What the policy sees in one env, and the view chosen for after the grasp.

    ``cloud`` is the grasp region's local cloud (with ``LoopConfig.cloud_radius`` > 0 every
    observed point within that distance of the region) in world metres minus ``centre``, the
    region's centroid; grasps are world
    frame (rot columns x, closing y, approach z). ``shape`` is each candidate against the
    region's own points, all of them (``dsac.networks.grasp_shape``), whatever the cloud holds.
    """

    cloud: jax.Array  # (C, 3)
    cloud_mask: jax.Array  # (C,)
    centre: jax.Array  # (3,) world, m
    pos: jax.Array  # (K, 3)
    rot: jax.Array  # (K, 3, 3)
    width: jax.Array  # (K,) m
    score: jax.Array  # (K,) generator confidence in [0, 1]
    mask: jax.Array  # (K,) valid candidates
    shape: jax.Array  # (K, 4) grasp_shape against the region's own points
    target: jax.Array  # () object the candidates are on (the target or a neighbour), -1 = none
    view: jax.Array  # () index into the view table of the next view


class ClosedLoop:
    """The env plus everything the loop needs around it, for one object set."""

    def __init__(self, env: GraspEnv, scores: np.ndarray, cfg: LoopConfig = LoopConfig(),
                 grid: raycast.GridConfig = raycast.GridConfig(),
                 grasp: GraspConfig = GraspConfig(), views: ViewConfig = ViewConfig()):
        self.env, self.cfg, self.grid, self.grasp = env, cfg, grid, grasp
        cam = env.world.camera
        table = view_table(views, cam)
        self.view_pos = jnp.asarray(table.positions, jnp.float32)
        self.view_mat = jnp.asarray(table.rotations, jnp.float32)
        self.view_q = jnp.asarray(table.joints, jnp.float32)
        self.start_view = table.start
        self.scores = jnp.asarray(scores, jnp.float32)  # (bank, N) relevance per scene
        self.K = jnp.asarray(cam.intrinsics, jnp.float32)
        self.gain_rays = jnp.asarray(raycast.view_rays(cfg.gain_rays, cam.fovy_deg))
        self.canonical = jnp.asarray(canonical_grasp_points())
        # Traced once and reused by every program that proposes (see GraspEnv.__init__).
        self.propose = jax.jit(self.propose)
        # ``propose`` over a batch of envs (every argument with a leading env axis).
        self.propose_envs = map_envs(self.propose, cfg.propose_chunk)

    @classmethod
    def build(cls, world: World, scenes, env_cfg: EnvConfig = EnvConfig(),
              cfg: LoopConfig = LoopConfig(), grounder=None, **kw) -> ClosedLoop:
        """Env over ``scenes`` (one object set), episodes starting at the highest view."""
        grounder = grounder or MetadataGrounder()
        views = kw.get("views", ViewConfig())
        start_q = view_table(views, world.camera)
        start = start_q.joints[int(np.argmax(start_q.positions[:, 2]))]
        bank_q, bank_t = scene_bank(world, scenes)
        bank_q[:, world.arm_qadr] = start
        scores = np.stack([grounder.scores(sc.keyword, sc.object_names) for sc in scenes])
        return cls(GraspEnv(world, bank_q, bank_t, env_cfg), scores, cfg, **kw)

    @property
    def num_candidates(self) -> int:
        return self.grasp.num_candidates

    def perceive(self, state, rng, nbv=None):
        """Active perception of one env: (volumes dict, chosen view index, view gains (V,)).

        ``nbv``: None uses ``cfg.nbv``; an int (may be traced) indexes ``NBV_MODES``, so one
        compiled loop can run every view rule (both gains are then computed).
        """
        obs = state.obs
        scores = self.scores[state.info["scene"]]
        vol = perception.perceive(obs.depth, obs.seg, self.K, obs.cam_pos, obs.cam_mat, scores,
                                  self.grid)
        fixed = jnp.asarray(self.start_view)
        if nbv is None:
            mode = "joint" if self.cfg.nbv == "fixed" else self.cfg.nbv
            best, gains = perception.next_best_view(rng, vol, self.view_pos, self.view_mat,
                                                    self.gain_rays, self.grid, mode)
            if self.cfg.nbv == "fixed":
                best = fixed
            return vol, best, gains
        joint, g_joint = perception.next_best_view(rng, vol, self.view_pos, self.view_mat,
                                                   self.gain_rays, self.grid, "joint")
        occ, g_occ = perception.next_best_view(rng, vol, self.view_pos, self.view_mat,
                                               self.gain_rays, self.grid, "occlusion")
        rand = jax.random.randint(rng, (), 0, self.view_pos.shape[0])
        best = jnp.stack([joint, occ, rand, fixed])[nbv]
        gains = jnp.where(nbv == 1, g_occ, g_joint)
        return vol, best, gains

    def candidates(self, points, valid, seg_flat, scores, cam_pos, view) -> Proposal:
        """Grasp region, its local cloud and the grasp candidates from world points (P, 3):
        the target's or another matching object's, else a neighbour's (``grasp_regions``)."""
        objects, masks, tiers = grasp_regions(points, valid, seg_flat, scores,
                                              self.env.world.num_objects,
                                              self.cfg.declutter_radius)
        pick, pos, rot, width, score, mask = best_region(points, valid, masks, tiers, cam_pos,
                                                         self.grasp)
        tgt, region = objects[pick], masks[pick]
        n = jnp.maximum(jnp.sum(region), 1)
        centre = jnp.sum(jnp.where(region[:, None], points, 0.0), 0) / n
        sampled = region
        if self.cfg.cloud_radius > 0:
            near = jnp.sum((points - centre) ** 2, -1) < self.cfg.cloud_radius ** 2
            sampled = region | (valid & near)
        idx = farthest_point_sampling(points, sampled, self.cfg.cloud_points)
        cloud = jnp.where(sampled[idx, None], points[idx] - centre, 0.0)
        shape = grasp_shape(pos, rot, points, region)
        return Proposal(cloud, sampled[idx], centre, pos, rot, width, score, mask, shape, tgt,
                        jnp.asarray(view).astype(jnp.int32))

    def propose(self, state, rng, nbv=None) -> Proposal:
        """Perception, target, candidates and next view for one env's current observation."""
        vol, best, _ = self.perceive(state, rng, nbv)
        return self.candidates(vol["points"], vol["valid"], state.obs.seg.reshape(-1),
                               self.scores[state.info["scene"]], state.obs.cam_pos, best)

    def propose_scan(self, state, scan_views, rng) -> Proposal:
        """The multi-view baseline: observe from every view in ``scan_views`` (indices into the
        view table), fuse the clouds, propose on the fused cloud; the next view is the first.

        Each view's depth carries the camera's noise (``rng``), as every other observation
        does: noise-free, a scan whose best candidate was infeasible (which leaves the scene
        as it was) proposed the very same candidate at every later cycle of the episode."""
        def look(q, key):
            d = state.data.replace(qpos=state.data.qpos.at[self.env.arm_qadr].set(q))
            o = self.env.observe(d, key)
            pts, valid = raycast.depth_to_points(o.depth, self.K, o.cam_pos, o.cam_mat)
            return pts, valid, o.seg.reshape(-1), o.cam_pos

        keys = jax.random.split(rng, scan_views.shape[0])
        pts, valid, seg, cams = jax.vmap(look)(self.view_q[scan_views], keys)
        return self.candidates(pts.reshape(-1, 3), valid.reshape(-1), seg.reshape(-1),
                               self.scores[state.info["scene"]], cams.mean(0), scan_views[0])

    def action(self, prop: Proposal, k) -> GraspAction:
        """Candidate ``k`` as the env's action (no grasp if there is no valid candidate)."""
        return GraspAction(pos=prop.pos[k], rot=prop.rot[k], width=prop.width[k],
                           view_q=self.view_q[prop.view], execute=jnp.any(prop.mask))

    def policy_obs(self, prop: Proposal) -> dict:
        """The DSAC networks' inputs (batched Proposal -> batched dict; see dsac.agent)."""
        def one(p):
            pos = p.pos - p.centre
            pts = grasp_as_points(pos, p.rot, p.width, self.canonical)
            feat = [p.width[:, None]]
            if self.cfg.grasp_geometry:
                feat.append(grasp_geometry(pos, p.rot, p.width, p.cloud, p.cloud_mask))
            if self.cfg.shape_features:
                feat.append(p.shape)
            feat.append(p.score[:, None])  # last: the confidence prior reads it there
            return {"cloud": p.cloud, "cloud_mask": p.cloud_mask, "grasp_pts": pts,
                    "grasp_feat": jnp.concatenate(feat, -1), "mask": p.mask}

        return jax.vmap(one)(prop)
