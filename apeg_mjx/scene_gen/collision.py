"""Collision geometry for MJX: every convex part fitted by one box, capsule or sphere.

Why primitives: MJX's JAX backend has no box-cylinder or box-ellipsoid
collision, and it compiles one collision function per distinct pair of meshes, so many distinct
convex-hull meshes mean long compiles and poor batching. Boxes, capsules and spheres collide with
each other and with the table plane in MJX, group by geom type alone, and their sizes and poses are
plain model arrays (they can differ per env). The mesh stays as a visual-only geom.

Fit: for each convex part (from coacd for concave models, the mesh's convex hull otherwise) the
three primitive kinds are tried at a few scales around the part's oriented bounding box, and the
one with the highest volume IoU against the part wins. Fit quality is the volume IoU of the union
of the object's primitives against the watertight mesh, by Monte-Carlo sampling (seeded, so the
number is reproducible); every built-in model must reach ``MIN_FIT_IOU``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

# Every model's collision set must reach this volume IoU against its mesh. Solid shapes reach
# 0.7-1.0; thin-walled containers (mugs, cups, bowls: walls of 4-6 mm) are the hard case.
MIN_FIT_IOU = 0.5
MIN_PART_VOLUME_FRACTION = 0.01  # convex parts smaller than this share of the mesh are dropped
MAX_PRIMITIVES = 16  # per object: bounds MJX contact pairs
_REFINE_SAMPLES = 20000
_SCALES = np.linspace(0.8, 1.1, 7)
_PART_SAMPLES = 6000
_IOU_SAMPLES = 60000

KINDS = ("box", "capsule", "sphere")


def _mat_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).reshape(9))
    return q


def _quat_to_mat(q: np.ndarray) -> np.ndarray:
    import mujoco

    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(q, np.float64))
    return R.reshape(3, 3)


@dataclasses.dataclass(frozen=True)
class Primitive:
    """A collision primitive in the object frame.

    ``size`` follows MuJoCo's geom size: box = half-extents (x, y, z); capsule = (radius,
    half-length of the cylindrical part, 0) with the axis along local z; sphere = (radius, 0, 0).
    ``pos`` in metres, ``quat`` wxyz, both in the object frame.
    """

    kind: str
    size: tuple[float, float, float]
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float]

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"Primitive.kind={self.kind!r} not in {KINDS}")

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Boolean mask of object-frame points (N, 3) inside the primitive."""
        R = _quat_to_mat(np.array(self.quat))
        local = (np.asarray(points) - np.array(self.pos)) @ R  # rotate into primitive frame
        s = np.array(self.size)
        if self.kind == "box":
            return np.all(np.abs(local) <= s, axis=1)
        if self.kind == "sphere":
            return np.einsum("ij,ij->i", local, local) <= s[0] ** 2
        z = np.clip(local[:, 2], -s[1], s[1])
        d2 = local[:, 0] ** 2 + local[:, 1] ** 2 + (local[:, 2] - z) ** 2
        return d2 <= s[0] ** 2

    @property
    def volume(self) -> float:
        s = self.size
        if self.kind == "box":
            return 8.0 * s[0] * s[1] * s[2]
        if self.kind == "sphere":
            return 4.0 / 3.0 * np.pi * s[0] ** 3
        return np.pi * s[0] ** 2 * 2 * s[1] + 4.0 / 3.0 * np.pi * s[0] ** 3

    @property
    def rbound(self) -> float:
        """Bounding-sphere radius about ``pos`` (MuJoCo's geom_rbound)."""
        s = self.size
        if self.kind == "box":
            return float(np.linalg.norm(s))
        if self.kind == "sphere":
            return float(s[0])
        return float(s[0] + s[1])


def _inside_hull(hull: ConvexHull, points: np.ndarray) -> np.ndarray:
    eq = hull.equations
    return np.all(points @ eq[:, :3].T + eq[:, 3] <= 1e-12, axis=1)


def _candidates(verts: np.ndarray, hull: ConvexHull) -> list[Primitive]:
    to_origin, extents = trimesh.bounds.oriented_bounds(verts)
    pose = np.linalg.inv(to_origin)  # OBB frame -> object frame
    R, centre = pose[:3, :3], pose[:3, 3]
    if np.linalg.det(R) < 0:
        R = R.copy()
        R[:, 2] *= -1
    out = []
    long_axis = int(np.argmax(extents))
    # Capsule frame: local z along the OBB's longest axis, a right-handed permutation.
    perm = [(long_axis + 1) % 3, (long_axis + 2) % 3, long_axis]
    Rc = R[:, perm]
    cross = extents[perm[:2]]
    vol = hull.volume
    centroid = np.mean(verts[hull.vertices], axis=0)
    try:  # volume centroid of the hull: tetrahedra fan from an interior point
        tri = verts[hull.simplices]
        a = tri - centroid
        v = np.einsum("ij,ij->i", a[:, 0], np.cross(a[:, 1], a[:, 2])) / 6.0
        centroid = centroid + (np.abs(v)[:, None] * a.sum(1) / 4.0).sum(0) / np.abs(v).sum()
    except (ValueError, ZeroDivisionError):
        pass
    qR, qRc = _mat_to_quat_wxyz(R), _mat_to_quat_wxyz(Rc)
    for s in _SCALES:
        half = np.maximum(0.5 * extents * s, 1e-4)
        out.append(Primitive("box", tuple(half), tuple(centre), tuple(qR)))
        r = max(0.5 * float(cross.mean()) * s, 1e-4)
        h = max(0.5 * extents[long_axis] * s - r, 0.0)
        if h > 1e-4:
            out.append(Primitive("capsule", (r, h, 0.0), tuple(centre), tuple(qRc)))
        rs = max((3.0 * vol / (4.0 * np.pi)) ** (1.0 / 3.0) * s, 1e-4)
        out.append(Primitive("sphere", (rs, 0.0, 0.0), tuple(centroid), (1.0, 0.0, 0.0, 0.0)))
    return out


def fit_part(verts: np.ndarray, rng: np.random.Generator) -> tuple[Primitive, float]:
    """The primitive with the highest volume IoU against the convex hull of ``verts``."""
    hull = ConvexHull(verts)
    lo, hi = verts.min(0), verts.max(0)
    pad = 0.15 * (hi - lo) + 1e-4
    pts = rng.uniform(lo - pad, hi + pad, size=(_PART_SAMPLES, 3))
    inside = _inside_hull(hull, pts)
    best, best_iou = None, -1.0
    for prim in _candidates(verts, hull):
        p = prim.contains(pts)
        union = np.count_nonzero(p | inside)
        iou = np.count_nonzero(p & inside) / union if union else 0.0
        if iou > best_iou:
            best, best_iou = prim, iou
    return best, best_iou


def split_convex(verts: np.ndarray, normal: np.ndarray, origin: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The two convex halves (vertex sets) of hull(verts) cut by the plane (normal, origin)."""
    hull = ConvexHull(verts)
    pts = verts[hull.vertices]
    d = (verts - origin) @ normal
    edges = np.concatenate([hull.simplices[:, [0, 1]], hull.simplices[:, [1, 2]],
                            hull.simplices[:, [2, 0]]])
    da, db = d[edges[:, 0]], d[edges[:, 1]]
    crossing = (da * db) < 0
    t = da[crossing] / (da[crossing] - db[crossing])
    cut = verts[edges[crossing, 0]] + t[:, None] * (verts[edges[crossing, 1]]
                                                    - verts[edges[crossing, 0]])
    dp = (pts - origin) @ normal
    return (np.concatenate([pts[dp <= 0], cut]), np.concatenate([pts[dp >= 0], cut]))


def _split_axes(verts: np.ndarray):
    """The three cuts of hull(verts) through its OBB centre, one across each OBB axis."""
    to_origin, _ = trimesh.bounds.oriented_bounds(verts)
    pose = np.linalg.inv(to_origin)
    return [split_convex(verts, pose[:3, k], pose[:3, 3]) for k in range(3)]


def _volume(verts: np.ndarray) -> float:
    try:
        return float(ConvexHull(verts).volume)
    except Exception:  # degenerate (flat or too few points): no volume
        return 0.0


@dataclasses.dataclass
class _Piece:
    verts: np.ndarray
    prim: Primitive
    mask: np.ndarray  # which shared samples the primitive covers
    lost: float  # (1 - part IoU) * part volume
    frozen: bool = False


def fit_primitives(mesh: trimesh.Trimesh, parts: list[np.ndarray], seed: int = 0,
                   max_primitives: int = MAX_PRIMITIVES) -> tuple[Primitive, ...]:
    """Primitives for the convex ``parts`` of ``mesh``, refined greedily.

    Parts under MIN_PART_VOLUME_FRACTION of the mesh volume are dropped. Then, while the budget
    allows, the piece whose fit loses the most volume ((1 - IoU) * volume) is cut in half through
    its OBB centre (across whichever OBB axis helps most) and both halves are refitted; the cut is
    kept only if the object's IoU against the mesh rises. Thin curved walls (cups, bowls) so become
    several flatter pieces that boxes fit well.
    """
    rng = np.random.default_rng(seed)
    pts = rng.uniform(*_padded_bounds(mesh), size=(_REFINE_SAMPLES, 3))
    in_mesh = mesh.contains(pts)
    total = abs(mesh.volume)

    def piece(verts):
        prim, iou = fit_part(verts, rng)
        return _Piece(verts, prim, prim.contains(pts), (1 - iou) * _volume(verts))

    def iou_of(masks):
        covered = np.logical_or.reduce(masks)
        return np.count_nonzero(covered & in_mesh) / max(np.count_nonzero(covered | in_mesh), 1)

    work = [piece(np.asarray(v, np.float64)) for v in parts
            if _volume(np.asarray(v, np.float64)) >= MIN_PART_VOLUME_FRACTION * total]
    if not work:  # all parts tiny or degenerate: fall back to the whole hull
        work = [piece(np.asarray(mesh.convex_hull.vertices, np.float64))]
    current = iou_of([w.mask for w in work])
    while len(work) < max_primitives:
        open_ = [i for i, w in enumerate(work) if not w.frozen]
        if not open_:
            break
        i = max(open_, key=lambda k: work[k].lost)
        others = [w.mask for k, w in enumerate(work) if k != i]
        best, best_iou = None, current
        for halves in _split_axes(work[i].verts):
            if min(_volume(h) for h in halves) <= 0.0:
                continue
            new = [piece(h) for h in halves]
            iou = iou_of(others + [n.mask for n in new])
            if iou > best_iou + 1e-3:
                best, best_iou = new, iou
        if best is None:
            work[i].frozen = True
        else:
            work[i:i + 1] = best
            current = best_iou
    return tuple(w.prim for w in work)


def _padded_bounds(mesh: trimesh.Trimesh, prims=()):
    lo, hi = mesh.bounds
    pad = 0.05 * (hi - lo)
    lo, hi = lo - pad, hi + pad
    for p in prims:
        lo = np.minimum(lo, np.array(p.pos) - p.rbound)
        hi = np.maximum(hi, np.array(p.pos) + p.rbound)
    return lo, hi


def union_contains(prims, points: np.ndarray) -> np.ndarray:
    inside = np.zeros(len(points), bool)
    for p in prims:
        inside |= p.contains(points)
    return inside


def fit_iou(mesh: trimesh.Trimesh, prims, seed: int = 0, samples: int = _IOU_SAMPLES) -> float:
    """Volume IoU of the union of ``prims`` against the watertight ``mesh`` (Monte Carlo)."""
    rng = np.random.default_rng(seed + 7919)  # samples independent of the refinement's
    pts = rng.uniform(*_padded_bounds(mesh, prims), size=(samples, 3))
    in_mesh = mesh.contains(pts)
    in_prims = union_contains(prims, pts)
    union = np.count_nonzero(in_mesh | in_prims)
    return float(np.count_nonzero(in_mesh & in_prims) / union) if union else 0.0
