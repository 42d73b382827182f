"""rerun recordings (.rrd) of evaluation episodes: one timeline step per grasp-observe cycle.

Entities per episode, under ``<level>/<method>/case<k>/`` (world frame, metres):

- ``camera`` (Transform3D + Pinhole) and ``camera/depth`` (DepthImage, metres);
- ``cloud``: the observed points coloured by instruction relevance (grey 0 -> red 1);
- ``volumes/occluded`` (voxels behind surfaces, V_occ) and ``volumes/semantic`` (occluded
  voxels coloured by V_sem);
- ``views``: candidate viewpoints coloured by their gain, ``views/chosen`` the next view;
- ``grasps``: candidate approach arrows (green, brighter = more confident), ``grasps/chosen``;
- ``robot``: the arm and gripper as a line through their body origins; ``objects``: object
  centres labelled by model name;
- ``instruction`` and ``outcome`` (TextDocument).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from apeg_mjx import raycast
from apeg_mjx.env import OUTCOME_NAMES
from apeg_mjx.methods import METHODS


class Recorder:
    def __init__(self, path: str, episodes_per_method: int):
        import rerun as rr

        self.rr = rr
        self.path = path
        self.per_method = episodes_per_method
        self._started = set()  # episodes whose first cycle is logged
        self.rec = rr.RecordingStream("apeg_mjx_eval")
        # Written to a temp file, renamed on close: no half-written recording under the name.
        self.tmp = f"{path}.tmp"
        self.rec.save(self.tmp)

    def _chosen(self, methods, meth):
        """Env indices to record: the first ``per_method`` envs (cases) of every method."""
        out = []
        for m in range(len(methods)):
            idx = np.nonzero(np.asarray(meth) == m)[0][: self.per_method]
            out.extend(int(i) for i in idx)
        return out

    def log_cycle(self, level, k, st, prop, methods, meth, runner):
        rr = self.rr
        grid = runner.loop.grid
        centres = _voxel_centres(grid)
        view_pos = np.asarray(runner.loop.view_pos)
        model = runner.loop.env.world.model
        robot_bodies = _robot_bodies(model)
        names = runner.scenes[0].object_names
        for e in self._chosen(methods, meth):
            base = f"{level}/{methods[meth[e]]}/case{int(np.asarray(st.info['scene'])[e])}"
            one = jax.tree_util.tree_map(lambda x: x[e], st)
            p = jax.device_get(jax.tree_util.tree_map(lambda x: x[e], prop))
            vol, _, gains = jax.device_get(runner.perceive_one(
                one, jax.random.PRNGKey(k), jnp.int32(METHODS[methods[meth[e]]][0])))
            self.rec.set_time("cycle", sequence=k)
            sc = runner.scenes[int(np.asarray(st.info["scene"])[e])]
            if base not in self._started:  # a level continued from a partial starts at k > 0
                self._started.add(base)
                self.rec.log(f"{base}/instruction", rr.TextDocument(sc.instruction), static=True)
            obs = jax.device_get(one.obs)
            R = np.asarray(obs.cam_mat)
            # MuJoCo cameras look along -z with y up; rerun's pinhole looks along +z, y down.
            flip = np.diag([1.0, -1.0, -1.0])
            self.rec.log(f"{base}/camera", rr.Transform3D(translation=np.asarray(obs.cam_pos),
                                                         mat3x3=R @ flip))
            cam = runner.loop.env.world.camera
            self.rec.log(f"{base}/camera", rr.Pinhole(focal_length=float(cam.focal_px),
                                                     width=cam.resolution, height=cam.resolution))
            self.rec.log(f"{base}/camera/depth", rr.DepthImage(np.asarray(obs.depth), meter=1.0))
            pts, valid = np.asarray(vol["points"]), np.asarray(vol["valid"])
            h = np.asarray(vol["heatmap"])[valid]
            colours = np.stack([80 + 175 * h, 80 * (1 - h), 80 * (1 - h)], -1).astype(np.uint8)
            self.rec.log(f"{base}/cloud", rr.Points3D(pts[valid], colors=colours, radii=0.002))
            occ = np.asarray(vol["v_occ"]).reshape(-1) > 0
            self.rec.log(f"{base}/volumes/occluded",
                         rr.Points3D(centres[occ], colors=[90, 90, 200], radii=0.003))
            sem = np.asarray(vol["v_sem"]).reshape(-1)
            show = occ & (sem > 0)
            s = sem[show]
            self.rec.log(f"{base}/volumes/semantic", rr.Points3D(
                centres[show], radii=0.004,
                colors=np.stack([255 * s, 120 * np.ones_like(s), 255 * (1 - s)],
                                -1).astype(np.uint8)))
            g = np.asarray(gains, float)
            gn = g / max(g.max(), 1e-9)
            self.rec.log(f"{base}/views", rr.Points3D(view_pos, radii=0.012, colors=np.stack(
                [255 * gn, 255 * gn, 60 * np.ones_like(gn)], -1).astype(np.uint8),
                labels=[f"{v:.1f}" for v in g]))
            self.rec.log(f"{base}/views/chosen", rr.Points3D(view_pos[int(p.view)][None],
                                                             radii=0.02, colors=[255, 0, 255]))
            m = np.asarray(p.mask)
            if m.any():
                tip = np.asarray(p.pos)[m]
                app = np.asarray(p.rot)[m][:, :, 2]
                conf = np.asarray(p.score)[m]
                self.rec.log(f"{base}/grasps", rr.Arrows3D(
                    origins=tip - 0.06 * app, vectors=0.06 * app,
                    colors=np.stack([40 * np.ones_like(conf), 80 + 175 * conf,
                                     40 * np.ones_like(conf)], -1).astype(np.uint8)))
            q = np.asarray(jax.device_get(one.data.qpos))
            xpos = _body_positions(model, q)  # MuJoCo C kinematics: any physics backend
            self.rec.log(f"{base}/robot", rr.LineStrips3D([xpos[robot_bodies]],
                                                          colors=[200, 200, 200]))
            obj = np.stack([q[a:a + 3] for a in runner.loop.env.world.object_qadr])
            on_table = np.linalg.norm(obj[:, :2], axis=1) < 1.0
            self.rec.log(f"{base}/objects", rr.Points3D(
                obj[on_table], radii=0.01, labels=[n for n, t in zip(names, on_table) if t]))

    def log_outcome(self, level, k, st, methods, meth, actions):
        rr = self.rr
        prop_actions = np.asarray(jax.device_get(actions))
        info = jax.device_get(st.info)
        for e in self._chosen(methods, meth):
            base = f"{level}/{methods[meth[e]]}/case{int(info['scene'][e])}"
            self.rec.set_time("cycle", sequence=k)
            grasped = int(info["grasped"][e])
            text = (f"cycle {k}: {OUTCOME_NAMES[int(info['outcome'][e])]}; candidate "
                    f"{int(prop_actions[e])}; grasped object {grasped}; target "
                    f"{'yes' if bool(np.asarray(st.done)[e]) else 'no'}; motion "
                    f"{float(info['motion_time'][e]):.2f} s")
            self.rec.log(f"{base}/outcome", rr.TextDocument(text))

    def close(self):
        import os

        self.rec.flush()
        self.rec.disconnect()
        os.replace(self.tmp, self.path)


def _voxel_centres(grid: raycast.GridConfig) -> np.ndarray:
    nx, ny, nz = grid.shape
    ii, jj, kk = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    idx = np.stack([ii, jj, kk], -1).reshape(-1, 3)
    return np.asarray(grid.origin) + (idx + 0.5) * grid.voxel


def _body_positions(model, qpos) -> np.ndarray:
    """World positions (nbody, 3) of the bodies at ``qpos``."""
    import mujoco

    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(model, d)
    return d.xpos.copy()


def _robot_bodies(model) -> np.ndarray:
    """Body ids of the arm's chain, base to gripper (the robot is attached last)."""
    first = model.body("robot/base").id
    chain = [b for b in range(first, model.nbody) if "gripper/" not in model.body(b).name]
    return np.asarray(chain + [model.body("robot/gripper/base").id])
