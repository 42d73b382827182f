"""Cluttered tabletop scenes: sample, drop, settle (MuJoCo C), describe, and build as MjSpec.

World frame: z up, the table top is the plane z = 0, the workspace is the square of side
``workspace_size`` centred at the origin. Object poses are body frames (origin at the object's
centre of mass): position in metres, quaternion wxyz (MuJoCo's order).

Settling happens once at set-up, in MuJoCo C: objects are dropped one at a time above the pile
(later objects wait parked far away), each until it rests, then the whole scene settles. Objects
that end outside the workspace are dropped again, nearer the centre; a scene that still has
objects outside after ``max_redrops`` rounds fails with ``SceneGenerationError``.
"""

from __future__ import annotations

import dataclasses
import json

import mujoco
import numpy as np

from apeg_mjx.config import check_choice, check_range, field
from apeg_mjx.scene_gen import language
from apeg_mjx.scene_gen.assets import ObjectAsset, object_asset
from apeg_mjx.scene_gen.catalog import Catalog, builtin_catalog

TIMESTEP = 0.002  # s, MuJoCo step used for settling and written to the MJCF
REST_LINEAR_SPEED = 0.005  # m/s: an object under this (and REST_ANGULAR_SPEED) is at rest
REST_ANGULAR_SPEED = 0.05  # rad/s
PENETRATION_TOLERANCE = 0.003  # m: settled scenes have no contact deeper than this
OBJECT_FRICTION = (0.8, 0.005, 0.0001)  # sliding, torsional, rolling (MuJoCo geom friction)
# Spheres and capsules get condim 6 and rolling resistance (m): with condim 3 a ball or a lying
# can rolls off the pile and the table for ever. Box-only contacts stay condim 3, the cheaper
# kind in MJX (measured: no slower step with condim 6 on round shapes, pyramidal cones).
ROUND_FRICTION = (0.8, 0.005, 0.002)
ROUND_CONDIM = 6
PLACE_TRIES = 100  # random table spots tried when placing an object that keeps leaving
TABLE_FRICTION = (0.6, 0.005, 0.0001)
OBJECT_DAMPING = 0.002  # N s/m on each free joint: stops balls rolling for ever on the plane
COLLISION_GROUP = 3  # primitive collision geoms; visual meshes are group 2, contype 0
SEVERE_NEAR_TARGET = 0.85  # severe clutter: share of non-targets dropped around the targets
SEVERE_SPREAD = 0.05  # m, std of their offset from the targets' centre
SEVERE_COVER = 4  # severe clutter: this many objects right after the targets land on them
SEVERE_COVER_SPREAD = 0.015  # m, std of those covering objects' offset


class SceneGenerationError(RuntimeError):
    """A scene that could not be made with the given settings."""


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """Settings of the clutter-scene generator (lengths in metres)."""

    objects: int = field(20, "number of objects (moderate clutter 20, severe 30)")
    seed: int = field(0, "random seed: the same seed and settings give the same scene")
    clutter: str = field("auto", "moderate, severe, or auto (severe from 30 objects on)",
                         choices=("auto", "moderate", "severe"))
    workspace_size: float = field(0.40, "side of the square workspace on the table, m")
    instruction: str = field("", "a user-given instruction; empty: sample one from the templates")
    max_target_fraction: float = field(
        0.25, "sampled keywords match at most this share of the scene's objects (if any does)")
    max_redrops: int = field(6, "rounds of re-dropping objects that left the workspace")
    settle_seconds: float = field(
        1.5, "simulated seconds per drop at most, and for the final settle")

    def __post_init__(self):
        check_range("SceneConfig.objects", self.objects, 1, 80)
        check_range("SceneConfig.seed", self.seed, 0, 2**32 - 1)
        check_choice("SceneConfig.clutter", self.clutter, ("auto", "moderate", "severe"))
        check_range("SceneConfig.workspace_size", self.workspace_size, 0.1, 1.0)
        check_range("SceneConfig.max_target_fraction", self.max_target_fraction, 0.0, 1.0)
        check_range("SceneConfig.max_redrops", self.max_redrops, 0, 50)
        check_range("SceneConfig.settle_seconds", self.settle_seconds, 0.1, 20.0)

    @property
    def severe(self) -> bool:
        return self.clutter == "severe" or (self.clutter == "auto" and self.objects >= 30)


@dataclasses.dataclass(frozen=True)
class Scene:
    """A settled scene: which models where, and the instruction with its targets.

    ``poses`` is (N, 7): position (m, world) then quaternion (wxyz, world) of each object body.
    """

    instruction: str
    keyword: str
    object_names: tuple[str, ...]
    poses: np.ndarray
    target_ids: tuple[int, ...]
    workspace_size: float = 0.40
    settings: str = "{}"  # JSON of the generator settings, for the record

    def __post_init__(self):
        poses = np.asarray(self.poses, np.float64)
        if poses.shape != (len(self.object_names), 7):
            raise ValueError(f"Scene.poses has shape {poses.shape}, expected "
                             f"({len(self.object_names)}, 7)")
        object.__setattr__(self, "poses", poses)
        bad = [t for t in self.target_ids if not 0 <= t < len(self.object_names)]
        if bad:
            raise ValueError(f"Scene.target_ids {bad} outside [0, {len(self.object_names) - 1}]")

    def __eq__(self, other):
        return (isinstance(other, Scene) and self.instruction == other.instruction
                and self.keyword == other.keyword and self.object_names == other.object_names
                and self.target_ids == other.target_ids
                and self.workspace_size == other.workspace_size
                and np.array_equal(self.poses, other.poses))

    __hash__ = None


def body_name(i: int) -> str:
    return f"obj{i:02d}"


# --- MjSpec ----------------------------------------------------------------------------------

def _add_object(spec: mujoco.MjSpec, i: int, asset: ObjectAsset, pose, visual_meshes: bool,
                mesh_names: set) -> None:
    m = asset.model
    body = spec.worldbody.add_body(name=body_name(i), pos=pose[:3], quat=pose[3:])
    body.explicitinertial = True
    body.mass = asset.mass
    body.ipos = [0.0, 0.0, 0.0]
    body.fullinertia = list(asset.full_inertia)
    joint = body.add_joint(name=f"{body_name(i)}_free", type=mujoco.mjtJoint.mjJNT_FREE)
    joint.damping = [OBJECT_DAMPING, 0.0, 0.0]
    rgba = list(m.rgba)
    if visual_meshes:
        mesh_name = f"mesh_{m.name}"
        if mesh_name not in mesh_names:
            mesh = spec.add_mesh(name=mesh_name)
            mesh.uservert = np.asarray(asset.mesh.vertices, np.float32).ravel().tolist()
            mesh.userface = np.asarray(asset.mesh.faces, np.int32).ravel().tolist()
            mesh_names.add(mesh_name)
        body.add_geom(name=f"{body_name(i)}_visual", type=mujoco.mjtGeom.mjGEOM_MESH,
                      meshname=mesh_name, contype=0, conaffinity=0, group=2, rgba=rgba,
                      mass=0.0)
    types = {"box": mujoco.mjtGeom.mjGEOM_BOX, "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
             "sphere": mujoco.mjtGeom.mjGEOM_SPHERE}
    for k, p in enumerate(asset.primitives):
        rolls = p.kind in ("sphere", "capsule")
        body.add_geom(name=f"{body_name(i)}_col{k}", type=types[p.kind], size=list(p.size),
                      pos=list(p.pos), quat=list(p.quat), group=COLLISION_GROUP,
                      friction=list(ROUND_FRICTION if rolls else OBJECT_FRICTION),
                      condim=ROUND_CONDIM if rolls else 3,
                      rgba=rgba[:3] + [0.5 if visual_meshes else 1.0], mass=0.0)


def build_spec(scene: Scene, catalog: Catalog | None = None, visual_meshes: bool = True
               ) -> mujoco.MjSpec:
    """The scene as an MjSpec: table plane, light, and one free body per object.

    ``visual_meshes=False`` leaves the meshes out (collision primitives only), for MJX.
    """
    catalog = catalog or builtin_catalog()
    spec = mujoco.MjSpec()
    spec.modelname = "apeg_clutter"
    spec.option.timestep = TIMESTEP
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    # MuJoCo's pyramidal friction cones on purpose: measured on the 2-core CPU, 20 objects,
    # 2 envs, an MJX step took 81 ms and compiled in 21 s, against 392 ms and 94 s with elliptic
    # cones. (Elliptic cones with impratio 10 would cut the creep of settled piles from ~4 to
    # ~0.8 mm/s.) Settling uses this same physics, so settled scenes rest where they are used.
    spec.compiler.degree = False
    spec.add_material(name="table_mat", rgba=[0.62, 0.5, 0.38, 1.0])
    spec.worldbody.add_light(name="top", pos=[0, 0, 1.5], dir=[0, 0, -1],
                             type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    spec.worldbody.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.6, 0.5, 0.01],
                            material="table_mat", friction=list(TABLE_FRICTION))
    half = 0.5 * scene.workspace_size
    corners = [[-half, -half], [half, -half], [half, half], [-half, half]]
    for k, (a, b) in enumerate(zip(corners, corners[1:] + corners[:1])):
        mid = 0.5 * (np.array(a) + np.array(b))
        length = np.linalg.norm(np.array(b) - np.array(a))
        spec.worldbody.add_geom(  # the workspace outline: visual only
            name=f"workspace_edge{k}", type=mujoco.mjtGeom.mjGEOM_BOX, contype=0, conaffinity=0,
            group=2, pos=[mid[0], mid[1], 0.0005],
            size=[0.5 * length if k % 2 == 0 else 0.002, 0.002 if k % 2 == 0 else 0.5 * length,
                  0.0005], rgba=[0.1, 0.1, 0.1, 1.0])
    mesh_names: set = set()
    for i, (name, pose) in enumerate(zip(scene.object_names, scene.poses)):
        _add_object(spec, i, object_asset(catalog[name]), pose, visual_meshes, mesh_names)
    return spec


def scene_xml(scene: Scene, catalog: Catalog | None = None) -> str:
    spec = build_spec(scene, catalog)
    spec.compile()
    return spec.to_xml()


# --- settling --------------------------------------------------------------------------------

def _random_quat(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


class _Settler:
    """MuJoCo C simulation of a scene with objects dropped one at a time."""

    def __init__(self, scene: Scene, catalog: Catalog):
        self.model = build_spec(scene, catalog, visual_meshes=False).compile()
        self.data = mujoco.MjData(self.model)
        self.n = len(scene.object_names)
        self.qadr = [self.model.jnt_qposadr[self.model.joint(f"{body_name(i)}_free").id]
                     for i in range(self.n)]
        self.vadr = [self.model.jnt_dofadr[self.model.joint(f"{body_name(i)}_free").id]
                     for i in range(self.n)]
        self.parked = set(range(self.n))
        self.radius = [float(np.linalg.norm(object_asset(catalog[nm]).extents) / 2)
                       for nm in scene.object_names]
        for i in range(self.n):
            self._park(i)

    @staticmethod
    def _park_pose(i: int) -> np.ndarray:
        """Where object i waits, in the air far from everything (kept still while parked)."""
        return np.array([50.0 + 2.0 * i, 50.0, 1.0, 1.0, 0.0, 0.0, 0.0])

    def _park(self, i: int) -> None:
        self.parked.add(i)
        self.set_pose(i, self._park_pose(i))

    def set_pose(self, i: int, pose: np.ndarray) -> None:
        self.data.qpos[self.qadr[i]:self.qadr[i] + 7] = pose
        self.data.qvel[self.vadr[i]:self.vadr[i] + 6] = 0.0

    def pose(self, i: int) -> np.ndarray:
        return self.data.qpos[self.qadr[i]:self.qadr[i] + 7].copy()

    def pile_top(self) -> float:
        """Highest point (m) of the objects on the table (bounding spheres), 0 if none."""
        tops = [self.pose(i)[2] + self.radius[i] for i in range(self.n) if i not in self.parked]
        return max(tops, default=0.0)

    def at_rest(self, ids) -> bool:
        for i in ids:
            v = self.data.qvel[self.vadr[i]:self.vadr[i] + 6]
            if (np.linalg.norm(v[:3]) > REST_LINEAR_SPEED
                    or np.linalg.norm(v[3:]) > REST_ANGULAR_SPEED):
                return False
        return True

    def simulate(self, seconds: float, watch) -> None:
        """Step until the watched objects rest (checked every 50 ms) or ``seconds`` pass."""
        steps = int(round(seconds / TIMESTEP))
        check_every = int(round(0.05 / TIMESTEP))
        parked = sorted(self.parked)
        for k in range(steps):
            mujoco.mj_step(self.model, self.data)
            for i in parked:  # keep waiting objects still, far away
                self.set_pose(i, self._park_pose(i))
            if k % check_every == check_every - 1 and k * TIMESTEP > 0.2 and self.at_rest(watch):
                return
            if not np.all(np.isfinite(self.data.qpos)):
                raise SceneGenerationError(
                    "the settling simulation went unstable (non-finite state)")

    def drop(self, i: int, xy: np.ndarray, height_above_pile: float, rng) -> None:
        z = self.pile_top() + self.radius[i] + height_above_pile
        self.parked.discard(i)
        self.set_pose(i, np.array([xy[0], xy[1], z, *_random_quat(rng)]))
        mujoco.mj_forward(self.model, self.data)

    def place_on_table(self, i: int, half: float, rng) -> bool:
        """Put object i at rest on a free spot of the table (no drop): for objects that roll.

        Tries random spots inside the workspace with a random yaw, lowest side down, until one
        does not touch another object; False when none of PLACE_TRIES does.
        """
        self.parked.discard(i)
        body = self.model.body(body_name(i)).id
        for _ in range(PLACE_TRIES):
            yaw = rng.uniform(-np.pi, np.pi)
            q = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
            xy = rng.uniform(-(half - self.radius[i] * 0.5), half - self.radius[i] * 0.5, 2)
            self.set_pose(i, np.array([xy[0], xy[1], 0.0, *q]))
            mujoco.mj_forward(self.model, self.data)
            # Lift until the lowest collision geom clears the table by 1 mm.
            self.set_pose(i, np.array([xy[0], xy[1], 0.001 - self._lowest_point(body), *q]))
            mujoco.mj_forward(self.model, self.data)
            touching = self._touches_objects(body)
            if not touching:
                return True
        return False

    def _lowest_point(self, body: int) -> float:
        """World z (m) of the lowest point of ``body``'s collision primitives."""
        m, d = self.model, self.data
        low = np.inf
        for g in np.nonzero(m.geom_bodyid == body)[0]:
            Rz = np.abs(d.geom_xmat[g].reshape(3, 3)[2])  # |z row|: extent of local axes along z
            size = m.geom_size[g]
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
                reach = Rz @ size
            elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
                reach = Rz[2] * size[1] + size[0]
            else:
                reach = size[0]
            low = min(low, d.geom_xpos[g, 2] - reach)
        return float(low)

    def _touches_objects(self, body: int) -> bool:
        """Whether ``body`` penetrates another object (table contacts do not count)."""
        for k in range(self.data.ncon):
            c = self.data.contact[k]
            b1, b2 = self.model.geom_bodyid[c.geom1], self.model.geom_bodyid[c.geom2]
            if body in (b1, b2) and 0 not in (b1, b2) and c.dist < -0.001:
                return True
        return False

    def inside(self, i: int, half: float) -> bool:
        p = self.pose(i)
        return bool(abs(p[0]) <= half and abs(p[1]) <= half and p[2] > -0.01)

    def max_penetration(self) -> float:
        mujoco.mj_forward(self.model, self.data)
        d = self.data
        return float(max([-d.contact[k].dist for k in range(d.ncon)], default=0.0))


def _choose_instruction(names, catalog, cfg: SceneConfig, rng):
    """(instruction, keyword, names): sample a keyword present in the scene, or parse the user's."""
    names = list(names)
    if cfg.instruction:
        keyword = language.parse_keyword(cfg.instruction, catalog)
        if not any(catalog[n].matches(keyword) for n in names):
            matching = [m.name for m in catalog.matching(keyword)]
            names[int(rng.integers(len(names)))] = matching[int(rng.integers(len(matching)))]
        return cfg.instruction, keyword, names
    present = sorted({k for n in names for k in catalog[n].keywords})
    limit = max(1, int(np.floor(cfg.max_target_fraction * len(names))))
    counts = {k: sum(catalog[n].matches(k) for n in names) for k in present}
    pool = [k for k in present if counts[k] <= limit] or present
    keyword = pool[int(rng.integers(len(pool)))]
    templates = language.templates_for(keyword)
    template = templates[int(rng.integers(len(templates)))]
    return language.make_instruction(template, keyword), keyword, names


def generate_scene(cfg: SceneConfig, catalog: Catalog | None = None,
                   object_names: tuple[str, ...] | None = None) -> Scene:
    """Sample objects and an instruction, drop and settle them, return the settled scene.

    ``object_names`` fixes the objects (their order too; ``cfg.objects`` is then ignored): a
    new arrangement, keyword and targets of the same set, as the envs of one compiled MJX batch
    need. A user instruction must then name a keyword some of them match.
    """
    catalog = catalog or builtin_catalog()
    rng = np.random.default_rng(cfg.seed)
    all_names = [m.name for m in catalog.models]
    if object_names is None:
        replace = cfg.objects > len(all_names)
        names = [all_names[k] for k in rng.choice(len(all_names), cfg.objects, replace=replace)]
    else:
        names = [catalog[n].name for n in object_names]  # KeyError names an unknown model
    instruction, keyword, names = _choose_instruction(names, catalog, cfg, rng)
    if object_names is not None and tuple(names) != tuple(object_names):
        raise SceneGenerationError(f"instruction {cfg.instruction!r} names no object of the "
                                   f"fixed set {list(object_names)}")
    targets = tuple(i for i, n in enumerate(names) if catalog[n].matches(keyword))
    settings = json.dumps({**dataclasses.asdict(cfg), "objects": len(names), "severe": cfg.severe},
                          sort_keys=True)
    scene = Scene(instruction, keyword, tuple(names), np.zeros((len(names), 7)), targets,
                  cfg.workspace_size, settings)
    sim = _Settler(scene, catalog)
    half = 0.5 * cfg.workspace_size

    def sample_xy(i: int, spread: float, rank: int = SEVERE_COVER) -> np.ndarray:
        margin = min(0.5 * sim.radius[i], 0.4 * half)
        lim = spread * (half - margin)
        if cfg.severe and i not in targets and (rank < SEVERE_COVER
                                                or rng.random() < SEVERE_NEAR_TARGET):
            t = targets[rank % len(targets)]
            sigma = SEVERE_COVER_SPREAD if rank < SEVERE_COVER else SEVERE_SPREAD
            return np.clip(sim.pose(t)[:2] + rng.normal(scale=sigma, size=2), -lim, lim)
        return rng.uniform(-lim, lim, size=2)

    # Severe clutter: targets go down first, near the centre, and the rest piles over them.
    order = list(range(len(names)))
    if cfg.severe:
        order = list(targets) + [i for i in order if i not in targets]
    else:
        rng.shuffle(order)
    low, high = (0.06, 0.16) if cfg.severe else (0.02, 0.08)
    for rank, i in enumerate(order):
        spread = 0.5 if (cfg.severe and i in targets) else 1.0
        sim.drop(i, sample_xy(i, spread, rank - len(targets)), rng.uniform(low, high), rng)
        sim.simulate(cfg.settle_seconds, [i])
    sim.simulate(3 * cfg.settle_seconds, range(len(names)))
    for _round in range(cfg.max_redrops + 1):
        outside = [i for i in range(len(names)) if not sim.inside(i, half)]
        if not outside:
            break
        if _round == cfg.max_redrops:
            raise SceneGenerationError(
                f"{len(outside)} object(s) still outside the {cfg.workspace_size} m workspace "
                f"after {cfg.max_redrops} re-drop rounds: "
                + ", ".join(f"{body_name(i)} ({names[i]})" for i in outside)
                + f"; settings: {settings}. Try fewer objects, a larger workspace or another seed.")
        for i in outside:
            sim._park(i)
        # First rounds drop again near the centre; later ones place the object on a free spot of
        # the table, which stops a ball that keeps rolling off the pile.
        place = _round >= cfg.max_redrops // 2
        for i in outside:
            if not (place and sim.place_on_table(i, half, rng)):
                sim.drop(i, sample_xy(i, 0.5), rng.uniform(0.02, 0.06), rng)
            sim.simulate(cfg.settle_seconds, [i])
        sim.simulate(3 * cfg.settle_seconds, range(len(names)))
    poses = np.stack([sim.pose(i) for i in range(len(names))])
    poses[:, 3:] /= np.linalg.norm(poses[:, 3:], axis=1, keepdims=True)
    return dataclasses.replace(scene, poses=poses)


def _arrangement(args) -> Scene | None:  # module level: a process pool pickles it by name
    cfg, names, skip = args
    try:
        return generate_scene(cfg, object_names=names)
    except SceneGenerationError:
        if not skip:
            raise
    return None


def scene_set(objects: int, seeds, clutter: str = "auto", workers: int = 1,
              count: int | None = None, object_names: tuple | None = None) -> list[Scene]:
    """One settled scene per seed, all of the object set that the first seed samples, or of
    ``object_names`` (``objects`` then ignored; one compiled MJX world takes them all). ``workers``
    > 1 settles them in that many processes (MuJoCo C, no JAX): the same scenes, faster.

    ``count``: ``seeds`` are candidates in order and the first ``count`` whose arrangement
    settles are used (a seed that cannot be settled is skipped; a scene's ``settings`` name
    its seed); ``ValueError`` where fewer settle. None: every seed must settle."""
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("scene_set: seeds must not be empty")
    check_range("scene_set workers", workers, 1, 256)
    if count is not None:
        check_range("scene_set count", count, 1, len(seeds))
    skip, todo, first = count is not None, iter(seeds), None
    for seed in todo:
        first = _arrangement((SceneConfig(objects=objects, seed=seed, clutter=clutter),
                              object_names, skip))
        if first is not None or not skip:
            break
    out = [first] if first is not None else []
    want = len(seeds) if count is None else count
    pool = None
    try:
        while len(out) < want:
            # exactly the scenes still missing: the same seeds are used for any pool size
            batch = [s for _, s in zip(range(want - len(out)), todo)]
            if not batch:
                raise ValueError(f"scene_set: only {len(out)} of the {len(seeds)} seeds "
                                 f"{seeds[0]}..{seeds[-1]} settle {objects} objects at clutter "
                                 f"{clutter!r}; {count} were asked for")
            jobs = [(SceneConfig(objects=objects, seed=s, clutter=clutter),
                     first.object_names, skip) for s in batch]
            if workers > 1 and len(jobs) > 1:
                if pool is None:  # spawn: a fork must not inherit the caller's JAX threads
                    import concurrent.futures
                    import multiprocessing
                    pool = concurrent.futures.ProcessPoolExecutor(
                        min(workers, len(jobs)), mp_context=multiprocessing.get_context("spawn"))
                chunk = max(len(jobs) // (4 * workers), 1)
                results = list(pool.map(_arrangement, jobs, chunksize=chunk))
            else:
                results = [_arrangement(j) for j in jobs]
            out += [r for r in results if r is not None]
    finally:
        if pool is not None:
            pool.shutdown()
    return out


PARKED_POSE = (4.0, 4.0, 0.05, 1.0, 0.0, 0.0, 0.0)  # world xyz + wxyz: off the table, unseen


def isolated_scenes(object_names: tuple[str, ...], seeds: int,
                    catalog: Catalog | None = None) -> list[Scene]:
    """For each object and seed, a scene of the whole set with only that object on the table
    (dropped and settled alone in a 30 cm workspace) and the others parked off the table: one
    object set, so the scenes batch in one compiled MJX model. Ordered object-major."""
    scenes = []
    for i, name in enumerate(object_names):
        for s in range(seeds):
            alone = generate_scene(SceneConfig(seed=s, settle_seconds=0.5, workspace_size=0.3),
                                   catalog, object_names=(name,))
            poses = np.tile(np.asarray(PARKED_POSE, float), (len(object_names), 1))
            poses[i] = alone.poses[0]
            scenes.append(Scene(f"Give me the {alone.keyword}", alone.keyword, object_names,
                                poses, (i,)))
    return scenes
