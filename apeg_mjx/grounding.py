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


def target_region(points, valid, seg_flat, object_scores, num_objects: int):
    """The top-ranked visible object and its local cloud (a mask over the image's points).

    Returns (object index, -1 if no object is visible; mask (P,) of its valid points).
    """
    seen = jnp.zeros(num_objects, jnp.int32).at[jnp.maximum(seg_flat, 0)].add(
        (valid & (seg_flat >= 0)).astype(jnp.int32))
    ranked = jnp.where(seen > 0, jnp.asarray(object_scores), -jnp.inf)
    best = jnp.argmax(ranked)
    best = jnp.where(jnp.any(seen > 0), best, -1)
    return best, valid & (seg_flat == best)
