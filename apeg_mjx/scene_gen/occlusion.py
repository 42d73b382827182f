"""How hidden a scene's targets are from a viewpoint: the initial occlusion rate of Fig. 5."""

from __future__ import annotations

import mujoco
import numpy as np

from apeg_mjx.scene_gen.assets import object_asset
from apeg_mjx.scene_gen.catalog import Catalog, builtin_catalog
from apeg_mjx.scene_gen.collision import _quat_to_mat
from apeg_mjx.scene_gen.scene import COLLISION_GROUP, Scene, body_name, build_spec


def target_occlusion(scene: Scene, catalog: Catalog | None = None,
                     eye=(0.0, 0.0, 0.8), samples_per_target: int = 300) -> float:
    """Occlusion rate of the instruction's targets seen from ``eye`` (world, m), in [0, 1].

    Surface points of each target (its mesh vertices at the settled pose) are cast at from the
    eye with ``mj_ray`` over the collision primitives; a point is occluded when another object is
    hit more than 5 mm before it. A target's rate is its share of occluded points; the scene's is
    the least occluded target's (one visible target is enough to find one). Points facing away
    from the eye count as neither.
    """
    catalog = catalog or builtin_catalog()
    model = build_spec(scene, catalog, visual_meshes=False).compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    eye = np.asarray(eye, np.float64)
    groups = np.zeros(6, np.uint8)
    groups[COLLISION_GROUP] = 1
    geom_id = np.zeros(1, np.int32)
    rng = np.random.default_rng(0)
    rates = []
    for t in scene.target_ids:
        mesh = object_asset(catalog[scene.object_names[t]]).mesh
        R = _quat_to_mat(scene.poses[t, 3:])
        pts = mesh.vertices @ R.T + scene.poses[t, :3]
        normals = mesh.vertex_normals @ R.T
        facing = np.einsum("ij,ij->i", normals, eye - pts) > 0
        pts = pts[facing]
        if len(pts) > samples_per_target:
            pts = pts[rng.choice(len(pts), samples_per_target, replace=False)]
        body = model.body(body_name(t)).id
        hidden = 0
        for p in pts:
            vec = p - eye
            dist = np.linalg.norm(vec)
            hit = mujoco.mj_ray(model, data, eye, vec / dist, groups, 0, -1, geom_id)
            if hit >= 0 and hit < dist - 0.005 and model.geom_bodyid[geom_id[0]] != body:
                hidden += 1
        rates.append(hidden / max(len(pts), 1))
    return float(min(rates)) if rates else 1.0
