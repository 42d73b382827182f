"""A user's own mesh folder (YCB, GraspNet, scans...) as a catalog, through the same pipeline.

The folder holds mesh files (OBJ, STL, PLY, GLB/GLTF, OFF) and ``catalog.json``::

    {"models": [
      {"file": "011_banana.obj", "name": "ycb_banana", "label": "banana", "class": "fruit",
       "colour": "yellow", "shape": "long", "functions": ["eat"],
       "keywords": ["ycb"], "density": 900, "scale": 1.0, "concave": true}
    ]}

Required: file, name, label, class, colour, shape (class, colour and shape from the built-in
vocabularies in ``catalog.py``). Optional: functions ([]), keywords (extra ones, []), density in
kg/m^3 (500), scale to metres (1.0; 0.001 for meshes in millimetres), concave (decided from the
mesh: volume below 90 % of its convex hull's).
"""

from __future__ import annotations

import functools
import json
import pathlib

import numpy as np
import trimesh

from apeg_mjx.scene_gen.catalog import Catalog, ObjectModel, validate_model

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")
MIN_EXTENT, MAX_EXTENT = 0.01, 0.5  # m: the largest side of a user's model must lie in here
METADATA_FILE = "catalog.json"
_REQUIRED = ("file", "name", "label", "class", "colour", "shape")
_OPTIONAL = ("functions", "keywords", "density", "scale", "concave")


class CatalogError(ValueError):
    """A user model or metadata file that cannot be used: names the file and the problem."""


def load_mesh_file(path: pathlib.Path, scale: float = 1.0) -> trimesh.Trimesh:
    """Read, repair if needed and check one mesh file; metres after ``scale``."""
    if not path.is_file():
        raise CatalogError(f"mesh file {path}: does not exist")
    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as e:  # trimesh raises many kinds on bad files
        raise CatalogError(f"mesh file {path}: unreadable ({type(e).__name__}: {e})") from e
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0 or len(mesh.vertices) < 4:
        raise CatalogError(f"mesh file {path}: empty (no triangles)")
    bad = np.flatnonzero(~np.all(np.isfinite(mesh.vertices), axis=1))
    if len(bad):  # trimesh's processing would drop them silently
        raise CatalogError(f"mesh file {path}: {len(bad)} vertices are not finite numbers "
                           f"(first: vertex {int(bad[0])})")
    mesh.process()
    mesh.apply_scale(scale)
    if not mesh.is_watertight:
        mesh.merge_vertices()
        mesh.update_faces(mesh.nondegenerate_faces())
        mesh.update_faces(mesh.unique_faces())
        trimesh.repair.fill_holes(mesh)
        trimesh.repair.fix_normals(mesh)
        if not mesh.is_watertight:
            open_edges = int(np.count_nonzero(
                trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1) >= 0))
            raise CatalogError(f"mesh file {path}: not watertight and not repairable "
                               f"({open_edges} open edges after merging vertices and filling "
                               f"holes)")
    trimesh.repair.fix_normals(mesh)
    ext = mesh.extents
    if not (np.all(np.isfinite(ext)) and MIN_EXTENT <= ext.max() <= MAX_EXTENT):
        raise CatalogError(
            f"mesh file {path}: absurd size: extents {np.round(ext, 4).tolist()} m after scale "
            f"{scale}; the largest side must lie in [{MIN_EXTENT}, {MAX_EXTENT}] m (set 'scale', "
            f"e.g. 0.001 for millimetres)")
    if mesh.volume <= 0:
        raise CatalogError(f"mesh file {path}: encloses no volume ({mesh.volume:.3g} m^3)")
    return mesh


def _entry_model(folder: pathlib.Path, meta_path: pathlib.Path, k: int, entry) -> ObjectModel:
    where = f"{meta_path}, models[{k}]"
    if not isinstance(entry, dict):
        raise CatalogError(f"{where}: must be an object with fields {_REQUIRED}")
    missing = [f for f in _REQUIRED if f not in entry]
    unknown = [f for f in entry if f not in _REQUIRED + _OPTIONAL]
    if missing or unknown:
        raise CatalogError(f"{where}: missing fields {missing}, unknown fields {unknown}; "
                           f"required {_REQUIRED}, optional {_OPTIONAL}")
    for name in ("functions", "keywords"):
        value = entry.get(name, [])
        if not isinstance(value, list) or not all(isinstance(w, str) and w for w in value):
            raise CatalogError(f"{where}: {name} must be a list of words, e.g. [\"eat\"], got "
                               f"{value!r}")
    for name in _REQUIRED:
        if not isinstance(entry[name], str) or not entry[name].strip():
            raise CatalogError(f"{where}: {name} must be a non-empty string, got {entry[name]!r}")
    if "concave" in entry and not isinstance(entry["concave"], bool):
        raise CatalogError(f"{where}: concave must be true or false, got {entry['concave']!r}")
    if not all(c.isalnum() or c in "_-." for c in entry["name"]) or entry["name"][0] == "#":
        raise CatalogError(f"{where}: name {entry['name']!r} must be letters, digits, '_', '-' "
                           "or '.' (case files hold it as one word)")
    path = folder / str(entry["file"])
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise CatalogError(f"{where}: file {path.name!r} is not one of {MESH_SUFFIXES}")
    try:
        scale = float(entry.get("scale", 1.0))
        density = float(entry.get("density", 500.0))
        if isinstance(entry.get("scale"), (bool, str)) or isinstance(entry.get("density"),
                                                                     (bool, str)):
            raise TypeError
    except (TypeError, ValueError):
        raise CatalogError(f"{where}: scale and density must be numbers") from None
    if not 1e-5 <= scale <= 1e3:
        raise CatalogError(f"{where}: scale={scale} outside [1e-05, 1000]")
    mesh = load_mesh_file(path, scale)
    concave = entry.get("concave")
    if concave is None:
        concave = bool(mesh.volume < 0.9 * mesh.convex_hull.volume)
    model = ObjectModel(
        name=str(entry["name"]), label=str(entry["label"]), object_class=str(entry["class"]),
        colour=str(entry["colour"]), shape=str(entry["shape"]),
        functions=tuple(entry.get("functions", ())), density=density,
        build=functools.partial(load_mesh_file, path, scale), concave=bool(concave),
        source=str(path), extra_keywords=tuple(str(w) for w in entry.get("keywords", ())))
    try:
        validate_model(model)
    except ValueError as e:
        raise CatalogError(f"{where}: {e}") from None
    return model


def load_user_catalog(folder) -> Catalog:
    """The models described by ``folder/catalog.json``; every mesh is read and checked now."""
    folder = pathlib.Path(folder)
    meta_path = folder / METADATA_FILE
    if not meta_path.is_file():
        raise CatalogError(f"{meta_path}: metadata file not found (a user catalog folder needs "
                           f"{METADATA_FILE} beside its meshes)")
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CatalogError(f"{meta_path}: not valid JSON ({e})") from e
    entries = meta.get("models") if isinstance(meta, dict) else None
    if not isinstance(entries, list) or not entries:
        raise CatalogError(f"{meta_path}: needs a non-empty list under 'models'")
    models = tuple(_entry_model(folder, meta_path, k, e) for k, e in enumerate(entries))
    try:
        return Catalog(models)
    except ValueError as e:
        raise CatalogError(f"{meta_path}: {e}") from None
