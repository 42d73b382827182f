"""Convex decomposition with coacd, cached on disk by mesh hash and parameters.

Lookup order: the decompositions shipped inside the package (``data/coacd/``, made by
``python -m apeg_mjx.scene_gen --build-cache``), then the user cache (``$APEG_MJX_CACHE`` or
``~/.cache/apeg_mjx``, subfolder ``coacd``). A miss runs coacd and writes the user cache
atomically, so a second run does no decomposition.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import pathlib

import numpy as np
import trimesh

from apeg_mjx.io_utils import atomic_write_bytes

PACKAGED_DATA = pathlib.Path(__file__).parent / "data"
PACKAGED_CACHE = PACKAGED_DATA / "coacd"


@dataclasses.dataclass(frozen=True)
class CoacdParams:
    """coacd.run_coacd settings (see coacd's docs); ``max_convex_hull`` bounds the part count."""

    threshold: float = 0.05
    max_convex_hull: int = 12
    resolution: int = 1000
    mcts_iterations: int = 100
    preprocess_resolution: int = 50
    seed: int = 0

    def __post_init__(self):
        if not 0.01 <= self.threshold <= 1.0:
            raise ValueError(f"CoacdParams.threshold={self.threshold} outside [0.01, 1]")
        if not (self.max_convex_hull == -1 or 1 <= self.max_convex_hull <= 64):
            raise ValueError(f"CoacdParams.max_convex_hull={self.max_convex_hull}: -1 or 1..64")


def user_cache_dir(kind: str = "coacd") -> pathlib.Path:
    """The writable cache folder for ``kind`` ("coacd" decompositions, "fits" primitive fits)."""
    root = os.environ.get("APEG_MJX_CACHE")
    base = pathlib.Path(root) if root else pathlib.Path.home() / ".cache" / "apeg_mjx"
    return base / kind


def find_cached(kind: str, filename: str) -> pathlib.Path | None:
    """The cached file, packaged first, then the user cache; None on a miss."""
    for folder in (PACKAGED_DATA / kind, user_cache_dir(kind)):
        if (folder / filename).is_file():
            return folder / filename
    return None


def mesh_key(mesh: trimesh.Trimesh, params: CoacdParams) -> str:
    """sha256 of the mesh (vertices rounded to 0.1 um, faces) and the coacd parameters."""
    import coacd

    h = hashlib.sha256()
    h.update(np.round(np.asarray(mesh.vertices, np.float64), 7).astype("<f8").tobytes())
    h.update(np.asarray(mesh.faces, np.int64).astype("<i8").tobytes())
    h.update(json.dumps(dataclasses.asdict(params), sort_keys=True).encode())
    h.update(getattr(coacd, "__version__", "1").encode())
    return h.hexdigest()[:32]


def _load(path: pathlib.Path) -> list[np.ndarray]:
    with np.load(path) as z:
        return [z[f"part{i}"] for i in range(int(z["count"]))]


def _save(path: pathlib.Path, parts: list[np.ndarray]) -> None:
    import io

    buf = io.BytesIO()
    np.savez_compressed(buf, count=np.array(len(parts)),
                        **{f"part{i}": p.astype(np.float64) for i, p in enumerate(parts)})
    atomic_write_bytes(path, buf.getvalue())


def cached_parts(mesh: trimesh.Trimesh, params: CoacdParams) -> list[np.ndarray] | None:
    """The cached decomposition (a list of hull vertex arrays, object frame, metres) or None."""
    path = find_cached("coacd", f"{mesh_key(mesh, params)}.npz")
    return None if path is None else _load(path)


def run_coacd(mesh: trimesh.Trimesh, params: CoacdParams) -> list[np.ndarray]:
    """Decompose with coacd, no cache: a list of convex parts' vertex arrays."""
    import coacd

    coacd.set_log_level("error")
    result = coacd.run_coacd(
        coacd.Mesh(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int32)),
        threshold=params.threshold, max_convex_hull=params.max_convex_hull,
        resolution=params.resolution, mcts_iterations=params.mcts_iterations,
        preprocess_resolution=params.preprocess_resolution, seed=params.seed)
    parts = []
    for verts, _faces in result:
        verts = np.asarray(verts, np.float64)
        if len(verts) >= 4:
            parts.append(verts)
    if not parts:
        raise RuntimeError("coacd returned no convex parts")
    return parts


def decompose(mesh: trimesh.Trimesh, params: CoacdParams = CoacdParams(),
              write_to: pathlib.Path | None = None) -> tuple[list[np.ndarray], bool]:
    """Convex parts of ``mesh`` and whether they came from the cache.

    ``write_to`` overrides the data folder a miss is written to (the package's, to build the
    shipped cache); by default it goes to the user cache.
    """
    parts = cached_parts(mesh, params)
    if parts is not None:
        return parts, True
    parts = run_coacd(mesh, params)
    folder = write_to / "coacd" if write_to is not None else user_cache_dir("coacd")
    _save(folder / f"{mesh_key(mesh, params)}.npz", parts)
    return parts, False
