"""A picture of a scene with matplotlib (no OpenGL needed): an oblique and a top-down view.

The object meshes are placed at their poses, projected orthographically, shaded by a directional
light and drawn back to front (painter's algorithm). Targets are outlined in black.
"""

from __future__ import annotations

import io
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402

from apeg_mjx.io_utils import atomic_write_bytes  # noqa: E402
from apeg_mjx.scene_gen.assets import object_asset  # noqa: E402
from apeg_mjx.scene_gen.catalog import Catalog, builtin_catalog  # noqa: E402
from apeg_mjx.scene_gen.collision import _quat_to_mat  # noqa: E402
from apeg_mjx.scene_gen.scene import Scene  # noqa: E402

_LIGHT = np.array([0.3, -0.4, 0.87]) / np.linalg.norm([0.3, -0.4, 0.87])


def _view_axes(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Rows: image right, image up, toward the viewer (world frame)."""
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    back = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    right = np.cross([0.0, 0.0, 1.0], back)
    right = right / np.linalg.norm(right) if np.linalg.norm(right) > 1e-9 else np.array([1.0, 0, 0])
    up = np.cross(back, right)
    return np.stack([right, up, back])


def _draw(ax, scene: Scene, catalog: Catalog, axes: np.ndarray, title: str) -> None:
    polys, depth, colours, edges = [], [], [], []
    half = 0.5 * scene.workspace_size
    table = np.array([[-0.3, -0.3, 0], [0.3, -0.3, 0], [0.3, 0.3, 0], [-0.3, 0.3, 0]])
    ws = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]])
    for quad, col in ((table, (0.80, 0.72, 0.60)), (ws, (0.72, 0.63, 0.50))):
        p = quad @ axes.T
        polys.append(p[:, :2])
        depth.append(-1e3 + (0 if col[0] < 0.8 else -1))
        colours.append((*col, 1.0))
        edges.append("none")
    targets = set(scene.target_ids)
    for i, (name, pose) in enumerate(zip(scene.object_names, scene.poses)):
        asset = object_asset(catalog[name])
        R = _quat_to_mat(pose[3:])
        world = asset.mesh.vertices @ R.T + pose[:3]
        tri = world[asset.mesh.faces]
        normals = asset.mesh.face_normals @ R.T
        cam = tri @ axes.T
        facing = normals @ axes[2] > 0
        shade = 0.35 + 0.65 * np.clip(normals @ _LIGHT, 0.0, 1.0)
        rgb = np.clip(np.array(asset.model.rgba[:3])[None] * shade[:, None], 0, 1)
        for k in np.nonzero(facing)[0]:
            polys.append(cam[k, :, :2])
            depth.append(cam[k, :, 2].mean())
            colours.append((*rgb[k], 1.0))
            # Non-targets get edges in their face colour: hides the anti-aliasing seams.
            edges.append((0, 0, 0, 1) if i in targets else (*rgb[k], 1.0))
    order = np.argsort(depth)
    pc = PolyCollection([polys[k] for k in order], facecolors=[colours[k] for k in order],
                        edgecolors=[edges[k] for k in order], linewidths=0.15)
    ax.add_collection(pc)
    allp = np.concatenate(polys)
    ax.set_xlim(allp[:, 0].min() - 0.01, allp[:, 0].max() + 0.01)
    ax.set_ylim(allp[:, 1].min() - 0.01, allp[:, 1].max() + 0.01)
    ax.set_aspect("equal")
    ax.set_axis_off()
    ax.set_title(title, fontsize=9)


def render_png_bytes(scene: Scene, catalog: Catalog | None = None, dpi: int = 110) -> bytes:
    catalog = catalog or builtin_catalog()
    fig, axs = plt.subplots(1, 2, figsize=(11, 5.2))
    _draw(axs[0], scene, catalog, _view_axes(-60.0, 35.0), "oblique view")
    _draw(axs[1], scene, catalog, _view_axes(-90.0, 90.0), "top view (targets outlined)")
    names = ", ".join(f"{i}:{scene.object_names[i]}" for i in scene.target_ids)
    fig.suptitle(f'"{scene.instruction}"  -  {len(scene.object_names)} objects, targets {names}',
                 fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    # No timestamps or software tags in the PNG: the same scene gives the same bytes.
    fig.savefig(buf, format="png", dpi=dpi, metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def render_png(scene: Scene, path, catalog: Catalog | None = None) -> pathlib.Path:
    return atomic_write_bytes(path, render_png_bytes(scene, catalog))
