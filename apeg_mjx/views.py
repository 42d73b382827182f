"""Candidate viewpoints (paper eq. 6) and the view table: arm joints for every reachable view.

Viewpoints lie on a hemisphere of radius ``radius`` over the table centre, by Fibonacci
sampling: for i = 0..m, polar angle lat_i = arccos(2i / (2m + 1)) and azimuth
long_i = 2 pi i / Phi (Phi the golden ratio); the paper's i in [-m, m] covers the whole sphere,
and only i >= 0 lies above the table. Views lower than ``min_elevation_deg`` above the table
plane are dropped. Every camera looks at the table centre. The view table holds the mink IK
solution of the wrist camera for each view (world frame, radians); unreachable views are dropped.
It is computed once and cached on disk, keyed by the parameters.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json

import numpy as np

from apeg_mjx.assets import ur5e_robotiq as robot
from apeg_mjx.config import check_range, field
from apeg_mjx.io_utils import atomic_write_bytes

GOLDEN_RATIO = (1.0 + 5.0 ** 0.5) / 2.0
VIEW_TABLE_VERSION = "1"


@dataclasses.dataclass(frozen=True)
class ViewConfig:
    """The candidate-view hemisphere (metres, degrees)."""

    radius: float = field(0.45, "hemisphere radius about the table centre, m")
    density: int = field(40, "Fibonacci density m: m + 1 points on the upper hemisphere")
    min_elevation_deg: float = field(30.0, "views lower than this above the table are dropped")
    centre: tuple[float, float, float] = field((0.0, 0.0, 0.0), "look-at point, world m")

    def __post_init__(self):
        check_range("ViewConfig.radius", self.radius, 0.15, 1.2)
        check_range("ViewConfig.density", self.density, 1, 2000)
        check_range("ViewConfig.min_elevation_deg", self.min_elevation_deg, 0.0, 89.0)


def fibonacci_hemisphere(cfg: ViewConfig) -> np.ndarray:
    """(K, 3) world positions of the candidate views above the minimum elevation."""
    i = np.arange(cfg.density + 1)
    lat = np.arccos(2.0 * i / (2.0 * cfg.density + 1.0))  # polar angle from +z
    lon = 2.0 * np.pi * i / GOLDEN_RATIO
    pts = np.stack([np.sin(lat) * np.cos(lon), np.sin(lat) * np.sin(lon), np.cos(lat)], axis=1)
    keep = np.degrees(np.pi / 2 - lat) >= cfg.min_elevation_deg
    return np.asarray(cfg.centre) + cfg.radius * pts[keep]


@dataclasses.dataclass(frozen=True)
class ViewTable:
    """Reachable views: camera positions (K, 3), rotations (K, 3, 3), arm joints (K, 6)."""

    positions: np.ndarray
    rotations: np.ndarray
    joints: np.ndarray
    candidates: int  # views before the reachability filter

    def __len__(self) -> int:
        return len(self.positions)

    @property
    def start(self) -> int:
        """Index of the loop's first view: the highest camera, the widest look at the pile."""
        return int(np.argmax(self.positions[:, 2]))


def _key(cfg: ViewConfig, camera: robot.CameraConfig) -> str:
    blob = json.dumps({"view": dataclasses.asdict(cfg), "camera": dataclasses.asdict(camera),
                       "base": robot.BASE_POS, "home": robot.HOME_Q,
                       "version": VIEW_TABLE_VERSION}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


def view_table(cfg: ViewConfig = ViewConfig(), camera: robot.CameraConfig = robot.CameraConfig(),
               cache: bool = True) -> ViewTable:
    """The view table, from the disk cache or solved with mink (each view seeded from home)."""
    from apeg_mjx.ik import MinkIK, look_at
    from apeg_mjx.scene_gen.decompose import user_cache_dir

    path = user_cache_dir("views") / f"{_key(cfg, camera)}.npz"
    if cache and path.is_file():
        with np.load(path) as z:
            return ViewTable(z["positions"], z["rotations"], z["joints"], int(z["candidates"]))
    ik = MinkIK(camera)
    pos = fibonacci_hemisphere(cfg)
    keep, rots, qs = [], [], []
    for k, p in enumerate(pos):
        R = look_at(p, cfg.centre)
        res = ik.solve(robot.CAMERA_SITE, p, R, robot.HOME_Q, extra_seeds=qs[-1:])
        if res.ok:
            keep.append(k)
            rots.append(R)
            qs.append(res.q)
    table = ViewTable(pos[keep], np.array(rots).reshape(-1, 3, 3), np.array(qs).reshape(-1, 6),
                      len(pos))
    if cache:
        buf = io.BytesIO()
        np.savez(buf, positions=table.positions, rotations=table.rotations, joints=table.joints,
                 candidates=table.candidates)
        atomic_write_bytes(path, buf.getvalue())
    return table
