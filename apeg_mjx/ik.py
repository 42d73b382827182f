"""Inverse kinematics of the UR5e: mink at set-up (CPU), damped least squares in JAX inside jit.

Both solve for the six arm joints that put a site (the gripper's pinch point, or the wrist
camera) at a world pose: position in metres, rotation as a 3x3 world matrix (or wxyz quaternion
for mink's SE3). A solution counts only if its forward kinematics reach the target within
``POS_TOL`` and ``ROT_TOL``; otherwise the target is reported unreachable, never returned as a
wrong solution.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from apeg_mjx.assets import ur5e_robotiq as robot

POS_TOL = 1e-3  # m
ROT_TOL = np.radians(1.0)  # rad


@dataclasses.dataclass(frozen=True)
class IKResult:
    q: np.ndarray  # (6,) arm joints, rad (the last iterate, also when not ok)
    ok: bool
    pos_err: float  # m
    rot_err: float  # rad


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Angle (rad) of the rotation between two rotation matrices."""
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """World rotation of a MuJoCo camera at ``eye`` looking at ``target`` (camera looks along -z).

    Image 'up' (camera +y) is as close to ``up`` as possible; straight down it falls back to +x.
    """
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    back = eye - target
    back /= np.linalg.norm(back)
    up = np.asarray(up, float)
    if abs(back @ up) > 0.999:
        up = np.array([1.0, 0.0, 0.0])
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    cam_up = np.cross(back, right)
    return np.stack([right, cam_up, back], axis=1)


class MinkIK:
    """mink differential IK on the robot-only model, seeded from given joints (CPU)."""

    def __init__(self, camera: robot.CameraConfig = robot.CameraConfig(), max_iters: int = 300,
                 dt: float = 0.05):
        import mink

        self._mink = mink
        self.model = robot.arm_model(camera)
        self.data = mujoco.MjData(self.model)
        self.qadr = robot.arm_qpos_addr(self.model)
        self.max_iters, self.dt = max_iters, dt
        self.limits = [mink.ConfigurationLimit(self.model)]

    def fk(self, q: np.ndarray, site: str) -> tuple[np.ndarray, np.ndarray]:
        """World position and rotation matrix of ``site`` at arm joints ``q``."""
        self.data.qpos[:] = self.model.qpos0
        self.data.qpos[self.qadr] = q
        mujoco.mj_kinematics(self.model, self.data)
        s = self.data.site(site)
        return s.xpos.copy(), s.xmat.reshape(3, 3).copy()

    def solve(self, site: str, pos, rot: np.ndarray, q_seed, extra_seeds=()) -> IKResult:
        """Joints putting ``site`` at (pos, rot); tries ``q_seed`` first, then ``extra_seeds``."""
        best = None
        for seed in (q_seed, *extra_seeds):
            res = self._solve_from(site, np.asarray(pos, float), np.asarray(rot, float),
                                   np.asarray(seed, float))
            if res.ok:
                return res
            if best is None or res.pos_err < best.pos_err:
                best = res
        return best

    def _solve_from(self, site, pos, rot, seed) -> IKResult:
        mink = self._mink
        q = self.model.qpos0.copy()
        q[self.qadr] = seed
        cfg = mink.Configuration(self.model, q)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, rot.reshape(9))
        task = mink.FrameTask(site, "site", position_cost=1.0, orientation_cost=1.0)
        task.set_target(mink.SE3.from_rotation_and_translation(mink.SO3(quat), pos))
        for _ in range(self.max_iters):
            v = mink.solve_ik(cfg, [task], self.dt, "daqp", damping=1e-3, limits=self.limits)
            cfg.integrate_inplace(v, self.dt)
            p, R = self.fk(cfg.q[self.qadr], site)
            pe, re = float(np.linalg.norm(p - pos)), rotation_angle(R, rot)
            if pe < 0.1 * POS_TOL and re < 0.1 * ROT_TOL:
                break
        qa = cfg.q[self.qadr].copy()
        p, R = self.fk(qa, site)
        pe, re = float(np.linalg.norm(p - pos)), rotation_angle(R, rot)
        return IKResult(qa, pe < POS_TOL and re < ROT_TOL, pe, re)


def _mat_to_quat(R: jnp.ndarray) -> jnp.ndarray:
    """Rotation matrix -> unit quaternion wxyz (Shepperd's method: the largest pivot)."""
    tr = jnp.trace(R)
    cands = jnp.stack([
        jnp.array([1.0 + tr, R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]),
        jnp.array([R[2, 1] - R[1, 2], 1.0 + R[0, 0] - R[1, 1] - R[2, 2], R[0, 1] + R[1, 0],
                   R[0, 2] + R[2, 0]]),
        jnp.array([R[0, 2] - R[2, 0], R[0, 1] + R[1, 0], 1.0 - R[0, 0] + R[1, 1] - R[2, 2],
                   R[1, 2] + R[2, 1]]),
        jnp.array([R[1, 0] - R[0, 1], R[0, 2] + R[2, 0], R[1, 2] + R[2, 1],
                   1.0 - R[0, 0] - R[1, 1] + R[2, 2]]),
    ])
    k = jnp.argmax(jnp.array([tr, R[0, 0], R[1, 1], R[2, 2]]))
    q = cands[k]
    q = q / jnp.linalg.norm(q)
    return q * jnp.where(q[0] < 0, -1.0, 1.0)


def _orientation_error(R: jnp.ndarray, Rt: jnp.ndarray) -> jnp.ndarray:
    """Rotation vector (world frame, rad) taking R to Rt: log(Rt R^T), exact up to 180 deg."""
    q = _mat_to_quat(Rt @ R.T)
    v = q[1:]
    n = jnp.linalg.norm(v)
    scale = jnp.where(n > 1e-9, 2.0 * jnp.arctan2(n, q[0]) / jnp.maximum(n, 1e-9), 2.0)
    return v * scale


def _quat_mat(q) -> np.ndarray:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(q, np.float64))
    return R.reshape(3, 3)


def make_chain_fk(model: mujoco.MjModel, site: str):
    """A jittable ``fk(q) -> (pos (3,), rot (3, 3))`` of ``site`` over the six arm joints.

    The kinematic chain from the world to the site's body, read from ``model``: each body's
    fixed offset (body_pos, body_quat), then a rotation about each arm hinge (jnt_axis through
    jnt_pos, by q - qpos0); no other joint may lie on the chain. Twelve small matrix products,
    where MJX's kinematics of the whole model cost XLA's CPU about 1000 times more per solve.
    """
    sid = model.site(site).id
    chain, b = [], int(model.site_bodyid[sid])
    while b != 0:
        chain.append(b)
        b = int(model.body_parentid[b])
    arm = {model.joint(j).id: i for i, j in enumerate(robot.ARM_JOINTS)}
    links = []  # (offset pos, offset rot, arm index or -1, joint axis, joint pos)
    for b in chain[::-1]:
        joints = range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b])
        if len(joints) > 1 or any(j not in arm for j in joints):
            raise ValueError(f"make_chain_fk: body {model.body(b).name!r} on the chain to "
                             f"{site!r} has joints other than one arm hinge")
        j = joints[0] if len(joints) else -1
        links.append((np.asarray(model.body_pos[b]), _quat_mat(model.body_quat[b]),
                      arm.get(j, -1), np.asarray(model.jnt_axis[j]) if j >= 0 else np.zeros(3),
                      np.asarray(model.jnt_pos[j]) if j >= 0 else np.zeros(3),
                      float(model.qpos0[model.jnt_qposadr[j]]) if j >= 0 else 0.0))
    site_pos, site_rot = np.asarray(model.site_pos[sid]), _quat_mat(model.site_quat[sid])

    def axis_rot(axis, angle):
        k = jnp.asarray(axis, jnp.float32)
        K = jnp.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        return jnp.eye(3) + jnp.sin(angle) * K + (1.0 - jnp.cos(angle)) * (K @ K)

    def fk(q):
        p, R = jnp.zeros(3), jnp.eye(3)
        for off_p, off_R, i, axis, jpos, q0 in links:
            p, R = p + R @ jnp.asarray(off_p, jnp.float32), R @ jnp.asarray(off_R, jnp.float32)
            if i >= 0:
                Rj = axis_rot(axis, q[i] - q0)
                jp = jnp.asarray(jpos, jnp.float32)
                p, R = p + R @ (jp - Rj @ jp), R @ Rj
        return p + R @ jnp.asarray(site_pos, jnp.float32), R @ jnp.asarray(site_rot, jnp.float32)

    return fk


def make_jax_ik(camera: robot.CameraConfig = robot.CameraConfig(), site: str = robot.PINCH_SITE,
                iters: int = 60, damping: float = 1e-2):
    """A jittable ``solve(q0, pos, rot) -> (q, ok, pos_err, rot_err)`` for one target.

    Damped least squares on the robot's forward kinematics (``make_chain_fk``): each iteration
    dq = J^T (J J^T + damping^2 I)^-1 e, clipped to the joint limits, with e the 6-D pose error
    (metres, radians). vmap it over envs or candidate grasps.
    """
    model = robot.arm_model(camera)
    jids = [model.joint(j).id for j in robot.ARM_JOINTS]
    lo = jnp.asarray(model.jnt_range[jids, 0])
    hi = jnp.asarray(model.jnt_range[jids, 1])
    fk = make_chain_fk(model, site)

    def error(q, pos, rot):
        p, R = fk(q)
        return jnp.concatenate([pos - p, _orientation_error(R, rot)])

    def solve(q0, pos, rot):
        def body(_, q):
            e = error(q, pos, rot)
            J = -jax.jacfwd(error)(q, pos, rot)  # d(pose)/dq
            dq = J.T @ jnp.linalg.solve(J @ J.T + damping ** 2 * jnp.eye(6), e)
            return jnp.clip(q + dq, lo, hi)

        q = jax.lax.fori_loop(0, iters, body, jnp.asarray(q0, jnp.float32))
        p, R = fk(q)
        pos_err = jnp.linalg.norm(p - pos)
        cos = jnp.clip((jnp.trace(rot.T @ R) - 1.0) / 2.0, -1.0, 1.0)
        rot_err = jnp.arccos(cos)
        return q, (pos_err < POS_TOL) & (rot_err < ROT_TOL), pos_err, rot_err

    return solve
