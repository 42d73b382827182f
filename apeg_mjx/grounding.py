"""Grounding: instruction + visible object masks -> a relevance score per object, and heatmap H.

The paper scores object crops with CLIP (cosine similarity of image and text features). No CLIP
weights can be installed offline, so the default grounder is honest about what it is: graded
scores from the simulator's ground-truth masks and each model's metadata. An object matching the
keyword scores 1; any other scores 0.1 + 0.6 x its best keyword-set Jaccard similarity to the
models that match (so a pear ranks above a mug for "fruit", and unrelated objects stay above zero,
as CLIP similarities do). A CLIP grounder can replace it behind the same ``scores`` method.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from apeg_mjx.scene_gen.catalog import Catalog, builtin_catalog

BASE_SCORE = 0.1  # relevance of an object sharing nothing with the keyword's models
RELATED_WEIGHT = 0.6


class MetadataGrounder:
    """Offline grounding from catalog metadata (the default; see the module docstring)."""

    def __init__(self, catalog: Catalog | None = None):
        self.catalog = catalog or builtin_catalog()

    def scores(self, keyword: str, object_names) -> np.ndarray:
        """Relevance in [0, 1] of each named object for ``keyword`` (N,)."""
        matching = [set(m.keywords) for m in self.catalog.matching(keyword)]
        out = []
        for name in object_names:
            model = self.catalog[name]
            if model.matches(keyword):
                out.append(1.0)
                continue
            kw = set(model.keywords)
            sim = max((len(kw & m) / len(kw | m) for m in matching), default=0.0)
            out.append(BASE_SCORE + RELATED_WEIGHT * sim)
        return np.asarray(out, np.float32)


def heatmap(seg, object_scores):
    """H: each visible object's score on its mask pixels, 0 on the table and no-return pixels."""
    return jnp.where(seg >= 0, jnp.asarray(object_scores)[jnp.maximum(seg, 0)], 0.0)


def _visible_counts(valid, seg_flat, num_objects: int):
    """Valid points seen of each object (N,)."""
    return jnp.zeros(num_objects, jnp.int32).at[jnp.maximum(seg_flat, 0)].add(
        (valid & (seg_flat >= 0)).astype(jnp.int32))


def target_region(points, valid, seg_flat, object_scores, num_objects: int):
    """The top-ranked visible object and its local cloud (a mask over the image's points).

    Ranked by relevance score; among equally relevant objects (several match the keyword) the
    one with the most visible points, the easiest to grasp and to see.
    Returns (object index, -1 if no object is visible; mask (P,) of its valid points).
    """
    seen = _visible_counts(valid, seg_flat, num_objects)
    scores = jnp.asarray(object_scores)
    top = jnp.max(jnp.where(seen > 0, scores, -jnp.inf))
    tier = (seen > 0) & (scores >= top - 1e-6)
    best = jnp.where(jnp.any(seen > 0), jnp.argmax(jnp.where(tier, seen, -1)), -1)
    return best, valid & (seg_flat == best)


def grasp_regions(points, valid, seg_flat, object_scores, num_objects: int,
                  declutter_radius: float):
    """The regions the grasp module chooses from (``grasping.best_region``), with their tiers:

    0. the target region (``target_region``), tier 0;
    1. the next equally relevant visible object (another object matching the keyword), tier 0;
    2. the object (not 0) with the most points within ``declutter_radius`` (m, world) of the
       target's centroid, tier 1, used when no target gives a grasp: clearing a neighbour is
       how a blocked or hidden target is reached.
    Returns (object index (3,), -1 where there is none; masks (3, P) of their valid points;
    tiers (3,)).
    Regions 1 and 2 keep an episode moving where the target alone gives no grasp: a scene that
    no grasp changes is never revealed.
    """
    seen = _visible_counts(valid, seg_flat, num_objects)
    scores = jnp.asarray(object_scores)
    first, region0 = target_region(points, valid, seg_flat, object_scores, num_objects)
    ids = jnp.arange(num_objects)
    same = (seen > 0) & (ids != first) & (scores >= scores[jnp.maximum(first, 0)] - 1e-6)
    second = jnp.where(jnp.any(same) & (first >= 0), jnp.argmax(jnp.where(same, seen, -1)), -1)
    n0 = jnp.maximum(jnp.sum(region0), 1)
    centre = jnp.sum(jnp.where(region0[:, None], points, 0.0), 0) / n0
    near = valid & (seg_flat >= 0) & (seg_flat != first) & \
        (jnp.sum((points - centre) ** 2, -1) <= declutter_radius ** 2)
    close = _visible_counts(near, seg_flat, num_objects)
    blocker = jnp.where(jnp.any(close > 0) & (first >= 0), jnp.argmax(close), -1)
    objects = jnp.stack([first, second, blocker])
    masks = valid[None] & (seg_flat[None] == objects[:, None]) & (objects[:, None] >= 0)
    return objects, masks, jnp.array([0, 0, 1], jnp.int32)
