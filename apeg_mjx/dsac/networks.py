"""Grasp-wise networks (paper Sec. IV-D), flax.linen.

Inputs per state (shapes without the batch axis):
- ``cloud`` (N, 3): the target region's local point cloud, world metres, centred by the caller
  (subtract the region centre); ``cloud_mask`` (N,) real points.
- ``grasp_pts`` (K, P, 3): each grasp as P points ("grasp as points", GAP-RL), in the same
  centred frame; ``grasp_feat`` (K, F): per-grasp scalars (width, with
  ``LoopConfig.grasp_geometry`` the ``grasp_geometry`` features, with
  ``LoopConfig.shape_features`` the ``grasp_shape`` ones, and last the confidence);
  ``mask`` (K,).

Encoders: PointNet (shared per-point MLP, max pool) over each grasp's points; DGCNN (two
EdgeConv layers on k nearest neighbours) over the cloud for local features and a max-pooled
global feature. Token k = [PointNet(grasp k), global cloud feature, local feature of the cloud
point nearest grasp k's centre, grasp_feat k] -> Dense -> transformer encoder (masked self-
attention) -> ``head`` outputs per token: 1 policy logit, or 1 Q value (the twin critics are two
independent networks, ``TwinQ``).
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

GRASP_SIGMA = 0.0425 / 3  # m, GAP-RL's Gaussian spread of the grasp points
GRASP_POINTS = 20


def canonical_grasp_points(num: int = GRASP_POINTS, seed: int = 0) -> np.ndarray:
    """(P, 3) fixed offsets ~ N(0, sigma^2), in the gripper frame (x, closing y, approach z)."""
    return np.random.default_rng(seed).normal(scale=GRASP_SIGMA, size=(num, 3)).astype(np.float32)


def grasp_as_points(pos, rot, width, canonical):
    """(K, P, 3): the canonical points stretched along the closing axis by the grasp width
    (relative to the full 85 mm stroke) and moved by each grasp pose (pos (K, 3), rot (K, 3, 3))."""
    stretch = jnp.stack([jnp.ones_like(width), 0.5 + width / 0.085, jnp.ones_like(width)], -1)
    local = canonical[None] * stretch[:, None, :]
    return jnp.einsum("kij,kpj->kpi", rot, local) + pos[:, None, :]


GEOMETRY_FEATURES = ("approach down", "height over centre", "distance to centre",
                     "points between pads", "points in finger paths", "points at palm")


def grasp_geometry(pos, rot, width, cloud, cloud_mask):
    """(K, 6) per-grasp geometry (``GEOMETRY_FEATURES``) against the local cloud: how vertical
    the approach is (1 = straight down), the pinch point's height over and horizontal distance
    from the cloud's centre (m; ``pos`` and ``cloud`` in the same centred world frame), and
    log(1 + count) of the cloud's points where the gripper goes, in the grasp frame (x, closing
    y, approach z; pads about 22 x 38 mm): between the pads, in the open fingers' paths (out to
    55 mm), at the palm (25-70 mm behind the pinch point). The counts see neighbours only
    where the cloud holds them (``LoopConfig.cloud_radius`` > 0)."""
    local = jnp.einsum("kji,kcj->kci", rot, cloud[None] - pos[:, None])
    x, y, z = local[..., 0], local[..., 1], local[..., 2]
    seen = cloud_mask[None]
    pads = seen & (jnp.abs(x) < 0.011) & (jnp.abs(z) < 0.019)
    inside = jnp.abs(y) < width[:, None] / 2
    between = pads & inside
    paths = pads & ~inside & (jnp.abs(y) < 0.055)
    palm = seen & (jnp.abs(x) < 0.03) & (jnp.abs(y) < 0.05) & (z > -0.07) & (z < -0.025)
    count = lambda m: jnp.log1p(jnp.sum(m, -1).astype(pos.dtype))  # noqa: E731
    return jnp.stack([-rot[:, 2, 2], pos[:, 2], jnp.linalg.norm(pos[:, :2], axis=-1),
                      count(between), count(paths), count(palm)], -1)


SHAPE_FEATURES = ("closing along the long axis", "off centre along the long axis",
                  "approach along the thin axis", "pinch below the top")


def grasp_shape(pos, rot, points, region):
    """(K, 4) each grasp against its object's shape (``SHAPE_FEATURES``), from the grasp
    region's own points: with e1 >= e2 >= e3 the principal axes of the points where ``region``
    (P,) holds, |closing axis . e1|, |(pinch - centroid) . e1| over the points' standard
    deviation along e1 (unit-free), |approach axis . e3|, and the region's highest point minus
    the pinch point's height (m). ``pos`` (K, 3), ``rot`` (K, 3, 3) and ``points`` (P, 3) in
    one frame with z up. Object-generic (a long or flat object's grasps told apart by how
    they meet it), unlike which object it is."""
    w = region.astype(points.dtype)
    n = jnp.maximum(jnp.sum(w), 1.0)
    mean = jnp.sum(points * w[:, None], 0) / n
    d = (points - mean) * w[:, None]
    var, axes = jnp.linalg.eigh(d.T @ d / n)  # ascending
    e1, e3 = axes[:, 2], axes[:, 0]
    spread = jnp.sqrt(jnp.maximum(var[2], 1e-8))
    top = jnp.max(jnp.where(region, points[:, 2], -jnp.inf))
    top = jnp.where(jnp.any(region), top, mean[2])
    return jnp.stack([jnp.abs(rot[:, :, 1] @ e1), jnp.abs((pos - mean) @ e1) / spread,
                      jnp.abs(rot[:, :, 2] @ e3), top - pos[:, 2]], -1)


def standardise_features(grasp_feat, mask):
    """(K, F) each grasp feature minus its mean over one state's valid candidates, over their
    standard deviation (+1e-3): unit-free, so one learning rate suits metres, counts and
    scores, and only differences between a state's candidates remain."""
    m = mask[:, None].astype(grasp_feat.dtype)
    n = jnp.maximum(jnp.sum(m), 1.0)
    mean = jnp.sum(grasp_feat * m, 0) / n
    sd = jnp.sqrt(jnp.sum(((grasp_feat - mean) * m) ** 2, 0) / n)
    return jnp.where(mask[:, None], (grasp_feat - mean) / (sd + 1e-3), 0.0)


class PointNet(nn.Module):
    features: tuple[int, ...] = (64, 128)

    @nn.compact
    def __call__(self, pts):  # (..., P, 3) -> (..., F)
        x = pts
        for f in self.features:
            x = nn.relu(nn.Dense(f)(x))
        return jnp.max(x, axis=-2)


class EdgeConv(nn.Module):
    features: int
    k: int

    @nn.compact
    def __call__(self, x, pos, mask):  # x (N, C), pos (N, 3), mask (N,)
        d2 = jnp.sum((pos[:, None] - pos[None]) ** 2, -1)
        d2 = jnp.where(mask[None, :], d2, jnp.inf)
        _, nbr = jax.lax.top_k(-d2, self.k)  # (N, k) nearest real points
        xi = jnp.broadcast_to(x[:, None, :], (x.shape[0], self.k, x.shape[1]))
        xj = x[nbr]
        e = nn.relu(nn.Dense(self.features)(jnp.concatenate([xi, xj - xi], -1)))
        return jnp.max(e, axis=1)


class DGCNN(nn.Module):
    k: int = 8
    features: tuple[int, ...] = (64, 64)

    @nn.compact
    def __call__(self, cloud, mask):  # -> local (N, F), global (F,)
        x = cloud
        for f in self.features:
            x = EdgeConv(f, self.k)(x, cloud, mask)
        glob = jnp.max(jnp.where(mask[:, None], x, -jnp.inf), axis=0)
        glob = jnp.where(jnp.any(mask), glob, 0.0)
        return x, glob


class GraspNet(nn.Module):
    """Per-grasp outputs (K,) for one state: policy logits or Q values (masked tokens are
    still computed; losses and sampling mask them).

    With ``confidence_prior`` (the actor's), the output is a learned residual over the
    generator's confidence: ``head(token_k) + w * grasp_feat[k, -1]``, the last layer of the head
    starting at zero and ``w`` a parameter (``params["confidence_prior"]``, starting at the given
    value), so an untrained actor ranks candidates as the confidence pick does and training
    moves it from there.

    With ``feature_path`` > 0, a linear path from the state-standardised grasp features
    (``standardise_features``) is added to the output, starting at zero; the value is its gain,
    a learning-rate multiplier of the path under Adam. It is the low-capacity route that a
    logistic regression on these features shows to carry to unseen arrangements, where the
    encoder alone memorises its training cases. ``encoder=False`` leaves only that path and the
    prior (a linear policy over the grasp features)."""

    width: int = 128
    layers: int = 2
    heads: int = 4
    confidence_prior: float | None = None
    feature_path: float = 0.0
    encoder: bool = True

    @nn.compact
    def __call__(self, cloud, cloud_mask, grasp_pts, grasp_feat, mask):
        path = 0.0
        if self.feature_path > 0:
            z = standardise_features(grasp_feat, mask)
            path = self.feature_path * nn.Dense(1, kernel_init=nn.initializers.zeros,
                                                name="feature_path")(z)[:, 0]
        if not self.encoder:
            w = self.param("confidence_prior", nn.initializers.constant(
                self.confidence_prior or 0.0), ())
            return path + w * grasp_feat[:, -1]
        local, glob = DGCNN()(cloud, cloud_mask)
        g = PointNet()(grasp_pts)  # (K, F)
        centres = jnp.mean(grasp_pts, axis=1)
        d2 = jnp.sum((centres[:, None] - cloud[None]) ** 2, -1)
        nearest = jnp.argmin(jnp.where(cloud_mask[None], d2, jnp.inf), axis=1)
        tok = jnp.concatenate([g, jnp.broadcast_to(glob, (g.shape[0], glob.shape[0])),
                               local[nearest], grasp_feat], -1)
        x = nn.Dense(self.width)(tok)
        attn_mask = nn.make_attention_mask(mask, mask)
        for _ in range(self.layers):
            y = nn.LayerNorm()(x)
            x = x + nn.MultiHeadDotProductAttention(num_heads=self.heads)(y, y, mask=attn_mask)
            y = nn.LayerNorm()(x)
            x = x + nn.Dense(self.width)(nn.relu(nn.Dense(2 * self.width)(y)))
        if self.confidence_prior is None:
            return nn.Dense(1)(nn.relu(nn.Dense(self.width)(x)))[:, 0] + path
        # the output layer is created before the hidden one, as above: the same names
        out = nn.Dense(1, kernel_init=nn.initializers.zeros)
        residual = out(nn.relu(nn.Dense(self.width)(x)))[:, 0]
        w = self.param("confidence_prior", nn.initializers.constant(self.confidence_prior), ())
        return residual + w * grasp_feat[:, -1] + path


class TwinQ(nn.Module):
    """Two independent Q networks: (q1, q2), each (K,); ``feature_path`` and ``encoder`` as
    ``GraspNet``'s."""

    feature_path: float = 0.0
    encoder: bool = True

    @nn.compact
    def __call__(self, *inputs):
        net = dict(feature_path=self.feature_path, encoder=self.encoder)
        return GraspNet(name="q1", **net)(*inputs), GraspNet(name="q2", **net)(*inputs)
