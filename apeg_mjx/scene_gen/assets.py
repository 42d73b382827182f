"""From a catalog model to everything a scene needs: mesh, convex parts, primitives, inertia."""

from __future__ import annotations

import dataclasses
import functools
import json

import numpy as np
import trimesh

from apeg_mjx.io_utils import atomic_write_text
from apeg_mjx.scene_gen import collision
from apeg_mjx.scene_gen.catalog import ObjectModel, model_mesh
from apeg_mjx.scene_gen.decompose import (
    CoacdParams,
    decompose,
    find_cached,
    mesh_key,
    user_cache_dir,
)

FIT_VERSION = "1"  # bump when collision.fit_primitives changes: old cached fits are then unused


@dataclasses.dataclass(frozen=True)
class ObjectAsset:
    """A model ready for simulation. All in the object frame (origin at the centre of mass), SI.

    ``full_inertia`` is (Ixx, Iyy, Izz, Ixy, Ixz, Iyz) about the centre of mass, kg m^2, from the
    mesh's true shape and the model's density (not from the primitives).
    """

    model: ObjectModel
    mesh: trimesh.Trimesh
    parts: tuple[np.ndarray, ...]
    primitives: tuple[collision.Primitive, ...]
    fit_iou: float
    mass: float
    full_inertia: tuple[float, float, float, float, float, float]
    from_cache: bool

    @property
    def extents(self) -> np.ndarray:
        return self.mesh.extents

    def summary(self) -> dict:
        """JSON-ready metadata and geometry figures (the catalog listing)."""
        m = self.model
        kinds = [p.kind for p in self.primitives]
        return {
            "name": m.name, "keywords": list(m.keywords), "label": m.label,
            "class": m.object_class, "colour": m.colour, "shape": m.shape,
            "functions": list(m.functions), "source": m.source,
            "extents_m": [round(float(e), 4) for e in np.sort(self.extents)],
            "mass_kg": round(self.mass, 4), "density_kg_m3": m.density,
            "concave": m.concave, "convex_parts": len(self.parts),
            "primitives": {k: kinds.count(k) for k in collision.KINDS if k in kinds},
            "fit_iou": round(self.fit_iou, 3),
        }


def _fit(mesh, parts, key: str, write_to) -> tuple[tuple[collision.Primitive, ...], float]:
    """Primitives and fit IoU, from the fit cache (JSON, exact floats) or computed and stored."""
    filename = f"{key}-fit{FIT_VERSION}.json"
    path = find_cached("fits", filename)
    if path is not None:
        d = json.loads(path.read_text())
        prims = tuple(collision.Primitive(p["kind"], tuple(p["size"]), tuple(p["pos"]),
                                          tuple(p["quat"])) for p in d["primitives"])
        return prims, float(d["fit_iou"])
    prims = collision.fit_primitives(mesh, parts)
    iou = collision.fit_iou(mesh, prims)
    folder = write_to / "fits" if write_to is not None else user_cache_dir("fits")
    atomic_write_text(folder / filename, json.dumps(
        {"fit_iou": iou, "primitives": [dataclasses.asdict(p) for p in prims]}, indent=1))
    return prims, iou


def build_asset(model: ObjectModel, params: CoacdParams = CoacdParams(), write_to=None
                ) -> ObjectAsset:
    """Mesh, convex parts (coacd for concave models), fitted primitives, mass and inertia.

    Decompositions and fits are cached (see ``decompose``); ``write_to`` names the data folder
    that misses go to (the package's own when building the shipped cache).
    """
    mesh = model_mesh(model)
    if model.concave:
        parts, hit = decompose(mesh, params, write_to=write_to)
    else:
        parts, hit = [np.asarray(mesh.convex_hull.vertices)], True
    prims, iou = _fit(mesh, parts, mesh_key(mesh, params), write_to)
    mass = float(abs(mesh.volume) * model.density)
    I = np.asarray(mesh.moment_inertia) * model.density  # trimesh uses density 1 by default
    full = (I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2])
    return ObjectAsset(model, mesh, tuple(parts), prims, iou, mass,
                       tuple(float(x) for x in full), hit)


@functools.lru_cache(maxsize=None)
def object_asset(model: ObjectModel) -> ObjectAsset:
    """The asset of ``model`` with default coacd parameters, memoised per process."""
    return build_asset(model)
