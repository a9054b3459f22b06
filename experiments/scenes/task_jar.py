"""Closing a jar (paper's rotation primitive): a lid grasped, placed on its jar and turned
about its axis.

The jar is built in PyBullet from primitives as one multibody whose **base is the lid** (so
the scene runner records the lid's pose as the object's pose and the lid-hand contacts):

* base: the lid, a solid cylinder (axis its local z, dynamic, the scene's object mass);
* link 0: a massless-looking carrier on a **prismatic** joint along the lid axis (joint value
  ``gap``: how far the lid sits above its seat; limits ``[0, gap_max]``, no friction, so
  gravity seats the lid);
* link 1: the jar, a cylinder of ``jar_radius`` below the lid, on a **revolute** joint about
  the axis (the thread, with a Coulomb-like friction torque ``thread_friction`` as a
  velocity motor of zero target speed), welded to the world by a fixed constraint.

The lid therefore stays coaxial with the jar; what the hand must do is lower it by ``gap``
onto its seat (``place``) and turn it about the axis (``turn``). The lid's turn is read
straight from PyBullet's revolute joint (``getJointState``) and, step by step, from the
recorded lid pose relative to the fixed jar.

Convention:
    Hand frame as the runner's; with the default base orientation the palm faces down
    (hand -z = world -z), the lid axis is the hand's z and the jar lies below the lid.
    Closing turns the lid clockwise seen from above (a right-hand thread): a rotation by
    ``-angle`` about the upward axis; ``turn`` is reported positive in the closing sense.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import pybullet as p
import torch
from torch import Tensor

from hand_models.objects import Cylinder, _quaternion_wxyz

from ..motion import axis_angle_to_matrix, minimum_jerk
from .runner import Scene
from .tasks import (ExecutableGrasp, SceneTrajectory, TaskOutcome, judge_criteria, contact_ik,
                    calibrate_squeeze, grasp_trajectory, plan_executable_grasp)

__all__ = ["JarScene", "jar_task", "lid_turn_from_poses"]


def _pos_quat(T: Tensor) -> tuple[list[float], list[float]]:
    w, x, y, z = _quaternion_wxyz(T[:3, :3].to(torch.float64)).tolist()
    return T[:3, 3].tolist(), [x, y, z, w]


class JarScene(Scene):
    """A :class:`Scene` whose object is a jar's lid jointed to its jar (module docstring).

    Args:
        hand: the hand.  obj: the lid, a :class:`~hand_models.objects.Cylinder` (hand frame).
        gap: initial height of the lid above its seat, m (>= 0).
        gap_max: upper limit of the prismatic joint, m (> gap).
        jar_radius, jar_height: the jar body below the lid, m (default 0.8 lid radii and
            3 lid heights).
        thread_friction: friction torque of the revolute joint, N m (>= 0).
        thread_damping: its viscous damping (PyBullet ``jointDamping``, >= 0).
        **scene_kw: :class:`Scene` arguments.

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
        super().__init__(hand, obj, **scene_kw)
        try:
            self._build_jar(r, h)
        except Exception:
            self.close()
            raise

    def _build_jar(self, r: float, h: float) -> None:
        cid = self.client
        lid_w = self.object_world.pose.detach().to(torch.float64)
        p.removeBody(self.object_id, physicsClientId=cid)
        lid_col = p.createCollisionShape(p.GEOM_CYLINDER, radius=r, height=h, physicsClientId=cid)
        lid_vis = p.createVisualShape(p.GEOM_CYLINDER, radius=r, length=h,
                                      rgbaColor=[0.8, 0.3, 0.2, 1.0], physicsClientId=cid)
        jar_col = p.createCollisionShape(p.GEOM_CYLINDER, radius=self.jar_radius,
                                         height=self.jar_height, physicsClientId=cid)
        jar_vis = p.createVisualShape(p.GEOM_CYLINDER, radius=self.jar_radius,
                                      length=self.jar_height, rgbaColor=[0.3, 0.5, 0.8, 1.0],
                                      physicsClientId=cid)
        #: seated offset of the jar centre below the lid centre (lid frame, along -z)
        self.seat_offset = 0.5 * (h + self.jar_height)
        pos, orn = _pos_quat(lid_w)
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
            p.changeDynamics(body, j, lateralFriction=self.friction, physicsClientId=cid)
        p.changeDynamics(body, 0, jointLowerLimit=0.0, jointUpperLimit=self.gap_max,
                         physicsClientId=cid)
        p.changeDynamics(body, 1, jointDamping=self.thread_damping, physicsClientId=cid)
        p.setJointMotorControl2(body, 0, p.VELOCITY_CONTROL, targetVelocity=0.0, force=0.0,
                                physicsClientId=cid)
        p.setJointMotorControl2(body, 1, p.VELOCITY_CONTROL, targetVelocity=0.0,
                                force=self.thread_friction, physicsClientId=cid)
        self.object_id = body
        self._reset_joints()
        self._initial_object = p.getBasePositionAndOrientation(body, physicsClientId=cid)
        # the jar's fixed world pose (at the initial gap, no turn)
        st = p.getLinkState(body, 1, computeForwardKinematics=True, physicsClientId=cid)
        self.jar_position, self.jar_orientation = st[4], st[5]
        self._jar_weld = p.createConstraint(body, 1, -1, -1, p.JOINT_FIXED, [0, 0, 0],
                                            [0, 0, 0], list(st[4]),
                                            childFrameOrientation=list(st[5]),
                                            physicsClientId=cid)
        p.changeConstraint(self._jar_weld, maxForce=1e4, physicsClientId=cid)

    def _reset_joints(self, gap: float | None = None, angle: float = 0.0) -> None:
        cid = self.client
        p.resetJointState(self.object_id, 0, self.gap if gap is None else gap, 0.0,
                          physicsClientId=cid)
        p.resetJointState(self.object_id, 1, angle, 0.0, physicsClientId=cid)

    def jar_pose_world(self) -> Tensor:
        """(4, 4) the jar's fixed world pose (at the start of a run)."""
        from hand_models.pybullet_io import pose_to_matrix

        return pose_to_matrix(self.jar_position, self.jar_orientation)

    def lid_joints(self) -> tuple[float, float]:
        """PyBullet's joint values now: ``(gap, thread angle)`` (m, rad); the thread angle
        is the jar's rotation relative to the lid about the lid axis, i.e. the lid's closing
        turn (clockwise seen from the lid's top)."""
        gap = p.getJointState(self.object_id, 0, physicsClientId=self.client)[0]
        ang = p.getJointState(self.object_id, 1, physicsClientId=self.client)[0]
        return float(gap), float(ang)

    def _joints_for(self, lid_world: Tensor) -> tuple[float, float]:
        rel = torch.linalg.inv(lid_world.to(torch.float64)) @ self.jar_pose_world()
        gap = float(-rel[2, 3]) - self.seat_offset
        ang = math.atan2(float(rel[1, 0]), float(rel[0, 0]))
        return gap, ang

    def penetration(self, q):
        self._reset_joints()
        return super().penetration(q)

    def finger_depths(self, q, fingers, reach: float = 0.03):
        self._reset_joints()
        return super().finger_depths(q, fingers, reach)

    def set_state(self, q: Tensor, object_pose_world: Tensor, base_pose: Tensor | None = None
                  ) -> None:
        """As :meth:`Scene.set_state`, with the lid's joints set so the jar stays at its
        fixed pose (replayed frames show the jar where it was)."""
        self._reset_joints(*self._joints_for(object_pose_world))
        super().set_state(q, object_pose_world, base_pose)

    def run(self, *args, **kw):
        """:meth:`Scene.run` from the lid's initial gap and no turn."""
        self._reset_joints()
        return super().run(*args, **kw)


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


def jar_task(hand="dexmart", *, seed: int = 0, snapshots: str | Path | None = None,
             gif: str | Path | None = None, lid: Cylinder | None = None, angle: float = 0.3,
             gap: float = 0.005, press: float = 0.003,
             thread_friction: float = 0.002, thread_damping: float = 0.0, t_place: float = 0.8,
             t_turn: float = 1.5, t_final: float = 0.5, n_move: int = 31,
             plan: ExecutableGrasp | None = None, seeds: Sequence[int] | None = None,
             object_mass: float = 0.03, friction: float = 1.5, max_force: float = 1.0,
             squeeze: float = 0.002, turn_tolerance: float = 0.5,
             seat_tolerance: float = 0.001, n_samples: int = 256,
             recalibrate: bool = True) -> TaskOutcome:
    """Closing a jar: a tripod grasps the lid ``gap`` above its seat on the jar, places it
    (``place``, ``t_place`` s) and turns it by ``angle`` rad clockwise about its axis
    (``turn``, ``t_turn`` s, the contact targets rotated rigidly about the axis through the
    lid centre, fingertip IK per sample), then holds ``t_final`` s.

    The wrist is carried by an arm (``movable_base``): the arm lowers the hand by
    ``gap + press`` along the jar axis during ``place`` (``press`` pushes the lid onto its
    seat: after the support fades the squeeze lifts the lid some millimetres in the hand);
    the fingers then turn it.

    Criteria (measured on PyBullet's joints, module docstring):
        ``turn``: the lid's closing turn at the end (rad, the revolute joint, from its
        start; the commanded turn is ``angle``); ``turn_ratio = turn / angle`` and
        ``turn_error = |turn_ratio - 1| <= turn_tolerance`` (within half the commanded
        angle either way by default: an overshoot is a failure too);
        ``final_gap``: the lid's height above its seat at the end (m, the prismatic
        joint), ``<= seat_tolerance`` (the lid stays on the jar, seated);
        ``held``: no drop of the lid from the hand after the hold starts (1 cm, hand frame);
        also reported: ``commanded_angle``, ``peak_turn``, ``turn_from_poses`` (the same
        turn from the recorded lid poses relative to the jar), ``turn_in_phase`` (its change
        over the move and final hold) and ``fingers_in_contact`` (grasping fingers touching
        the lid at the end).

    Measured on the Dexmart hand with the defaults (planning seed 4, the first of 0..7 that
    passes): turn 0.268 rad for 0.3 commanded (ratio 0.89), final gap -0.4 mm (the lid
    pressed into the soft joint limit), all three fingers on the lid: success. Neighbouring
    settings (same grasp): commanded 0.2 / 0.25 / 0.35 / 0.4 / 0.5 / 0.7 / 1.0 rad give
    ratios 0.16 / 1.91 / 1.42 / 1.03 / 0.97 / 0.80 / 0.83 and final gaps 0.0 / -0.7 / 3.4 /
    -0.1 / 0.7 / 1.7 / 2.6 mm (success at 0.3, 0.4 and 0.5 only: the lid either slips in the
    grasp or is lifted off its seat by the turning fingers); thread friction 0.001 / 0.005 /
    0.01 N m: ratios 0.53 / 0.99 / 0.49. Without ``recalibrate`` the thumb loses the lid
    during the turn (index and middle finger drive it alone, ratio 0.99 at 0.3 rad but
    2.0 / 0.09 / -0.18 at 0.2 / 0.4 / 0.5 rad).

    Args:
        hand: hand name or ``Hand``.  seed: scene seed; planning seeds ``seed .. seed + 7``
            unless ``seeds`` is given.  snapshots, gif: images (see :meth:`Scene.run`).
        lid: the lid (default radius 22 mm, height 25 mm).  gap: its initial height above
            the seat, m.  press: how much farther the arm lowers the wrist, m.
        thread_friction, thread_damping: the thread (see :class:`JarScene`).
        plan: a ready grasp of the lid.  turn_tolerance, seat_tolerance: thresholds.
        recalibrate: recalibrate each turned sample's squeeze (:func:`_turn_segment`).

    Returns:
        :class:`TaskOutcome` (``result.info`` holds ``"plan"``, ``"trajectory"``,
        ``"turn_history"`` (T,) and ``"gap_final"``).

    Raises:
        ValueError: non-positive angle or durations, bad gap or thresholds.
    """
    from hand_models.hand import load_hand

    from .analysis import detect_drop

    if not (angle > 0 and math.isfinite(angle)):
        raise ValueError(f"`angle` must be > 0 (rad), got {angle}")
    if min(t_place, t_turn) <= 0 or t_final < 0:
        raise ValueError("`t_place` and `t_turn` must be > 0, `t_final` >= 0")
    if gap < 0 or press < 0:
        raise ValueError(f"`gap` and `press` must be >= 0, got {gap} and {press}")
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
                        thread_damping=thread_damping,
                        object_mass=object_mass, friction=friction, max_force=max_force,
                        seed=seed, movable_base=True)

    if plan is None:
        plan = plan_executable_grasp(hand, lid, "tripodal", make_scene, squeeze=squeeze,
                                     n_samples=n_samples,
                                     seeds=range(seed, seed + 8) if seeds is None else seeds)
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
    with make_scene(grasp.object) as scene:
        a_tu, r_tu = _turn_segment(scene, grasp, plan.targets,
                                   hand.joints_from_actuators(base.a[-1]), c0, -angle * up,
                                   n_move, squeeze if recalibrate else None)
        a = torch.cat([base.a, base.a[-1:].expand(n_move - 1, -1), a_tu, a_tu[-1:]])
        traj = SceneTrajectory(
            t=t, a=a, phases=phases, release_time=base.release_time,
            release_duration=base.release_duration,
            commanded_motion={"rotation": -angle * up, "translation": torch.zeros(3, dtype=dt),
                              "window": (t1, end)},
            ik_residual=torch.cat([base.ik_residual, r_tu]))
        # the arm lowers the wrist by gap + press along the jar axis (world), then holds
        B0 = scene.base_pose
        up_w = (B0[:3, :3] @ up).to(dt)
        drop = (gap + press) * torch.cat([torch.zeros(base.t.shape[0], dtype=dt),
                                          minimum_jerk(step), torch.ones(n_move, dtype=dt)])
        base_poses = B0.to(dt).repeat(t.shape[0], 1, 1)
        base_poses[:, :3, 3] -= drop[:, None] * up_w
        result = scene.run(traj.t, a=traj.a, phases=traj.phases,
                           release_time=traj.release_time,
                           release_duration=traj.release_duration,
                           commanded_motion=traj.commanded_motion, base_poses=base_poses)
        gap_end, turn_end = scene.lid_joints()  # before any replay for the images
        if snapshots is not None or gif is not None:
            from .media import render_gif, render_snapshots

            if snapshots is not None:
                result.snapshots = render_snapshots(scene, result, snapshots)
            if gif is not None:
                result.gif = render_gif(scene, result, gif)
        jar_w = scene.jar_pose_world()
    history = lid_turn_from_poses(result.object_pose_world, jar_w)
    i_hold = result.step_at(phases["hold"][0])
    drop = detect_drop(result, i_hold, distance=0.01)
    last = set(result.contacts_at(-1).links)
    touching = sum(any(hand.finger_of_link(k) == f for k in last) for f in grasp.fingers)
    criteria = {"turn": turn_end, "turn_ratio": turn_end / angle,
                "turn_error": abs(turn_end / angle - 1.0), "final_gap": gap_end,
                "held": not drop["dropped"], "commanded_angle": float(angle),
                "peak_turn": float(history.max()), "turn_from_poses": float(history[-1]),
                "turn_in_phase": float(history[-1] - history[result.step_at(t1)]),
                "fingers_in_contact": int(touching)}
    thresholds = {"turn_error": ("<=", float(turn_tolerance)),
                  "final_gap": ("<=", float(seat_tolerance)), "held": ("==", True)}
    result.info.update({"plan": plan, "trajectory": traj, "turn_history": history,
                        "gap_final": gap_end})
    return TaskOutcome("jar", result, criteria, thresholds, judge_criteria(criteria, thresholds))
