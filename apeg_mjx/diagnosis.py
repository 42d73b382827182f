"""Why a simulated grasp failed: its class, read from the simulation itself.

Input: one executed grasp's trace, i.e. the joint positions ``qpos`` (T, nq) after every
physics step of its simulated phases (approach, close, lift, hold; ``GraspEnv.grasp_phase_steps``
says where each ends; the C backend records them with ``CPhysics.qpos_trace``), the state before
it, the grasp (pinch point, rotation) and the object it was aimed at (the loop's
``Proposal.target``). Contacts are recomputed by MuJoCo C at the traced positions.

Failure classes, the first that applies (``FAILURE_CLASSES``):

- ``pushed_away``: the aimed object moved more than ``PUSH_DISTANCE`` during the approach and
  the pads did not pinch it when closed;
- ``beyond_stroke``: the pads did not pinch it, and it is wider across the fingers at the pinch
  point than the 85 mm stroke (rays along the closing direction through the pads' area);
- ``closed_on_nothing``: closed, neither pad touches an object;
- ``one_finger``: objects touch one pad only;
- ``neighbour_pinched``: both pads pinch an object, not the aimed one;
- ``slipped``: the aimed object was pinched, rose, and fell back by more than ``SLIP_DROP``
  (or rose the full ``lift_success`` and did not stay) during the lift or the hold;
- ``rose_short``: pinched, it rose at least ``RISE_MIN`` but less than ``lift_success``;
- ``pinched_not_lifted``: pinched, it rose less than ``RISE_MIN``.

Success classes (``SUCCESS_CLASSES``): ``aimed`` (the object that rose most is the aimed one),
``neighbour_instead``; and two counts beside them: ``with_neighbour`` (another object rose at
least ``lift_success`` too) and ``not_pinched_at_end`` (the lifted object touches neither pad
after the hold: it rode on the gripper).
"""

from __future__ import annotations

import dataclasses

import jax
import mujoco
import numpy as np

from apeg_mjx.assets import ur5e_robotiq as robot
from apeg_mjx.env import INFEASIBLE, NO_GRASP, SUCCESS

FAILURE_CLASSES = ("pushed_away", "beyond_stroke", "closed_on_nothing", "one_finger",
                   "neighbour_pinched", "slipped", "rose_short", "pinched_not_lifted")
SUCCESS_CLASSES = ("aimed", "neighbour_instead")
SUCCESS_COUNTS = ("with_neighbour", "not_pinched_at_end")
COLUMNS = ("executed", "success", *SUCCESS_CLASSES, *SUCCESS_COUNTS, "failure",
           *FAILURE_CLASSES, "diverged", "infeasible", "no_grasp")
PUSH_DISTANCE = 0.02  # m the aimed object moves in the approach to count as pushed away
SLIP_DROP = 0.02  # m a pinched object falls back from its highest to count as slipped
RISE_MIN = 0.02  # m a pinched object must rise to count as lifted a little


@dataclasses.dataclass(frozen=True)
class GraspTrace:
    """One executed grasp (world frame, m): state before it, qpos after every simulated step."""

    start_qpos: np.ndarray  # (nq,)
    qpos: np.ndarray  # (T, nq)
    pos: np.ndarray  # (3,) pinch point
    rot: np.ndarray  # (3, 3) columns: gripper x, closing direction, approach direction
    aimed: int  # object index the grasp was aimed at
    grasped: int  # object that rose most (the env's), -1 if none rose enough
    success: bool  # the env's outcome


class GraspDiagnosis:
    """Classifies grasp traces of one world (``classify``)."""

    def __init__(self, world, phase_steps: dict[str, int], lift_success: float):
        m = self.model = world.model
        self.data = mujoco.MjData(m)
        self.world, self.lift_success = world, lift_success
        ends = np.cumsum(list(phase_steps.values())) - 1
        self.approach_end, self.close_end = int(ends[0]), int(ends[1])
        self.z_adr = np.asarray(world.object_qadr) + 2
        self.xyz_adr = np.asarray(world.object_qadr)[:, None] + np.arange(3)
        self.geom_object = np.asarray(world.geom_object)
        side = {s: m.body(robot.GRIPPER + f"{s}_pad").id for s in ("left", "right")}
        self.pad_side = np.full(m.ngeom, -1)
        for k, (s, b) in enumerate(side.items()):
            self.pad_side[m.geom_bodyid == b] = k
        self.object_geoms = [np.flatnonzero((self.geom_object == i) & (m.geom_contype > 0))
                             for i in range(world.num_objects)]

    def pad_contacts(self, qpos) -> tuple[set, set]:
        """Objects touching the (left, right) pad at joint positions ``qpos``."""
        d = self.data
        d.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_collision(self.model, d)
        touch = (set(), set())
        for c in d.contact[:d.ncon]:
            for g, other in ((c.geom1, c.geom2), (c.geom2, c.geom1)):
                if self.pad_side[g] >= 0 and self.geom_object[other] >= 0 and c.dist < 1e-3:
                    touch[self.pad_side[g]].add(int(self.geom_object[other]))
        return touch

    def width_across(self, qpos, obj: int, pos, rot) -> float:
        """The widest extent (m) of object ``obj`` along the closing direction ``rot[:, 1]``
        over a 3 x 3 grid of lines through the pads' area at the pinch point ``pos`` (+-1 cm
        along the gripper x, 0 to -2 cm along the approach); 0 if no line crosses it."""
        m, d = self.model, self.data
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        y = np.asarray(rot[:, 1], np.float64)
        reach = 0.2
        widest = 0.0
        for dx in (-0.01, 0.0, 0.01):
            for dz in (0.0, -0.01, -0.02):
                centre = np.asarray(pos) + dx * rot[:, 0] + dz * rot[:, 2]
                near = [self._ray(g, centre - reach * y, y) for g in self.object_geoms[obj]]
                far = [self._ray(g, centre + reach * y, -y) for g in self.object_geoms[obj]]
                near, far = [x for x in near if x >= 0], [x for x in far if x >= 0]
                if near and far:
                    widest = max(widest, 2 * reach - min(near) - min(far))
        return widest

    def _ray(self, g: int, pnt, vec) -> float:
        m, d = self.model, self.data
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            return mujoco.mj_rayMesh(m, d, g, pnt, vec)
        return mujoco.mju_rayGeom(d.geom_xpos[g], d.geom_xmat[g], m.geom_size[g], pnt, vec,
                                  m.geom_type[g])

    def classify(self, t: GraspTrace) -> tuple[str, dict]:
        """(class, details): a ``SUCCESS_CLASSES`` name for a success, else a
        ``FAILURE_CLASSES`` one; details hold the measurements behind it (m)."""
        rise = t.qpos[:, self.z_adr] - t.start_qpos[self.z_adr]  # (T, N)
        lifted = rise[-1] >= self.lift_success
        if t.success:
            left, right = self.pad_contacts(t.qpos[-1])
            details = {"with_neighbour": int(lifted.sum()) > 1,
                       "not_pinched_at_end": t.grasped not in (left | right)}
            return ("aimed" if t.grasped == t.aimed else "neighbour_instead"), details
        a = t.aimed
        push = float(np.linalg.norm(t.qpos[self.approach_end, self.xyz_adr[a]]
                                    - t.start_qpos[self.xyz_adr[a]]))
        left, right = self.pad_contacts(t.qpos[self.close_end])
        pinched = left & right
        after = rise[self.close_end:, a]
        peak, final = float(after.max()), float(after[-1])
        details = {"push": push, "peak_rise": peak, "final_rise": final,
                   "left": sorted(left), "right": sorted(right)}
        if a not in pinched:
            if push > PUSH_DISTANCE:
                return "pushed_away", details
            details["width"] = self.width_across(t.qpos[self.approach_end], a, t.pos, t.rot)
            if details["width"] > robot.FINGER_STROKE:
                return "beyond_stroke", details
            if not (left | right):
                return "closed_on_nothing", details
            if not pinched:
                return "one_finger", details
            return "neighbour_pinched", details
        if peak >= self.lift_success or peak - final > SLIP_DROP:
            return "slipped", details
        if final >= RISE_MIN:
            return "rose_short", details
        return "pinched_not_lifted", details


class Breakdown:
    """An eval recorder (``eval.run_level``'s ``recorder``, c backend) that classifies every
    executed grasp of every episode up to the cycle its target is grasped, per method:
    ``counts[method][column]`` (``COLUMNS``) and ``grasps`` (one dict per classified grasp)."""

    every_episode = True  # run_level passes every episode's method, not a recorded few

    def __init__(self, runner, methods):
        env = runner.loop.env
        if env.impl != "c":
            raise ValueError(f"grasp_failures needs the c backend (traces), not {env.impl!r}")
        self.physics = env.physics
        self.diagnosis = GraspDiagnosis(env.world, env.grasp_phase_steps(), env.cfg.lift_success)
        self.counts = {m: dict.fromkeys(COLUMNS, 0) for m in methods}
        self.grasps = []  # one dict per classified grasp: method, case, cycle, class, details
        self.finished = None  # episodes whose target was grasped (later cycles not counted)

    def log_cycle(self, level, k, st, prop, methods, meth, runner):
        self.before = jax.device_get((st.data.qpos, st.metrics["nonfinite"]))
        self.prop = jax.device_get((prop.pos, prop.rot, prop.target))
        self.physics.qpos_trace = []

    def log_outcome(self, level, k, st, methods, meth, a):
        info, done, nonfinite = jax.device_get((st.info, st.done, st.metrics["nonfinite"]))
        n, ids, trace = self.physics.qpos_trace[0]  # the grasp's (the release follows)
        self.physics.qpos_trace = None
        row = {int(e): j for j, e in enumerate(ids)}
        a = np.asarray(jax.device_get(a))
        if self.finished is None or k == 0:  # a batch's first cycle
            self.finished = np.zeros(n, bool)
        pos, rot, target = self.prop
        for e in range(n):
            if meth[e] < 0 or self.finished[e]:
                continue
            c = self.counts[methods[meth[e]]]
            oc = int(info["outcome"][e])
            if oc == INFEASIBLE:
                c["infeasible"] += 1
            elif oc == NO_GRASP:
                c["no_grasp"] += 1
            else:
                c["executed"] += 1
                if nonfinite[e] > self.before[1][e]:
                    c["failure"] += 1
                    c["diverged"] += 1
                else:
                    t = GraspTrace(self.before[0][e], trace[row[e]], pos[e, a[e]], rot[e, a[e]],
                                   int(target[e]), int(info["grasped"][e]), oc == SUCCESS)
                    name, details = self.diagnosis.classify(t)
                    self.grasps.append({"method": methods[meth[e]], "env": e, "cycle": k,
                                        "aimed": t.aimed, "grasped": t.grasped, "class": name,
                                        **details})
                    c["success" if oc == SUCCESS else "failure"] += 1
                    c[name] += 1
                    for key in SUCCESS_COUNTS:
                        c[key] += int(details.get(key, False))
            self.finished[e] |= bool(done[e])


def grasp_success_rate(c: dict) -> float:
    """Eval's GSR of a ``counts`` entry: successes over grasps tried (executed or infeasible)."""
    return c["success"] / max(c["executed"] + c["infeasible"], 1)


def check_sums(counts: dict) -> None:
    """The classes add up: successes and failures to the executed grasps, each class set to
    its outcome's count."""
    for m, c in counts.items():
        assert c["success"] + c["failure"] == c["executed"], (m, c)
        assert sum(c[k] for k in SUCCESS_CLASSES) == c["success"], (m, c)
        assert sum(c[k] for k in FAILURE_CLASSES) + c["diverged"] == c["failure"], (m, c)
