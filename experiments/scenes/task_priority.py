"""The priority task: two objects held by two finger groups, the second turned while the
first stays put (the paper's task priorities).

Scene (Dexmart hand, hand frame: fingers along +y, palm normal -z; palm down in the world):

* **object 1**, a small rod (cylinder, axis along the hand's x, across the ring and little
  fingers) under the palm at the fingers' base. The ring and little fingers close on it
  (their flexion actuators are commanded past contact, so the bounded motor forces press the
  rod into the crook of the fingers and against the palm: a two-finger hook grasp),
  abducted 0.35 rad away from the tripod: with no abduction the ring finger's closing sweep
  passes through the sphere's place (2 mm deep for the default tripod), the ring finger is
  stopped on the sphere (8 N) instead of reaching the rod, and the sphere later ends between
  thumb and ring: the defect measured before this module had a controller;
* **object 2**, a sphere, taken in a tripod precision grasp by thumb, index and middle,
  planned and calibrated by :func:`experiments.scenes.tasks.plan_executable_grasp` (with the
  rod absent, then checked clear of it); its contacts with the finger pads are soft fingers
  (2 mm torsional friction); the rod, held by the fingers' sides, has point contacts;
* the sequence: close ring + little, release the rod's support, close the tripod, release
  the sphere's support, hold, then **rotate** the sphere about the tripod's rolling axis
  (:func:`experiments.scenes.tasks.default_rotation_axis`) while the ring and little
  commands stay where they are, then a final hold.

Control of the tripod (``closed_loop=True``, the default):

1. *calibration*: the same run up to the sphere's release (every motor at ``max_force``);
   its PyBullet contacts, not the planner's points, describe the grasp (a calibrated thumb
   touches the sphere 10-14 mm away from its planned contact point);
2. *grip* (:func:`tripod_grip`): on those contacts, the optimal internal forces balancing
   the weight (Eq. 42-43) and their joint torques ``tau* = J^T lam*``; per finger one
   squeezing joint (the largest normal-force moment arm: thumb opposition, index and middle
   MCP for the default tripod, ``tau*`` = -0.21, 0.23, 0.26 N m) bounded by ``|tau*|`` and
   commanded 0.1 rad past its angle, the other tripod joints holding their measured angles
   with 0.6 N m. With every joint squeezing at 0.3 N m (the open-loop grip) the saturated
   torques do not balance: the sphere slides 2-6 mm as its support fades, off the index
   finger and onto the ring finger;
3. *feedback* (:class:`PoseFeedback`, :meth:`Scene.run`'s controller hook): a rigid-grasp
   model on the calibration's contacts; the rotation fed forward by resolved rates through
   the grasp matrix and the hand Jacobian, ``da = J^+ G^T [0; d theta]``, and a PI
   correction of the measured pose error mapped the same way, every step (the centre from
   the sphere's release on, the orientation from the rotation's start). The centre loop
   keeps the sphere off the ring finger, which is only 3-5 mm away.

``closed_loop=False`` runs the former open-loop variant: fingertip IK of the rigidly
rotated contact targets (:func:`experiments.scenes.tasks.object_motion_trajectory`), every
motor bounded by ``max_force``.

The scene is the runner's :class:`~experiments.scenes.runner.Scene` with the sphere as its
object and the rod as an extra body (:meth:`~experiments.scenes.runner.Scene.add_body`),
each with its own fading support (``body_releases``); the rod's record is
``result.as_seen_from("rod")``.

Criteria (hand frame, over the rotation and final hold, relative to the start of the
rotation): ``first_translation`` (largest displacement of the rod's centre) ``<=
tolerance_translation`` (5 mm), ``first_rotation`` (largest rotation angle of the rod)
``<= tolerance_rotation`` (5 deg), ``second_rotation_ratio`` (the sphere's achieved
rotation projected on the commanded axis, at the end, over the commanded angle) ``>= 0.5``,
``second_rotation_overshoot`` (that ratio minus 1) ``<= 0.5``, ``second_direction_error``
(angle between the achieved and the commanded rotation vectors) ``<= 0.35`` rad (20 deg),
``held`` (neither object dropped from the start of the hold: each within 3 cm of its place)
and ``groups_separate`` (from the rotation on, the sphere touches only thumb, index and
middle, the rod only ring, little and the palm, and the two objects do not touch).
Reported besides: the sphere's translation, the rod's contact links, the IK residual.

Planning: the first executable tripod (seeds ``seed .. seed + 15``) whose commanded
rotation the fingertip IK can follow within ``max_ik_residual`` (2 mm).

Measured (Dexmart, defaults: 25 mm sphere 50 g, rod 10 mm x 36 mm 10 g, friction 1, split
hand, friction anchors, 50 solver iterations; seed 0 -> planning seed 5; 0.4 rad): the sphere
turns 0.96 of the commanded angle, direction error 0.07 rad, its centre moves 0.5 mm, it
touches thumb, index and middle only; the rod moves 0.0 mm and turns 0.0 deg: **success**.

Sweep of the task as a user runs it (planning included; sphere ratio / direction error in
rad; the rod stayed within 0.7 mm and 2.8 deg and the sphere's centre within 1.1 mm in every
closed-loop run):

    =====================  ===========  ===========  ===========  ========================
    seed (plan), angle     mu 0.8       mu 1.0       mu 1.2       open loop, mu 0.8-1.2
    =====================  ===========  ===========  ===========  ========================
    0 (5), 0.2 rad         1.13 / 0.14  1.22 / 0.25  1.24 / 0.27  3 fail (ring; 0.75-0.82)
    0 (5), 0.4 rad         1.05 / 0.06  0.96 / 0.07  0.99 / 0.02  3 fail (ring; 0.84-1.05)
    0 (5), 0.6 rad         1.03 / 0.04  1.03 / 0.04  1.01 / 0.01  3 fail (ring)
    6 (9), 0.2 rad         1.01 / 0.01  0.94 / 0.20  1.00 / 0.00  3 fail (0.42-0.72)
    6 (11), 0.4 rad        1.03 / 0.05  0.99 / 0.05  0.37 / 1.35  2 fail (ring), 1 pass
    6 (11), 0.6 rad        1.02 / 0.03  0.95 / 0.29  0.61 / 1.08  3 fail (ring; 0.56-0.85)
    12 (13), 0.2 rad       0.99 / 0.03  0.96 / 0.19  0.99 / 0.07  (not run)
    =====================  ===========  ===========  ===========  ========================

Closed loop 19 of 21 runs succeed (the two failures are the mu 1.2 cells of tripod 11),
open loop 1 of 18 (last column: "ring" = the sphere touches the ring finger, numbers =
direction errors, rad). Seed 12 finds no tripod whose rolling rotation of 0.4 or 0.6 rad
the IK reaches within 2 mm (planning seeds 12-27). The two failures: tripod 11 at friction
1.2 lets the sphere spin about the thumb-to-fingers opposition axis (the thumb contact is
its pivot) at a steady rate while the orientation correction sits at its 0.3 rad bound;
without soft fingers that tripod passes at 1.2, but the default one then fails at 0.4-0.6
rad with friction 1.0-1.2 (ratios 1.4-2.3).

Levers, on fixed tripods (planning seeds 5, 9, 11, 13, 16, the last three beyond 2 mm of IK
residual at some angles) x 0.2 / 0.4 / 0.6 rad x friction 0.8 / 1.0 / 1.2, runs meeting
every criterion: the defaults 40 / 45; without the centre loop 22 / 45 (tripod 5 touches
the ring finger in all nine); without soft fingers 34 / 45 (3 of its 11 failures: the
index finger off the sphere after the calibration's closing, so no grip); open loop
10 / 45. Also measured:
PyBullet's position servos, at the solver residual 1e-4, track like stiff springs under
load (0.02-0.1 rad lags below their bound), which is why the holding joints hold.

Convention:
    Hand root frame for the objects, targets, axes and criteria; world frame z up for the
    simulation; angles in radians, lengths in metres, times in seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import pybullet as p
import torch
from torch import Tensor

from hand_models.objects import Cylinder, Primitive, Sphere

from ..motion import minimum_jerk
from .analysis import (GraspEvaluation, detect_drop, evaluate_step, object_displacement,
                       rotation_vector)
from .runner import Scene, SceneResult
from .tasks import (ExecutableGrasp, TaskOutcome, judge_criteria, default_rotation_axis,
                    object_motion_trajectory, plan_executable_grasp)

__all__ = ["priority_task", "priority_trajectory", "default_rod", "tripod_grip", "TripodGrip",
           "PoseFeedback", "FIRST_GROUP", "SECOND_GROUP"]

#: The finger groups: object 1 (held) and object 2 (rotated).
FIRST_GROUP = ("ring", "little")
SECOND_GROUP = ("thumb", "index", "middle")


def default_rod(radius: float = 0.01, length: float = 0.036,
                center: Sequence[float] = (0.019, 0.075, -0.0245)) -> Cylinder:
    """Object 1: a cylinder with its axis along the hand's x (across the ring and little
    fingers), centred at ``center`` (hand frame, m)."""
    R = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = R
    T[:3, 3] = torch.as_tensor(center, dtype=torch.float64)
    return Cylinder(radius, length, pose=T)


def _actuator_index(hand, fingers: Sequence[str]) -> list[int]:
    return [k for k, n in enumerate(hand.actuator_names) if n.split("_")[0] in fingers]


def priority_trajectory(hand, plan: ExecutableGrasp, *, first_close: Sequence[float] = (
        -0.35, 1.5, 1.6), angle: float = 0.4, axis: Tensor | None = None, t_close: float = 0.8,
        release_duration: float = 0.3, t_hold: float = 0.5, t_move: float = 1.5,
        t_final: float = 0.5, n_move: int = 31, n_close: int = 21) -> dict:
    """The actuator trajectory of the task (module docstring).

    Phases: ``close_first`` [0, t_close], ``release_first`` (+0.1, + release_duration),
    ``close_second`` (after it, + t_close), ``release_second``, ``hold`` (t_hold),
    ``rotate`` (t_move) and ``final`` (t_final).

    Args:
        hand: the hand.  plan: the tripod's :class:`ExecutableGrasp` (object 2).
        first_close: (abd, mcp, pip) commands of the ring and little fingers when closed, or
            six values (ring, then little) (rad; past contact, so the motor force bound sets
            the squeeze; the default abducts them away from the tripod: ``abd = 0`` sweeps the
            ring finger through the sphere's place).
        angle: commanded rotation of object 2 (rad) about ``axis`` (hand frame, default the
            tripod's rolling axis).

    Returns:
        ``{"t": (T,), "a": (T, A), "phases", "releases": [(t0, dur), (t0, dur)],
        "rotation": (3,) commanded rotation vector, "ik_residual": (K,)}``.

    Raises:
        ValueError: bad timing, angle or ``first_close`` shape.
    """
    if min(t_close, t_hold, t_move, t_final) <= 0 or release_duration < 0:
        raise ValueError("durations must be > 0 (release_duration >= 0)")
    if not math.isfinite(angle):
        raise ValueError(f"`angle` must be finite, got {angle}")
    fc = torch.as_tensor(first_close, dtype=torch.float64)
    if fc.shape not in ((3,), (3 * len(FIRST_GROUP),)):
        raise ValueError(f"`first_close` expected shape (3,) or ({3 * len(FIRST_GROUP)},), got "
                         f"{tuple(fc.shape)}")
    grasp = plan.grasp
    dt = torch.float64
    first = _actuator_index(hand, FIRST_GROUP)
    second = _actuator_index(hand, SECOND_GROUP)
    a_open = hand.clamp_actuators(torch.zeros(hand.n_actuators, dtype=dt))
    a_start = plan.pre_shape.to(dt).clone()
    a_start[first] = a_open[first]
    a_first = a_start.clone()
    a_first[first] = fc.repeat(len(FIRST_GROUP)) if fc.shape == (3,) else fc
    a_first = hand.clamp_actuators(a_first)
    s = minimum_jerk(torch.linspace(0.0, 1.0, n_close, dtype=dt))[:, None]
    t1 = torch.linspace(0.0, t_close, n_close, dtype=dt)
    a1 = a_start + s * (a_first - a_start)
    rel1 = t_close + 0.1
    c2 = rel1 + release_duration + 0.1
    a_second = a_first.clone()
    a_second[second] = plan.a_grasp.to(dt)[second]
    t2 = c2 + torch.linspace(0.0, t_close, n_close, dtype=dt)
    a2 = a_first + s * (a_second - a_first)
    rel2 = c2 + t_close + 0.1
    h0 = rel2 + release_duration + 0.1
    r0 = h0 + t_hold
    ax = default_rotation_axis(grasp) if axis is None else torch.as_tensor(axis, dtype=dt)
    if ax.shape != (3,) or float(ax.norm()) < 1e-12:
        raise ValueError(f"`axis` expected a nonzero (3,) vector, got shape {tuple(ax.shape)}")
    rv = float(angle) * ax / ax.norm()
    mot = object_motion_trajectory(hand, grasp, rotation=rv, targets=plan.targets,
                                   pre_shape=plan.pre_shape, a_grasp=plan.a_grasp,
                                   t_move=t_move, n_move=n_move, t_final=t_final, t_hold=t_hold)
    m0, m1 = mot.phases["move"]
    sel = (mot.t > m0 + 1e-9) & (mot.t <= m1 + 1e-9)
    a_move = a_second.expand(int(sel.sum()), -1).clone()
    a_move[:, second] = mot.a[sel][:, second]
    t_m = r0 + (mot.t[sel] - m0)
    end = r0 + t_move + t_final
    t = torch.cat([t1, t2, torch.tensor([r0], dtype=dt), t_m, torch.tensor([end], dtype=dt)])
    a = torch.cat([a1, a2, a_second[None], a_move, a_move[-1:]])
    phases = {"close_first": (0.0, t_close), "release_first": (rel1, rel1 + release_duration),
              "close_second": (c2, c2 + t_close),
              "release_second": (rel2, rel2 + release_duration), "hold": (h0, r0),
              "rotate": (r0, r0 + t_move), "final": (r0 + t_move, end)}
    return {"t": t, "a": a, "phases": phases,
            "releases": [(rel1, release_duration), (rel2, release_duration)],
            "rotation": rv, "ik_residual": mot.ik_residual}


def _rotvec(R: np.ndarray) -> np.ndarray:
    """Axis-angle vector (3,) of a rotation matrix (3, 3) (angles below pi)."""
    c = max(-1.0, min(1.0, 0.5 * (float(np.trace(R)) - 1.0)))
    ang = math.acos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = math.sin(ang)
    return 0.5 * w * (ang / s if s > 1e-9 else 1.0)


def _rotmat(v: np.ndarray) -> np.ndarray:
    """Rodrigues' formula for one axis-angle vector (3,)."""
    th = float(np.linalg.norm(v))
    if th < 1e-12:
        return np.eye(3)
    k = v / th
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(th) * K + (1.0 - math.cos(th)) * (K @ K)


class PoseFeedback:
    """Closed-loop object pose tracking for :meth:`Scene.run`'s ``controller`` hook.

    The model is a rigid grasp: the C contact points (``points``, hand frame, at the
    posture ``q_ref``) stay fixed on their links and on the object. The desired pose keeps
    the centre at ``center`` and turns the orientation measured at the start of ``window``
    by ``s(t) rotation`` (``s`` the minimum-jerk profile over ``window``).

    * Feedforward: the rotation integrated by resolved rates from ``q_ref``,
      ``da = J^+ G^T [0; ds rotation]`` per path step (``J`` the contacts' hand Jacobian in
      actuator space, controlled actuators only; ``G`` the grasp matrix; damped least
      squares, midpoint rule), or a given ``path``.
    * Feedback, every simulation step: the measured pose error ``e = [c_d - c;
      rotvec(R_d R^T)]`` (hand frame; the centre from ``t_on``, the orientation from the
      start of ``window``) drives a PI correction ``u = kp e + ki int e dt``, each part
      clamped (the integral held at the clamp), mapped as a virtual object twist the same
      way: ``da = J^+ G^T u``.

    From ``t_on`` the controlled joints' targets are the angles measured then plus ``grip``
    (the squeeze offsets of a :class:`TripodGrip`), plus the feedforward and the correction
    (joint limits enforced); the other joints keep the trajectory's targets.

    Args:
        hand: the hand.  base_pose: (4, 4) world pose of the hand root frame.
        links: C contact links.  points: (C, 3) contact points at ``q_ref``, hand frame.
        q_ref: (Q,) joint angles of the contacts' posture.
        actuators: indices of the controlled actuators.
        center: (3,) desired object centre, hand frame.
        rotation: (3,) commanded rotation vector (hand frame).
        window: (t0, t1) of the rotation (s).  t_on: when the feedback starts (s).
        grip: ``{joint: offset}`` (rad) added to the angles of the controlled joints measured
            at ``t_on``; None: the trajectory's targets at ``t_on`` are the base instead.
        kp, ki: rotation gains (1, 1/s).  translation_gains: (kp, ki) of the centre.
        max_rotation, max_translation: bounds of the correction (rad, m).
        n_path: resolved-rate steps of the feedforward.
        damping: damped least-squares factor.
        path: ``(s (K,), q (K, Q))``: a feedforward given as joint angles at profile values
            ``s`` (e.g. the trajectory's fingertip-IK samples) instead of the resolved rates.

    Attributes:
        log: per active step ``(t, |e_p| m, |e_r| rad, |u_p| m, |u_r| rad)``.

    Raises:
        ValueError: bad shapes, window, gains or bounds.
    """

    def __init__(self, hand, base_pose: Tensor, links: Sequence[str], points: Tensor,
                 q_ref: Tensor, actuators: Sequence[int], center: Tensor, rotation: Tensor,
                 window: tuple[float, float], t_on: float, *,
                 grip: dict[int, float] | None = None, kp: float = 1.0, ki: float = 4.0,
                 translation_gains: Sequence[float] = (1.0, 4.0), max_rotation: float = 0.3,
                 max_translation: float = 0.006, n_path: int = 30,
                 damping: float = 1e-6, path: tuple[Tensor, Tensor] | None = None) -> None:
        from grasp_analysis.contacts import grasp_matrix, hand_jacobian

        dt = torch.float64
        if len(links) == 0 or tuple(points.shape) != (len(links), 3):
            raise ValueError(f"`points` expected shape ({len(links)}, 3) for {len(links)} links, "
                             f"got {tuple(points.shape)}")
        if tuple(center.shape) != (3,) or tuple(rotation.shape) != (3,):
            raise ValueError("`center` and `rotation` expected shape (3,)")
        if not float(window[1]) > float(window[0]):
            raise ValueError(f"`window` must be (t0, t1) with t1 > t0, got {window}")
        if min(kp, ki, *translation_gains) < 0 or min(max_rotation, max_translation) <= 0 \
                or int(n_path) < 1:
            raise ValueError("gains must be >= 0, bounds > 0 and `n_path` >= 1")
        self.hand = hand
        self.actuators = list(actuators)
        A = hand.coupling[:, self.actuators].to(dt)  # (Q, n)
        self.joints = sorted({int(j) for j in torch.nonzero(A.abs().sum(-1)).flatten()})
        c = center.to(dt)
        q = q_ref.to(dt).clone()
        fk = hand.forward_kinematics(q)
        local = [fk[l][:3, :3].mT @ (pt.to(dt) - fk[l][:3, 3]) for l, pt in zip(links, points)]
        rv = rotation.to(dt)
        n = len(self.actuators)
        eye = torch.eye(n, dtype=dt)

        def rate_map(q):
            fk = hand.forward_kinematics(q)
            pts = torch.stack([fk[l][:3, :3] @ lp + fk[l][:3, 3] for l, lp in zip(links, local)])
            J = hand_jacobian(hand, q, list(links), pts, actuator_space=True)[:, self.actuators]
            GT = grasp_matrix(pts, c).mT
            return torch.linalg.solve(J.mT @ J + damping * eye, J.mT @ GT), pts

        if path is not None:  # a given feedforward: (s (K,), joint angles (K, Q))
            s, pq = path[0].to(dt), path[1].to(dt)
            maps = [rate_map(qk)[0] for qk in pq]
            dq = list(pq - pq[0])
        else:
            s = torch.linspace(0.0, 1.0, int(n_path) + 1, dtype=dt)
            maps, dq = [], [torch.zeros(hand.n_joints, dtype=dt)]
            M, _ = rate_map(q)
            maps.append(M)
            for k in range(int(n_path)):  # midpoint rule: the map half way along each step
                step = torch.cat([torch.zeros(3, dtype=dt), (s[k + 1] - s[k]) * rv])
                M_mid, _ = rate_map(q + 0.5 * A @ (M @ step))
                q = q + A @ (M_mid @ step)
                M, _ = rate_map(q)
                maps.append(M)
                dq.append(q - q_ref.to(dt))
        self._s = s.numpy()
        self._maps = torch.stack(maps).numpy()  # (K, n, 6)
        self._dq = torch.stack(dq).numpy()  # (K, Q) feedforward joint increments
        self._A = A.numpy()
        self._lo, self._hi = hand.lower.to(dt).numpy(), hand.upper.to(dt).numpy()
        Binv = torch.linalg.inv(base_pose.to(dt)).numpy()
        self._Rb, self._pb = Binv[:3, :3], Binv[:3, 3]
        self.center = c.numpy()
        self.rotation = rv.numpy()
        self.window = (float(window[0]), float(window[1]))
        self.t_on = float(t_on)
        self._kp = np.array([float(translation_gains[0])] * 3 + [float(kp)] * 3)
        self._ki = np.array([float(translation_gains[1])] * 3 + [float(ki)] * 3)
        self.max_rotation, self.max_translation = float(max_rotation), float(max_translation)
        self.grip = None if grip is None else {int(j): float(v) for j, v in grip.items()}
        self._R_ref = None
        self._anchored = False
        self._base = None
        self._int = np.zeros(6)
        self._last = 0.0
        #: per active step: (t, |e_p| m, |e_r| rad, |u_p| m, |u_r| rad)
        self.log: list[tuple[float, float, float, float, float]] = []

    def progress(self, t: float) -> float:
        """The minimum-jerk rotation profile s(t) in [0, 1]."""
        t0, t1 = self.window
        s = min(max((t - t0) / (t1 - t0), 0.0), 1.0)
        return s ** 3 * (10.0 - 15.0 * s + 6.0 * s ** 2)

    def desired(self, t: float) -> np.ndarray:
        """(3, 3) desired orientation at time ``t`` (hand frame, once the feedback is on)."""
        return _rotmat(self.progress(t) * self.rotation) @ self._R_ref

    def _along(self, s: float, table: np.ndarray) -> np.ndarray:
        k = int(np.searchsorted(self._s, s))
        if k <= 0:
            return table[0]
        if k >= len(self._s):
            return table[-1]
        w = (s - self._s[k - 1]) / (self._s[k] - self._s[k - 1])
        return (1.0 - w) * table[k - 1] + w * table[k]

    def __call__(self, state) -> list | None:
        if state.time < self.t_on:
            return None
        R = self._Rb @ np.asarray(p.getMatrixFromQuaternion(state.object_orientation)).reshape(3, 3)
        c = self._Rb @ np.asarray(state.object_position) + self._pb
        if self._R_ref is None:
            self._R_ref = R
            self._last = state.time
            if self.grip is None:  # keep the trajectory's squeeze
                base = np.asarray(state.targets, dtype=np.float64).copy()
            else:
                base = np.asarray(state.q, dtype=np.float64).copy()
                for j, d in self.grip.items():
                    base[j] += d
            self._base = base
        if not self._anchored and state.time >= self.window[0]:
            # the commanded rotation is relative to the orientation at its start
            self._R_ref = R
            self._anchored = True
        dt = state.time - self._last
        self._last = state.time
        e = np.concatenate([self.center - c, _rotvec(self.desired(state.time) @ R.T)
                            if self._anchored else np.zeros(3)])
        self._int += e * dt
        u = self._kp * e + self._ki * self._int
        for sl, bound in ((slice(0, 3), self.max_translation), (slice(3, 6), self.max_rotation)):
            nrm = float(np.linalg.norm(u[sl]))
            if nrm > bound:  # clamp, and hold the integral where the clamp sits
                u[sl] *= bound / nrm
                if self._ki[sl][0] > 0:
                    self._int[sl] = (u[sl] - self._kp[sl] * e[sl]) / self._ki[sl]
        self.log.append((state.time, float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:])),
                         float(np.linalg.norm(u[:3])), float(np.linalg.norm(u[3:]))))
        s = self.progress(state.time)
        q = self._base + self._along(s, self._dq) + self._A @ (self._along(s, self._maps) @ u)
        tgt = np.asarray(state.targets, dtype=np.float64)
        tgt[self.joints] = q[self.joints]
        return np.clip(tgt, self._lo, self._hi).tolist()


@dataclass
class TripodGrip:
    """A grip of a finger group: per-joint motor bounds and squeeze offsets.

    Attributes:
        bounds: (Q,) motor force bounds (N m), ``hand.joint_names`` order.
        offsets: ``{joint index: rad}`` added to the measured angles of the group's master
            joints when the grip starts (nonzero for the squeezing joints only).
        squeeze_joints: the squeezing joint of each finger.
        torques: ``{squeezing joint: tau*}`` (N m), the torques of the optimal forces.
        evaluation: the grasp analysis of the contacts it was computed on.
    """

    bounds: list
    offsets: dict
    squeeze_joints: list
    torques: dict
    evaluation: GraspEvaluation


def tripod_grip(hand, result: SceneResult, step: int, fingers: Sequence[str],
                max_force: float, *, hold_force: float = 0.6, mu: float = 1.0,
                f_min: float = 1.0, f_max: float = 10.0, squeeze: float = 0.1,
                floor: float = 0.02) -> TripodGrip:
    """One squeezing joint per finger, the other joints holding their angles.

    On PyBullet's contacts of ``result`` at ``step`` (merged per link, the measured
    joints): :func:`experiments.scenes.analysis.evaluate_step` gives the optimal contact
    forces ``lam*`` (internal forces balancing the weight, Eq. 42-43) and the hand Jacobian
    ``J``, hence the joint torques ``tau* = J^T lam*``. Each finger's squeezing joint is its
    master joint with the largest normal-force moment arm ``|sum_i J_ij . n_i|`` (over the
    finger's contacts); its bound is ``max(|tau*_j|, floor)`` (at most ``hold_force``) and
    its offset ``squeeze sign(tau*_j)``: commanded past its measured angle, it saturates
    and presses with ``tau*_j``. The fingers' other joints (coupled ones included) get the
    bound ``hold_force`` and no offset: commanded to their measured angles they hold, and
    the object is caged rigidly while three saturated joints set the squeeze. The joints of
    other fingers keep ``max_force``.

    Args:
        hand: the hand.  result: a run whose ``step`` shows the group's grasp.
        fingers: the group's fingers.  max_force: bound of the other joints (N m).
        hold_force: bound of the holding joints (N m, in (0, 1]).
        mu, f_min, f_max: the force-closure analysis parameters (friction, N, N).
        squeeze: offset of the squeezing joints past their measured angles (rad, > 0).
        floor: least bound of a squeezing joint (N m).

    Returns:
        :class:`TripodGrip`.

    Raises:
        ValueError: bad bounds, or a finger without a contact at ``step``.
    """
    if not 0.0 < hold_force <= 1.0:
        raise ValueError(f"`hold_force` must lie in (0, 1] N m, got {hold_force}")
    if not (squeeze > 0 and floor > 0 and max_force > 0):
        raise ValueError("`squeeze`, `floor` and `max_force` must be > 0")
    ev = evaluate_step(result, step, mu=mu, f_min=f_min, f_max=f_max)
    tau = ev.J.mT @ ev.optimal_forces
    bounds = torch.full((hand.n_joints,), float(max_force), dtype=torch.float64)
    masters = [hand.joint_names.index(n) for n in hand.actuator_names if n in hand.joint_names]
    offsets, chosen, torques = {}, [], {}
    for f in fingers:
        rows = [i for i, fi in enumerate(ev.fingers) if fi == f]
        if not rows:
            raise ValueError(f"finger {f!r} does not touch the object at step {step}")
        js = [j for j in masters if hand.joint_names[j].split("_")[0] == f]
        for j, name in enumerate(hand.joint_names):
            if name.split("_")[0] == f:
                bounds[j] = hold_force
        for j in js:
            offsets[j] = 0.0
        arm = [abs(float(sum(ev.J[3 * i:3 * i + 3, j] @ ev.normals[i] for i in rows)))
               for j in js]
        j = js[max(range(len(js)), key=lambda k: arm[k])]
        bounds[j] = min(max(abs(float(tau[j])), floor), hold_force)
        offsets[j] = squeeze * (1.0 if float(tau[j]) >= 0 else -1.0)
        chosen.append(hand.joint_names[j])
        torques[hand.joint_names[j]] = float(tau[j])
    return TripodGrip(bounds.tolist(), offsets, chosen, torques, ev)


def _fingers(hand, result, start: int) -> list[str]:
    """The fingers (or "palm") touching a run's object from step ``start`` on."""
    links = {result.link_names[int(k)] for k in result.contact_link[result.contact_step >= start]}
    return sorted({hand.finger_of_link(n) or n for n in links})



def priority_task(hand="dexmart", *, seed: int = 0, snapshots: str | Path | None = None,
                  gif: str | Path | None = None, sphere: Primitive | None = None,
                  rod: Primitive | None = None, plan: ExecutableGrasp | None = None,
                  angle: float = 0.4, axis: Sequence[float] | None = None,
                  first_close: Sequence[float] = (-0.35, 1.5, 1.6),
                  object_mass: float = 0.05, rod_mass: float = 0.01, friction: float = 1.0,
                  spinning_friction: float = 0.002, max_force: float = 0.3,
                  t_move: float = 1.5, t_hold: float = 0.5,
                  tolerance_translation: float = 0.005,
                  tolerance_rotation: float = math.radians(5.0), min_rotation_ratio: float = 0.5,
                  max_rotation_ratio: float = 1.5, max_direction_error: float = 0.35,
                  seeds: Sequence[int] | None = None, n_samples: int = 256,
                  camera: dict | None = None, split_fingers: bool = True,
                  friction_anchor: bool = True, max_ik_residual: float = 0.002,
                  closed_loop: bool = True, hold_force: float = 0.6, squeeze: float = 0.1,
                  gains: Sequence[float] = (1.0, 4.0),
                  translation_gains: Sequence[float] = (1.0, 4.0)) -> TaskOutcome:
    """Run the priority task (module docstring) and judge it.

    Args:
        hand: hand name or ``Hand`` (a five-finger hand with the module's finger groups).
        seed: planning seed of the tripod (seeds ``seed .. seed + 15`` unless ``seeds``).
        snapshots: directory for a PNG at the start of each phase and at the end.
        gif: path of an animated GIF of the run.
        sphere: object 2 (default a 25 mm radius sphere; placed by the grasp planner).
        rod: object 1 (default :func:`default_rod`), hand frame.
        plan: a ready tripod plan for object 2 (skips planning).
        angle: commanded rotation of object 2, rad.  axis: its axis (hand frame; default the
            tripod's rolling axis).
        first_close: ring / little (abd, mcp, pip) closed commands, rad (three values for
            both or six, see :func:`priority_trajectory`).
        object_mass, rod_mass: kg.  friction: Coulomb friction of every contact.
        spinning_friction: soft-finger torsional friction of the sphere's contacts with the
            finger pads (m; the rod, held in a hook of the fingers' sides, has none).
        max_force: motor force bound of the joints outside the tripod's grip, and of every
            joint in the open-loop variant (N m).
        tolerance_translation, tolerance_rotation: object 1's allowed pose change (m, rad).
        min_rotation_ratio, max_rotation_ratio: bounds of object 2's achieved fraction of
            ``angle`` (about the commanded axis).
        max_direction_error: largest angle between the achieved and the commanded rotation
            vectors (rad).
        split_fingers: the hand as one multibody per finger (the runner's default).
        friction_anchor: the scene's friction anchors (see :class:`Scene`).
        max_ik_residual: the planner skips tripods whose commanded rotation the fingertip IK
            cannot follow within this distance (m; a ready ``plan`` is used as it is).
        closed_loop: the tripod's grip from the grasp analysis (:func:`tripod_grip`) and the
            rotation under :class:`PoseFeedback`; False: the open-loop fingertip-IK
            trajectory with every motor bounded by ``max_force``.
        hold_force, squeeze: :func:`tripod_grip`'s holding bound (N m) and squeeze offset
            (rad).
        gains, translation_gains: (kp, ki) of the feedback's rotation and centre loops.

    Returns:
        :class:`TaskOutcome` (``result``: the run seen from object 2; ``result.info["first"]``
        the run seen from object 1, ``"plan"``, ``"trajectory"``, ``"grip"`` (the
        :class:`TripodGrip`, closed loop), ``"calibration"`` (the run it was computed on),
        ``"controller"`` (the :class:`PoseFeedback`), ``"rejected_plans"``,
        ``"steps_objects_touching"``).

    Raises:
        ValueError: bad values, a hand without the finger groups, the objects overlapping
            each other or the hand at the start.
    """
    from hand_models.hand import load_hand

    if isinstance(hand, (str, Path)):
        hand = load_hand(hand)
    missing = [f for f in FIRST_GROUP + SECOND_GROUP if f not in hand.finger_names]
    if missing:
        raise ValueError(f"hand {hand.name!r} lacks fingers {missing} of the task's groups")
    for name, v in (("object_mass", object_mass), ("rod_mass", rod_mass),
                    ("max_force", max_force), ("tolerance_translation", tolerance_translation),
                    ("tolerance_rotation", tolerance_rotation), ("t_move", t_move),
                    ("t_hold", t_hold), ("max_direction_error", max_direction_error),
                    ("squeeze", squeeze)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"`{name}` must be a finite number > 0, got {v!r}")
    for name, v in (("friction", friction), ("spinning_friction", spinning_friction)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise ValueError(f"`{name}` must be a finite number >= 0, got {v!r}")
    if not 0.0 < min_rotation_ratio <= 1.0:
        raise ValueError(f"`min_rotation_ratio` must lie in (0, 1], got {min_rotation_ratio}")
    if not max_rotation_ratio >= 1.0:
        raise ValueError(f"`max_rotation_ratio` must be >= 1, got {max_rotation_ratio}")
    if not 0.0 < hold_force <= 1.0:
        raise ValueError(f"`hold_force` must lie in (0, 1] N m, got {hold_force}")
    if not (math.isfinite(angle) and angle != 0.0):
        raise ValueError(f"`angle` must be finite and nonzero, got {angle}")
    sphere = Sphere(0.025) if sphere is None else sphere
    rod = default_rod() if rod is None else rod
    if not isinstance(rod, Primitive) or not isinstance(sphere, Primitive):
        raise ValueError("`rod` and `sphere` must be hand_models.objects primitives")

    def make_scene(o, forces=None):
        return Scene(hand, o, object_mass=object_mass, friction=friction,
                     spinning_friction=spinning_friction,
                     max_force=max_force if forces is None else forces, seed=seed,
                     split_fingers=split_fingers, friction_anchor=friction_anchor)

    ax = None if axis is None else torch.as_tensor(axis, dtype=torch.float64)

    def trajectory(pl: ExecutableGrasp) -> dict:
        return priority_trajectory(hand, pl, first_close=first_close, angle=angle, axis=ax,
                                   t_move=t_move, t_hold=t_hold)

    rejected = []
    if plan is None:
        # the first executable tripod whose commanded rotation the fingers can reach: a
        # rotation the fingertip IK cannot follow leaves the sphere's motion to the slips
        # of the contacts (turns of the wrong sense were measured with 12-18 mm residuals)
        for s in (range(seed, seed + 16) if seeds is None else seeds):
            try:
                cand = plan_executable_grasp(hand, sphere, "tripodal", make_scene, seeds=[s],
                                             n_samples=n_samples)
            except ValueError as err:
                rejected.append((int(s), str(err)))
                continue
            traj = trajectory(cand)
            worst = float(traj["ik_residual"].max())
            if worst <= max_ik_residual:
                plan = cand
                break
            rejected.append((int(s), f"rotation out of reach (IK residual {worst * 1e3:.1f} mm)"))
        if plan is None:
            raise ValueError(f"no executable tripod can make the commanded rotation; attempts: "
                             f"{rejected}")
    else:
        traj = trajectory(plan)
    (rel1, dur1), (rel2, dur2) = traj["releases"]
    r0, r1 = traj["phases"]["rotate"]
    cm = {"rotation": traj["rotation"], "translation": torch.zeros(3, dtype=torch.float64),
          "window": (r0, traj["phases"]["final"][1])}

    def execute(forces, controller=None, duration=None, images=False) -> SceneResult:
        with make_scene(plan.grasp.object, forces) as scene:
            # the rod sits in a hook of the fingers' sides and the palm: point contacts
            # with friction, no soft-finger torsion (that is the finger pads' model)
            rod_w = rod.with_pose(scene.base_pose.to(rod.pose) @ rod.pose)
            rod_id = rod_w.to_pybullet(scene.client, mass=rod_mass, friction=friction,
                                       rgba=(0.2, 0.4, 0.8, 1.0))
            p.changeDynamics(rod_id, -1, frictionAnchor=int(friction_anchor),
                             physicsClientId=scene.client)
            scene.add_body(rod_id, name="rod")
            p.performCollisionDetection(physicsClientId=scene.client)
            if p.getClosestPoints(rod_id, scene.object_id, 0.002, physicsClientId=scene.client):
                raise ValueError("objects overlap at the start (the rod and the sphere are "
                                 "within 2 mm of each other); move the rod")
            mid = 0.5 * (scene.object_world.position + (scene.base_pose @ rod.pose)[:3, 3])
            cam = {"target": mid.tolist(), "distance": 0.22, "yaw": 60.0, "pitch": 25.0}
            cam.update(camera or {})
            ctrl = controller(scene) if controller is not None else None
            res = scene.run(traj["t"], a=traj["a"], phases=traj["phases"], release_time=rel2,
                            release_duration=dur2, body_releases={"rod": (rel1, dur1)},
                            commanded_motion=cm, snapshots=snapshots if images else None,
                            gif=gif if images else None, camera=cam, controller=ctrl,
                            duration=duration)
            res.info["controller"] = ctrl
            return res

    grip = cal = None
    forces = max_force
    if closed_loop:
        # calibration: the same run up to the sphere's release, whose contacts (PyBullet's,
        # not the planner's points: a calibrated thumb can touch 10-15 mm away from its
        # planned point) give the grip and the feedback's rigid-grasp model
        cal = execute(max_force, duration=rel2)
        try:
            grip = tripod_grip(hand, cal, cal.n_steps - 1, SECOND_GROUP, max_force,
                               hold_force=hold_force, mu=max(float(friction), 1e-3),
                               squeeze=squeeze)
        except ValueError as err:
            raise ValueError(f"the tripod's closing (plan seed {plan.seed}) does not give a "
                             f"grip: {err}; plan another tripod (`seed`)") from None
        forces = grip.bounds

    def make_controller(scene):
        ev = grip.evaluation
        return PoseFeedback(hand, scene.base_pose, ev.links, ev.points, cal.q[-1],
                            _actuator_index(hand, SECOND_GROUP), ev.center, traj["rotation"],
                            (r0, r1), rel2, grip=grip.offsets, kp=gains[0], ki=gains[1],
                            translation_gains=translation_gains)

    result = execute(forces, make_controller if closed_loop else None, images=True)
    ctrl = result.info["controller"]
    first = result.as_seen_from("rod")
    i0, i1 = result.step_at(r0), result.n_steps - 1
    disp1 = object_displacement(first, i0, i1)
    P0, P1 = result.object_pose[i0], result.object_pose[i1]
    rot2 = rotation_vector(P1[:3, :3] @ P0[:3, :3].mT)
    ax = traj["rotation"] / traj["rotation"].norm()
    h0 = result.step_at(traj["phases"]["hold"][0])
    held = not detect_drop(result, h0)["dropped"] and not detect_drop(first, h0)["dropped"]
    ratio = float(rot2 @ ax) / angle
    criteria = {
        "first_translation": disp1["max_translation"], "first_rotation": disp1["max_rotation"],
        "second_rotation": float(rot2 @ ax), "second_rotation_ratio": ratio,
        "second_rotation_overshoot": ratio - 1.0,
        "held": bool(held), "commanded_angle": float(angle),
        "second_translation": float((P1[:3, 3] - P0[:3, 3]).norm()),
        "second_direction_error": float(torch.acos((rot2 @ ax / rot2.norm().clamp_min(1e-12))
                                                   .clamp(-1.0, 1.0))),
        "first_contacts_links": sorted({first.link_names[int(k)] for k in
                                        first.contact_link[first.contact_step >= i0]}),
        "second_fingers": _fingers(hand, result, i0),
        "ik_residual": float(traj["ik_residual"].max())}
    # each group keeps its own object: the sphere touched by the tripod's fingers only
    criteria["groups_separate"] = bool(
        set(criteria["second_fingers"]) <= set(SECOND_GROUP)
        and set(_fingers(hand, first, i0)) <= set(FIRST_GROUP) | {"palm"}
        and not bool(result.bodies["rod"].touching_object[i0:].any()))
    thresholds = {"first_translation": ("<=", float(tolerance_translation)),
                  "first_rotation": ("<=", float(tolerance_rotation)),
                  "second_rotation_ratio": (">=", float(min_rotation_ratio)),
                  "second_rotation_overshoot": ("<=", float(max_rotation_ratio) - 1.0),
                  "second_direction_error": ("<=", float(max_direction_error)),
                  "held": ("==", True), "groups_separate": ("==", True)}
    result.info.update(first=first, plan=plan, trajectory=traj, rejected_plans=rejected,
                       controller=ctrl, grip=grip, calibration=cal,
                       steps_objects_touching=int(result.bodies["rod"].touching_object.sum()))
    return TaskOutcome("priority", result, criteria, thresholds,
                       judge_criteria(criteria, thresholds))
