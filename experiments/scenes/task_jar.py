"""Closing a jar (paper's rotation primitive): a lid grasped, placed on its jar and turned
about its axis.

The jar is built in PyBullet from primitives as one multibody whose **base is the lid**
(:meth:`JarScene.build_object`, so the scene runner records the lid's pose as the object's
pose, the lid-hand contacts, and both joints every step in ``SceneResult.object_joints``):

* base: the lid, a solid cylinder (axis its local z, dynamic, the scene's object mass);
* link 0: a massless-looking carrier on a **prismatic** joint along the lid axis (joint value
  ``gap``: how far the lid sits above its seat; limits ``[0, gap_max]``, no friction, so
  gravity seats the lid);
* link 1: the jar, a cylinder of ``jar_radius`` below the lid, on a **revolute** joint about
  the axis (the thread, with a Coulomb-like friction torque ``thread_friction`` as a
  velocity motor of zero target speed), welded to the world by a fixed constraint.

The lid therefore stays coaxial with the jar; what the hand must do is lower it by ``gap``
onto its seat (``place``) and turn it about the axis (``turn``). The lid's turn is read
straight from PyBullet's revolute joint and, step by step, from the recorded lid pose
relative to the fixed jar. Lid and jar carry the scene's friction, soft-finger spinning
friction and friction anchors, like any scene object.

How :func:`jar_task` closes it, each part measured against its removal (Dexmart, the grasps
of planning seeds 5, 15 and 16 at 0.2 / 0.5 / 0.8 rad, thread friction 0.002 N m; "9/9"
counts the points that pass):

* **A force-limited arm presses the lid down** during ``place`` and the rest of the run:
  the wrist is carried by the scene's movable base, whose constraint force bound
  ``arm_force`` (10 N) makes it a compliant arm; its target goes ``gap + press`` (10 mm)
  down, farther than the lid can travel, so once the lid is seated the arm pushes with at
  most ``arm_force`` plus the hand's weight (4.3 N) instead of forcing a position the
  fingers must absorb. The runner's stiff arm (1000 N) with a 3 mm press: 5/9 (grasp 5
  hardly turns the lid, ratios 0.02-0.19; grasp 16 reaches a ratio of 0.45 at 0.8 rad);
  with it and the runner's solver settings the turning fingers lifted the lid 2-3 mm off
  its seat at 7 of 9 points of the earlier sweep. Arm bounds of 6, 16 and 25 N: 9/9 each
  (ratios 1.01-1.32, gaps <= 0.5 mm).
* **A closed-loop stop on the measured lid angle** (:class:`LidStop`, the runner's
  per-step controller hook): the fingers are commanded to turn the lid by ``overdrive *
  angle`` (1.5; the contact targets rotated rigidly about the lid axis, every sample's
  squeeze recalibrated, :func:`_turn_segment`) and, at the first step at which the lid's
  closing turn read from its pose against the jar (what a hand controller reads from
  vision or an encoder) reaches ``angle``, the fingers hold their measured posture plus the
  grip's squeeze (command minus measurement when the turn began): they stop turning and
  keep the grip. Open loop: 6/9, ratios 0.95-2.89 (fingertips roll on the lid, so the lid
  does not turn by the contact targets' rotation), one drop and one gap of 1.6 mm.
* **Friction anchors** (``friction_anchor``): a sticking contact keeps its anchor, so the
  held lid does not creep in the grasp after the stop. Without: 8/9, ratios 0.62-2.20
  (grasp 5 at 0.8 rad turns on to 2.2 and slides out of the hand).
* **An accurate contact solve** (``solver_residual`` 1e-7, PyBullet's own default, and 150
  iterations): the runner's 1e-4 / 50 stop the solver early, which a 30 g lid with its
  tiny inertia feels: grasp 5 turns it 0.26-0.30 rad while closing on it, and at 0.2 rad
  grasps 5 and 15 overshoot (ratios 1.52 and 3.13): 7/9.
* **Grasps clear of the lid's rim** (``rim_margin``, 2 mm): the planner's first
  executable tripod for seeds 0-7, seed 4, puts the middle fingertip on the lid's lower
  edge; that finger rests on the jar and holds the lid 1.2-2.4 mm off its seat at 6 of 7
  sweep points, so the planner refuses it and goes on to seed 5.
* **Soft fingers** (``spinning_friction``, 3 mm, SynGrasp's soft-finger contact): kept as
  the contact model; the points above also pass without it (9/9).

Measured sweep (defaults; ``ratio`` = final turn / commanded angle, ``gap`` = final seat
gap, mm; thread friction 0.002 N m unless given; pass = ratio within 0.5-1.5, gap <= 1 mm,
held). Grasps: planning seed 5 (what ``seed=0`` plans: seeds 0-3 are not executable, 4 is
refused), 15 (``seed=14``) and 16 (``seed=16``):

    ============================  ====================  ====================  ====================
    commanded, thread             grasp 5: ratio / gap  grasp 15              grasp 16
    ============================  ====================  ====================  ====================
    0.2 rad                       1.03 / -0.1           1.01 / -0.1           1.10 / -0.0
    0.25 rad                      1.05 / -0.1           1.02 / -0.0           1.20 / -0.1
    0.3 rad (default)             1.05 / -0.1           1.02 / -0.1           1.17 / -0.1
    0.35 rad                      1.07 / -0.1           1.02 / -0.1           1.13 / -0.1
    0.4 rad                       1.07 / -0.0           1.01 / -0.0           1.13 / -0.1
    0.5 rad                       1.05 / 0.3            1.02 / -0.1           1.13 / -0.2
    0.65 rad                      1.07 / 1.2 **fails**  1.02 / -0.1           1.11 / -0.1
    0.8 rad                       1.09 / 0.7            1.03 / -0.1           1.11 / -0.1
    0.3 rad, 0.001 N m            1.06 / -0.1           1.02 / -0.0           1.17 / -0.1
    0.3 rad, 0.005 N m            1.05 / -0.2           1.02 / -0.0           1.17 / -0.1
    0.3 rad, 0.01 N m             1.04 / -0.1           1.02 / -0.0           1.16 / -0.1
    0.2 rad, 0.001 N m            1.03 / -0.1           1.03 / -0.0           1.11 / -0.0
    0.2 rad, 0.01 N m             1.06 / -0.1           1.01 / -0.0           1.12 / -0.0
    0.8 rad, 0.001 N m            1.06 / 0.2            1.01 / -0.1           1.11 / -0.1
    0.8 rad, 0.01 N m             1.09 / -0.0           1.00 / -0.1           1.12 / -0.1
    ============================  ====================  ====================  ====================

    44 of 45 pass; every run was held and stopped by :class:`LidStop` (ratios 1.00-1.20:
    the lid turns on by up to 0.2 times the angle after the stop while the fingers come to
    rest). The failure: grasp 5 at 0.65 rad ends 1.2 mm above its seat (its thumb touches
    the lid 2.3 mm above the lower edge, just clear of ``rim_margin``). Still failing at
    the default 0.3 rad: the grasps that ``seed=6`` to ``12`` and ``seed=13`` plan
    (planning seeds 12 and 13): grasp 12 holds the lid with the middle finger's middle
    phalanx and turns it by 0.06 rad only (0.02 in all, the stop never fires), grasp 13
    loses its thumb during the turn (two fingers left, the lid 2.5 mm off its seat).

Convention:
    Hand frame as the runner's; with the default base orientation the palm faces down
    (hand -z = world -z), the lid axis is the hand's z and the jar lies below the lid.
    Closing turns the lid clockwise seen from above (a right-hand thread): a rotation by
    ``-angle`` about the upward axis; ``turn`` is reported positive in the closing sense.
    Angles in radians, lengths in metres, forces in newtons, torques in N m.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import pybullet as p
import torch
from torch import Tensor

from hand_models.objects import Cylinder, _quaternion_wxyz
from hand_models.pybullet_io import pose_to_matrix

from ..motion import axis_angle_to_matrix, minimum_jerk
from .runner import Scene
from .tasks import (ExecutableGrasp, SceneTrajectory, TaskOutcome, calibrate_squeeze,
                    contact_ik, grasp_trajectory, judge_criteria, plan_executable_grasp)

__all__ = ["JarScene", "LidStop", "jar_task", "lid_turn_from_poses"]


def _pos_quat(T: Tensor) -> tuple[list[float], list[float]]:
    w, x, y, z = _quaternion_wxyz(T[:3, :3].to(torch.float64)).tolist()
    return T[:3, 3].tolist(), [x, y, z, w]


class JarScene(Scene):
    """A :class:`Scene` whose object is a jar's lid jointed to its jar (module docstring),
    built by :meth:`build_object`; the runner records both joints every step
    (``object_joints = (0, 1)``: gap and thread angle) and restores them at every start.

    Args:
        hand: the hand.  obj: the lid, a :class:`~hand_models.objects.Cylinder` (hand frame).
        gap: initial height of the lid above its seat, m (>= 0).
        gap_max: upper limit of the prismatic joint, m (> gap).
        jar_radius, jar_height: the jar body below the lid, m (default 0.8 lid radii and
            3 lid heights).
        thread_friction: friction torque of the revolute joint, N m (>= 0).
        thread_damping: its viscous damping (PyBullet ``jointDamping``, >= 0).
        **scene_kw: :class:`Scene` arguments (the lid and the jar get its ``friction``,
            ``spinning_friction`` and friction anchors, like any scene object).

    Raises:
        ValueError: bad dimensions.  TypeError: the lid is not a cylinder.
    """

    def __init__(self, hand, obj: Cylinder, *, gap: float = 0.005, gap_max: float = 0.03,
                 jar_radius: float | None = None, jar_height: float | None = None,
                 thread_friction: float = 0.005, thread_damping: float = 0.0,
                 **scene_kw) -> None:
        if not isinstance(obj, Cylinder):
            raise TypeError(f"the lid must be a Cylinder, got {type(obj).__name__}")
        if not 0.0 <= gap < gap_max:
            raise ValueError(f"`gap` must lie in [0, gap_max={gap_max}), got {gap}")
        if thread_friction < 0:
            raise ValueError(f"`thread_friction` must be >= 0, got {thread_friction}")
        if thread_damping < 0:
            raise ValueError(f"`thread_damping` must be >= 0, got {thread_damping}")
        self.thread_damping = float(thread_damping)
        r, h = float(obj.radius), float(obj.height)
        self.jar_radius = 0.8 * r if jar_radius is None else float(jar_radius)
        self.jar_height = 3.0 * h if jar_height is None else float(jar_height)
        if self.jar_radius <= 0 or self.jar_height <= 0:
            raise ValueError("`jar_radius` and `jar_height` must be > 0")
        self.gap, self.gap_max = float(gap), float(gap_max)
        self.thread_friction = float(thread_friction)
        #: seated offset of the jar centre below the lid centre (lid frame, along -z)
        self.seat_offset = 0.5 * (h + self.jar_height)
        super().__init__(hand, obj, **scene_kw)

    def build_object(self, object_world: Cylinder) -> int:
        """The lid (base) on its carrier (prismatic) and jar (revolute), the jar welded to
        the world at its pose for the initial gap and no turn (module docstring)."""
        cid = self.client
        r, h = float(object_world.radius), float(object_world.height)
        lid_col = p.createCollisionShape(p.GEOM_CYLINDER, radius=r, height=h, physicsClientId=cid)
        lid_vis = p.createVisualShape(p.GEOM_CYLINDER, radius=r, length=h,
                                      rgbaColor=[0.8, 0.3, 0.2, 1.0], physicsClientId=cid)
        jar_col = p.createCollisionShape(p.GEOM_CYLINDER, radius=self.jar_radius,
                                         height=self.jar_height, physicsClientId=cid)
        jar_vis = p.createVisualShape(p.GEOM_CYLINDER, radius=self.jar_radius,
                                      length=self.jar_height, rgbaColor=[0.3, 0.5, 0.8, 1.0],
                                      physicsClientId=cid)
        pos, orn = _pos_quat(object_world.pose.detach().to(torch.float64))
        body = p.createMultiBody(
            baseMass=self.object_mass, baseCollisionShapeIndex=lid_col,
            baseVisualShapeIndex=lid_vis, basePosition=pos, baseOrientation=orn,
            linkMasses=[0.01, 0.2], linkCollisionShapeIndices=[-1, jar_col],
            linkVisualShapeIndices=[-1, jar_vis],
            linkPositions=[[0.0, 0.0, -self.seat_offset], [0.0, 0.0, 0.0]],
            linkOrientations=[[0, 0, 0, 1], [0, 0, 0, 1]],
            linkInertialFramePositions=[[0, 0, 0], [0, 0, 0]],
            linkInertialFrameOrientations=[[0, 0, 0, 1], [0, 0, 0, 1]],
            linkParentIndices=[0, 1], linkJointTypes=[p.JOINT_PRISMATIC, p.JOINT_REVOLUTE],
            linkJointAxis=[[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]], physicsClientId=cid)
        for j in (-1, 0, 1):
            p.changeDynamics(body, j, lateralFriction=self.friction,
                             spinningFriction=self.spinning_friction, physicsClientId=cid)
        p.changeDynamics(body, 0, jointLowerLimit=0.0, jointUpperLimit=self.gap_max,
                         physicsClientId=cid)
        p.changeDynamics(body, 1, jointDamping=self.thread_damping, physicsClientId=cid)
        p.setJointMotorControl2(body, 0, p.VELOCITY_CONTROL, targetVelocity=0.0, force=0.0,
                                physicsClientId=cid)
        p.setJointMotorControl2(body, 1, p.VELOCITY_CONTROL, targetVelocity=0.0,
                                force=self.thread_friction, physicsClientId=cid)
        self.object_joints = (0, 1)
        p.resetJointState(body, 0, self.gap, 0.0, physicsClientId=cid)
        p.resetJointState(body, 1, 0.0, 0.0, physicsClientId=cid)
        # the jar's fixed world pose (at the initial gap, no turn)
        st = p.getLinkState(body, 1, computeForwardKinematics=True, physicsClientId=cid)
        self.jar_position, self.jar_orientation = st[4], st[5]
        self._jar_weld = p.createConstraint(body, 1, -1, -1, p.JOINT_FIXED, [0, 0, 0],
                                            [0, 0, 0], list(st[4]),
                                            childFrameOrientation=list(st[5]),
                                            physicsClientId=cid)
        p.changeConstraint(self._jar_weld, maxForce=1e4, physicsClientId=cid)
        return body

    def _reset_joints(self, gap: float | None = None, angle: float = 0.0) -> None:
        cid = self.client
        p.resetJointState(self.object_id, 0, self.gap if gap is None else gap, 0.0,
                          physicsClientId=cid)
        p.resetJointState(self.object_id, 1, angle, 0.0, physicsClientId=cid)

    def jar_pose_world(self) -> Tensor:
        """(4, 4) the jar's fixed world pose (at the start of a run)."""
        return pose_to_matrix(self.jar_position, self.jar_orientation)

    def lid_joints(self) -> tuple[float, float]:
        """PyBullet's joint values now: ``(gap, thread angle)`` (m, rad); the thread angle
        is the jar's rotation relative to the lid about the lid axis, i.e. the lid's closing
        turn (clockwise seen from the lid's top)."""
        gap = p.getJointState(self.object_id, 0, physicsClientId=self.client)[0]
        ang = p.getJointState(self.object_id, 1, physicsClientId=self.client)[0]
        return float(gap), float(ang)


def lid_turn_from_poses(lid_world: Tensor, jar_world: Tensor) -> Tensor:
    """The lid's closing turn (rad) from lid poses (..., 4, 4) and the jar's pose (4, 4),
    both world frame: the angle about the lid axis (its z) of the jar's frame seen from the
    lid, i.e. ``atan2(R[1, 0], R[0, 0])`` of ``R_lid^T R_jar`` (unwrapped along the leading
    dimension, so turns beyond pi stay continuous)."""
    rel = lid_world[..., :3, :3].mT @ jar_world[:3, :3]
    ang = torch.atan2(rel[..., 1, 0], rel[..., 0, 0])
    if ang.dim() == 1 and ang.shape[0] > 1:
        d = torch.remainder(ang.diff() + math.pi, 2 * math.pi) - math.pi
        ang = torch.cat([ang[:1], ang[:1] + torch.cumsum(d, 0)])
    return ang


class LidStop:
    """The closed-loop stop of the turn, a :meth:`Scene.run` controller (module docstring).

    Before every step from ``t_start`` on it reads the lid's closing turn from the lid's
    recorded orientation against the jar's (unwrapped step to step). At ``t_start`` it
    stores the grip's squeeze, the commanded minus measured joints (Q,); at the first step
    whose turn is ``>= angle`` it fires and from then on commands the measured joints of
    that moment plus the squeeze: the fingers stop turning and keep their grip.

    Args:
        angle: the lid's closing turn to reach, rad.  t_start: when the turn starts, s.
        jar_orientation: (4,) the jar's world quaternion (x, y, z, w).

    Attributes:
        stop_step, stop_time: the first held step and its command time (None until fired).
        turn_at_stop: the measured turn that fired it, rad.
    """

    def __init__(self, angle: float, t_start: float, jar_orientation: Sequence[float]) -> None:
        self.angle, self.t_start = float(angle), float(t_start)
        self._jar = torch.tensor(p.getMatrixFromQuaternion(list(jar_orientation)),
                                 dtype=torch.float64).reshape(3, 3)
        self.stop_step: int | None = None
        self.stop_time: float | None = None
        self.turn_at_stop: float | None = None
        self._squeeze: list[float] | None = None
        self._hold: list[float] | None = None
        self._last: float | None = None

    def turn(self, orientation: Sequence[float]) -> float:
        """The closing turn (rad) of a lid at world orientation (x, y, z, w), unwrapped
        against the previous call's."""
        R = torch.tensor(p.getMatrixFromQuaternion(list(orientation)),
                         dtype=torch.float64).reshape(3, 3)
        rel = R.T @ self._jar
        ang = math.atan2(float(rel[1, 0]), float(rel[0, 0]))
        if self._last is not None:
            ang = self._last + math.remainder(ang - self._last, 2 * math.pi)
        self._last = ang
        return ang

    def __call__(self, state) -> list[float] | None:
        if self._hold is not None:
            return self._hold
        if state.time < self.t_start - 1e-9:
            return None
        if self._squeeze is None:
            self._squeeze = [tg - q for tg, q in zip(state.targets, state.q)]
        turn = self.turn(state.object_orientation)
        if turn < self.angle:
            return None
        self.stop_step, self.stop_time, self.turn_at_stop = state.step, state.time, turn
        self._hold = [q + d for q, d in zip(state.q, self._squeeze)]
        return self._hold


def _turn_segment(scene, grasp, targets: Tensor, q_prev: Tensor, centre: Tensor,
                  rotation: Tensor, n: int, squeeze: float | None
                  ) -> tuple[Tensor, Tensor]:
    """IK chain for the contact targets rotated rigidly by ``R(s * rotation)`` about
    ``centre`` (minimum-jerk ``s``), each sample from the previous posture. With
    ``squeeze`` each sample's targets are recalibrated (:func:`calibrate_squeeze`) so every
    finger's collision shape keeps reaching ``squeeze`` into the lid: a lid turned about
    its own axis occupies the same space, so the depths measured at its spawn pose hold
    for every turned sample. Returns actuators (n - 1, A) and the worst IK residuals."""
    hand = scene.hand
    dt = targets.dtype
    s = minimum_jerk(torch.linspace(0.0, 1.0, n, dtype=dt)[1:])
    R = axis_angle_to_matrix(s[:, None] * rotation)
    tg = centre + (targets - centre) @ R.mT
    a_list, res = [], []
    for k in range(tg.shape[0]):
        a_k, r_k = contact_ik(hand, grasp, tg[k], q_prev)
        if squeeze is not None:
            a_k, _ = calibrate_squeeze(scene, grasp, squeeze, targets=tg[k])
        a_list.append(a_k)
        res.append(r_k.reshape(()))
        q_prev = hand.joints_from_actuators(a_k)
    return torch.stack(a_list), torch.stack(res)


def _plan_lid_grasp(hand, lid: Cylinder, make_scene, seeds: Sequence[int], *,
                    squeeze: float, n_samples: int, rim_margin: float) -> ExecutableGrasp:
    """The first executable tripod of the lid (:func:`plan_executable_grasp`, seed by seed)
    whose contacts all lie at least ``rim_margin`` above the lid's lower edge: a fingertip
    on that edge also touches the jar below it and holds the lid off its seat (measured in
    the module docstring). Raises ValueError when no seed qualifies (listing why)."""
    attempts: list = []
    for s in seeds:
        try:
            plan = plan_executable_grasp(hand, lid, "tripodal", make_scene, seeds=[int(s)],
                                         squeeze=squeeze, n_samples=n_samples)
        except ValueError as err:
            attempts.append((int(s), str(err)))
            continue
        P = plan.grasp.object.pose
        z = ((plan.grasp.points - P[:3, 3]) @ P[:3, :3])[:, 2]
        low = float(z.min()) + 0.5 * float(lid.height)
        if low < rim_margin:
            why = (f"a contact {low * 1e3:.1f} mm above the lid's lower edge (rim_margin "
                   f"{rim_margin * 1e3:.1f} mm)")
            attempts.append((int(s), why))
            continue
        plan.attempts = attempts + plan.attempts
        return plan
    raise ValueError(f"no executable tripod of the lid clear of its rim; attempts: {attempts}")


def jar_task(hand="dexmart", *, seed: int = 0, snapshots: str | Path | None = None,
             gif: str | Path | None = None, lid: Cylinder | None = None, angle: float = 0.3,
             gap: float = 0.005, press: float = 0.005, arm_force: float = 10.0,
             thread_friction: float = 0.002, thread_damping: float = 0.0,
             t_place: float = 0.8, t_turn: float = 1.5, t_final: float = 0.5,
             n_move: int = 31, plan: ExecutableGrasp | None = None,
             seeds: Sequence[int] | None = None, object_mass: float = 0.03,
             friction: float = 1.5, spinning_friction: float = 0.003, max_force: float = 1.0,
             squeeze: float = 0.002, closed_loop: bool = True, overdrive: float = 1.5,
             turn_tolerance: float = 0.5, seat_tolerance: float = 0.001,
             n_samples: int = 256, recalibrate: bool = True, solver_iterations: int = 150,
             solver_residual: float = 1e-7, friction_anchor: bool = True,
             rim_margin: float = 0.002) -> TaskOutcome:
    """Closing a jar: a tripod grasps the lid ``gap`` above its seat on the jar, the arm
    places it (``place``, ``t_place`` s) and keeps pressing it down, the fingers turn it
    clockwise about its axis until it has turned by ``angle`` rad (``turn``, at most
    ``t_turn`` s), then hold (``final``, to ``t_final`` s after the planned turn's end).
    Module docstring: the arm, the closed-loop stop, the contact model and the measured
    sweep.

    Criteria (measured on PyBullet's joints):
        ``turn``: the lid's closing turn at the end (rad, the revolute joint, from the start
        of the run, so any turn while grasping counts; the commanded turn is ``angle``);
        ``turn_ratio = turn / angle`` and ``turn_error = |turn_ratio - 1| <=
        turn_tolerance`` (within half the commanded angle either way by default: an
        overshoot is a failure too);
        ``final_gap``: the lid's height above its seat at the end (m, the prismatic
        joint), ``<= seat_tolerance`` (the lid stays on the jar, seated);
        ``held``: no drop of the lid from the hand after the hold starts (1 cm, hand frame);
        also reported: ``commanded_angle``, ``peak_turn``, ``turn_from_poses`` (the same
        turn from the recorded lid poses relative to the jar), ``turn_before`` (the turn
        when the turn phase starts: what grasping and placing did), ``turn_in_phase`` (the
        change from there to the end), ``stopped`` (the controller's stop fired),
        ``stop_time`` (s, None when the lid never reached ``angle``) and
        ``fingers_in_contact`` (grasping fingers touching the lid at the end).

    Args:
        hand: hand name or ``Hand``.  seed: scene seed; planning seeds ``seed .. seed + 7``
            unless ``seeds`` is given.  snapshots, gif: images (see :meth:`Scene.run`).
        lid: the lid (default radius 22 mm, height 25 mm).  gap: its initial height above
            the seat, m.
        press: how much farther than ``gap`` the arm's target goes down, m (once the lid is
            seated the arm's force bound, not this distance, sets the press).
        arm_force: the arm's force bound (N, :class:`Scene`'s ``base_force``, > 0); it must
            exceed the hand's weight (4.3 N for the Dexmart).
        thread_friction, thread_damping: the thread (see :class:`JarScene`).
        t_place, t_turn, t_final: phase durations, s.  n_move: samples per move.
        plan: a ready grasp of the lid.  object_mass: the lid's mass, kg.
        friction, spinning_friction, max_force: the scene's contact and motor parameters.
        squeeze: the grip's depth into the lid (m, :func:`calibrate_squeeze`).
        closed_loop: stop the turn when the measured lid angle reaches ``angle``
            (:class:`LidStop`); False: execute the commanded turn of ``angle`` open loop.
        overdrive: with ``closed_loop`` the fingers are commanded ``overdrive * angle``
            (>= 1) and the controller stops them when the lid got there.
        turn_tolerance, seat_tolerance: thresholds.  n_samples: grasp planner samples.
        recalibrate: recalibrate each turned sample's squeeze (:func:`_turn_segment`).
        solver_iterations, solver_residual, friction_anchor: PyBullet's contact solve
            and friction anchors (:class:`Scene`).
        rim_margin: least height of a planned contact above the lid's lower edge, m
            (:func:`_plan_lid_grasp`).

    Returns:
        :class:`TaskOutcome` (``result.info`` holds ``"plan"``, ``"trajectory"`` (the
        commanded :class:`SceneTrajectory`; after a stop the executed joint targets are
        ``result.q_target``), ``"turn_history"`` (T,), ``"stop"`` (the :class:`LidStop`,
        None open loop) and ``"gap_final"``).

    Raises:
        ValueError: non-positive angle, durations or arm force, bad gap, overdrive or
            thresholds.
    """
    from hand_models.hand import load_hand

    from .analysis import detect_drop

    if not (angle > 0 and math.isfinite(angle)):
        raise ValueError(f"`angle` must be > 0 (rad), got {angle}")
    if min(t_place, t_turn) <= 0 or t_final < 0:
        raise ValueError("`t_place` and `t_turn` must be > 0, `t_final` >= 0")
    if gap < 0 or press < 0:
        raise ValueError(f"`gap` and `press` must be >= 0, got {gap} and {press}")
    if rim_margin < 0:
        raise ValueError(f"`rim_margin` must be >= 0, got {rim_margin}")
    if not arm_force > 0:
        raise ValueError(f"`arm_force` must be > 0 (N), got {arm_force}")
    if not (overdrive >= 1 and math.isfinite(overdrive)):
        raise ValueError(f"`overdrive` must be >= 1, got {overdrive}")
    if not 0 < turn_tolerance <= 1 or seat_tolerance <= 0:
        raise ValueError(f"`turn_tolerance` must lie in (0, 1] and `seat_tolerance` be > 0, got "
                         f"{turn_tolerance} and {seat_tolerance}")
    if isinstance(n_move, bool) or not isinstance(n_move, int) or n_move < 2:
        raise ValueError(f"`n_move` must be an int >= 2, got {n_move!r}")
    if isinstance(hand, (str, Path)):
        hand = load_hand(hand)
    lid = Cylinder(0.022, 0.025) if lid is None else lid

    def make_scene(o):
        return JarScene(hand, o, gap=gap, thread_friction=thread_friction,
                        thread_damping=thread_damping, object_mass=object_mass,
                        friction=friction, spinning_friction=spinning_friction,
                        max_force=max_force, seed=seed, movable_base=True,
                        base_force=arm_force, solver_iterations=solver_iterations,
                        solver_residual=solver_residual, friction_anchor=friction_anchor)

    if plan is None:
        plan = _plan_lid_grasp(hand, lid, make_scene, range(seed, seed + 8) if seeds is None
                               else seeds, squeeze=squeeze, n_samples=n_samples,
                               rim_margin=rim_margin)
    grasp = plan.grasp
    base = grasp_trajectory(hand, grasp, pre_shape=plan.pre_shape, a_grasp=plan.a_grasp,
                            t_hold=0.3)
    dt = base.t.dtype
    up = grasp.object.pose[:3, 2].to(dt)  # lid axis (hand frame), away from the jar
    c0 = grasp.object.position.to(dt)
    t0 = base.duration
    t1 = t0 + t_place
    t2 = t1 + t_turn
    end = t2 + t_final
    step = torch.linspace(0.0, 1.0, n_move, dtype=dt)[1:]
    t = torch.cat([base.t, t0 + step * t_place, t1 + step * t_turn,
                   torch.tensor([end], dtype=dt)])
    phases = dict(base.phases)
    phases.update({"place": (t0, t1), "turn": (t1, t2), "final": (t2, end)})
    finger_angle = angle * (overdrive if closed_loop else 1.0)
    with make_scene(grasp.object) as scene:
        a_tu, r_tu = _turn_segment(scene, grasp, plan.targets,
                                   hand.joints_from_actuators(base.a[-1]), c0,
                                   -finger_angle * up, n_move,
                                   squeeze if recalibrate else None)
        a = torch.cat([base.a, base.a[-1:].expand(n_move - 1, -1), a_tu, a_tu[-1:]])
        traj = SceneTrajectory(
            t=t, a=a, phases=phases, release_time=base.release_time,
            release_duration=base.release_duration,
            commanded_motion={"rotation": -angle * up, "translation": torch.zeros(3, dtype=dt),
                              "window": (t1, end)},
            ik_residual=torch.cat([base.ik_residual, r_tu]))
        # the arm's target goes gap + press down along the jar axis (world), then holds
        B0 = scene.base_pose.to(dt)
        drop = (gap + press) * minimum_jerk((t - t0) / t_place)
        base_poses = B0.repeat(t.shape[0], 1, 1)
        base_poses[:, :3, 3] -= drop[:, None] * (B0[:3, :3] @ up)
        stop = LidStop(angle, t1, scene.jar_orientation) if closed_loop else None
        result = scene.run(traj.t, a=traj.a, phases=traj.phases,
                           release_time=traj.release_time,
                           release_duration=traj.release_duration,
                           commanded_motion=traj.commanded_motion, base_poses=base_poses,
                           controller=stop)
        gap_end, turn_end = scene.lid_joints()  # before any replay for the images
        stopped = stop is not None and stop.stop_time is not None
        if stopped:
            result.phases.update({"turn": (t1, stop.stop_time), "final": (stop.stop_time, end)})
        if snapshots is not None or gif is not None:
            from .media import render_gif, render_snapshots

            if snapshots is not None:
                result.snapshots = render_snapshots(scene, result, snapshots)
            if gif is not None:
                result.gif = render_gif(scene, result, gif)
        jar_w = scene.jar_pose_world()
    history = lid_turn_from_poses(result.object_pose_world, jar_w)
    i_hold = result.step_at(phases["hold"][0])
    dropped = detect_drop(result, i_hold, distance=0.01)
    last = set(result.contacts_at(-1).links)
    touching = sum(any(hand.finger_of_link(k) == f for k in last) for f in grasp.fingers)
    before = float(history[result.step_at(t1)])
    criteria = {"turn": turn_end, "turn_ratio": turn_end / angle,
                "turn_error": abs(turn_end / angle - 1.0), "final_gap": gap_end,
                "held": not dropped["dropped"], "commanded_angle": float(angle),
                "peak_turn": float(history.max()), "turn_from_poses": float(history[-1]),
                "turn_before": before, "turn_in_phase": float(history[-1]) - before,
                "stopped": stopped, "stop_time": stop.stop_time if stopped else None,
                "fingers_in_contact": int(touching)}
    thresholds = {"turn_error": ("<=", float(turn_tolerance)),
                  "final_gap": ("<=", float(seat_tolerance)), "held": ("==", True)}
    result.info.update({"plan": plan, "trajectory": traj, "turn_history": history,
                        "stop": stop, "gap_final": gap_end})
    return TaskOutcome("jar", result, criteria, thresholds, judge_criteria(criteria, thresholds))
