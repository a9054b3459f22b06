"""Pouring (the paper's rotation primitive with the arm): a cup grasped by the fingers is
tilted by the wrist and brought back upright without a drop.

The scene: the hand's base is carried by a stiff constraint (``movable_base``, the "arm"),
palm down (identity base orientation); the cup is a solid
:class:`~hand_models.objects.Cylinder` (default radius 20 mm, height 60 mm, 50 g), axis
vertical, held by a precision grasp planned with
:func:`experiments.scenes.tasks.plan_executable_grasp` (default a four-finger grasp: the
thumb against index, middle and ring). The run:

* **close / release / hold**: the grasp of :func:`experiments.scenes.tasks.grasp_trajectory`
  (the support fades, the hand alone holds the cup, 0.3 s hold);
* **pour**: the wrist turns by ``angle`` about the world ``axis`` through the cup's centre
  and back (a there-and-back minimum-jerk profile over ``t_move``), the fingers keeping
  their grasp (constant actuator command);
* **final**: the wrist holds upright for ``t_final``.

Criteria (measured on the recorded run, from the start of the pour): ``peak_tilt``, the
largest angle of the cup's axis from its start direction (world frame, rad), ``>= min_tilt``
(30 deg); ``final_tilt``, that angle at the end, ``<= back_tolerance`` (5 deg); ``held``, no
drop (no 0.1 s without hand contact) and the cup's centre within 1 cm of its place in the
hand throughout. Also reported: ``max_pivot`` and ``final_pivot``, the largest and the final
angle between the cup's axis in the **hand** frame and its direction at the start of the
pour (how far the cup turns inside the grasp: the failure mode), ``max_shift``, the largest
displacement of the cup's centre in the hand (m), and ``commanded_angle``.

Static friction without creep (``friction_anchor``, the lever that mattered): PyBullet's
friction is solved on velocities, so a contact that should stick drifts slowly. A *friction
anchor* (PyBullet's ``frictionAnchor`` flag, the Scene's ``friction_anchor``) keeps a
sticking contact at its point on both bodies and still lets it slide beyond the Coulomb
bound. Without it a plain hold (no pour) of a planned tripod turns the
cup by up to 3-30 deg inside the hand within 6 s (planning seeds 3, 4, 13, mu 1, hard or
3 mm soft fingers; 1-14 deg with a welded base, 200 solver iterations or a 1/960 s step),
with it by 0.1-0.5 deg; the pour failed on that creep (before: peak 38-48 deg, back only to
8-15 deg).

Measured (Dexmart; the defaults: four-finger grasp, mu 1, hard fingers, 0.3 N m per joint,
1 mm squeeze, 40 deg in a 3 s pour; the default planning seeds 0..7 give grasp seed 7):
peak tilt 39.9 deg, back to 0.5 deg, largest pivot 0.5 deg, the cup 0.3 mm off its place in
the hand: success. Sweeps (each run: peak / final tilt, deg):

* the first three executable grasps (planning seeds 7, 8, 10) x mu 0.8 / 1.0 / 1.5 x 35 /
  45 / 60 deg: **26 of 27** succeed (peak within 2 deg of the command, back to 0.0-2.2 deg,
  pivot <= 2.5 deg, shift <= 0.8 mm); the failure, seed 8 at mu 1.5 and 45 deg (52.8 /
  8.0), is one slip: at 35 deg of tilt the index finger unloads and the cup turns 8 deg in
  the grasp (the same grasp passes at 35 and 60 deg). The same 27 with a 2 s or a 5 s pour,
  0.5 N m motors or a 2 s final hold: 26 of 27 each (a slip of seed 8 at mu 1.5 again; the
  longer final hold changes no number: nothing creeps);
* later grasps (seeds 13 at mu 1.5, 14, 22, 23; seed 20, and 13 at mu <= 1, fail the
  planner's trial hold): 26 of 30; seed 23 comes back 11.7-12.9 deg tilted at mu 1 and
  11.6 deg at mu 1.5 / 60 deg: its index, middle and ring fingers press at the friction
  limit already before the pour (``f_t = mu f_n``) and slide while the cup tilts.

Levers (on the 27 runs of the first sweep unless said):

* friction anchors off: **0 of 27** (back 2.5-49 deg, 18 drops: the cup moves over 1 cm in
  the hand);
* squeeze 1.5 mm: 27 of 27 and 33 of 42 on the later grasps (seed 14 fails, 23 once);
  2 mm: 27 of 27 and 24 of 39 (seed 20 becomes a thumb-ring pinch, index and middle
  unloaded, and swings 10-35 deg in 6 of 9 runs; seed 14 fails all 6, 23 at mu 0.8); 1 mm
  keeps the most (52 of 57) and its trial hold rejects seed 20;
* grasp type: an executable tripod pours as well (15 of 15 runs: seed 13, and seeds 3 and
  4 where mu 1.5 lets them pass the trial hold; seed 21 at 40 deg), but only 2 of 24
  planning seeds give one at mu 1, against 6 of 24 for four fingers; five fingers (seeds 0,
  1, 2): 23 of 27;
* soft fingers (SynGrasp's torsional friction) hurt here: spinning friction 2 mm: 18 of 27
  (seed 10 comes back 13-18 deg tilted); at 2 mm squeeze, where hard fingers give 27 of 27,
  1 mm / 3 mm give 17 / 14 of 27;
* the motor bound (0.5 N m) and the pour's speed (2 s, 5 s): no change (above);
* grasp height: the planner centres the cup between the fingertips, so the contacts' mean
  height lies within 2 mm of the cup's centre of mass for every four-finger grasp here
  (heights spread over 16-37 mm); the spread does not predict the outcome (seed 8 spans
  37 mm and passes, seed 23 26 mm and slides). Levelling a planned tripod's contacts to the
  centre's height by fingertip IK leaves 4-7 mm residuals (seeds 3, 4: the index finger
  cannot reach 20-25 mm lower).

Convention:
    World frame z up; the hand starts palm down (identity base orientation), so its root
    frame and the world differ by a translation. Angles in radians, lengths in metres,
    times in seconds.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import torch
from torch import Tensor

from hand_models.objects import Cylinder

from ..motion import axis_angle_to_matrix, there_and_back
from .runner import Scene
from .tasks import (ExecutableGrasp, SceneTrajectory, TaskOutcome, grasp_trajectory,
                    judge_criteria, plan_executable_grasp)

__all__ = ["pouring_task", "axis_deviation", "pour_base_poses"]

#: How far (m) the cup's centre may move in the hand before it counts as dropped.
_HOLD_DISTANCE = 0.01
#: Hold before the pour (s) after the support has faded.
_T_HOLD = 0.3


def axis_deviation(poses: Tensor, start: int = 0) -> Tensor:
    """Angle between an object's local z axis at each step from ``start`` and at ``start``.

    Args:
        poses: (T, 4, 4) object poses (any one frame: the world for the tilt, the hand
            root frame for the pivot inside the grasp).
        start: the reference step (0 <= start < T).

    Returns:
        (T - start,) angles in [0, pi], rad (0 at ``start``).

    Raises:
        ValueError: bad shape or ``start`` outside the poses.
    """
    if poses.dim() != 3 or poses.shape[-2:] != (4, 4):
        raise ValueError(f"`poses` expected shape (T, 4, 4), got {tuple(poses.shape)}")
    if not 0 <= int(start) < poses.shape[0]:
        raise ValueError(f"`start` must lie in [0, {poses.shape[0] - 1}], got {start}")
    z = poses[int(start):, :3, 2]
    z = z / z.norm(dim=-1, keepdim=True)
    # atan2 of |z x z0| and z . z0: accurate at small angles too (acos is not)
    return torch.atan2(torch.linalg.cross(z, z[:1].expand_as(z)).norm(dim=-1),
                       (z @ z[0]).clamp(-1.0, 1.0))


def pour_base_poses(base_pose: Tensor, center: Tensor, rotation: Tensor, s: Tensor) -> Tensor:
    """World poses of the hand root frame turned about an axis through ``center``.

    The root frame ``B0`` (4, 4) is rotated by ``R(theta)`` with ``theta = there_and_back(s)``
    times the axis-angle vector ``rotation`` (3,), world frame, about the point ``center``
    (3,): ``R B0`` for the orientation, ``c + R (b0 - c)`` for the origin.

    Args:
        base_pose: (4, 4) start pose.  center: (3,).  rotation: (3,) axis times the peak
            angle (rad).  s: (K,) phases in [0, 1].

    Returns:
        (K, 4, 4) poses (``B0`` at s = 0 and 1, the full turn at s = 0.5).
    """
    dt = base_pose.dtype
    theta = there_and_back(s.to(dt))
    R = axis_angle_to_matrix(theta[:, None] * rotation.to(dt))
    out = torch.eye(4, dtype=dt).repeat(s.shape[0], 1, 1)
    out[:, :3, :3] = R @ base_pose[:3, :3]
    out[:, :3, 3] = center + (base_pose[:3, 3] - center) @ R.mT
    return out


def _check_inputs(cup, angle, axis, t_move, t_final, n_move, min_tilt, back_tolerance
                  ) -> Tensor:
    if not isinstance(cup, Cylinder):
        raise ValueError(f"the cup must be a hand_models.objects.Cylinder (axis its local z), "
                         f"got {type(cup).__name__}")
    if not (math.isfinite(angle) and 0.0 < angle < math.pi):
        raise ValueError(f"`angle` must lie in (0, pi) rad, got {angle}")
    ax = torch.as_tensor(axis, dtype=torch.float64)
    if ax.shape != (3,) or not bool(torch.isfinite(ax).all()) or float(ax.norm()) < 1e-9:
        raise ValueError(f"`axis` must be a finite non-zero (3,) vector, got {axis}")
    if not t_move > 0 or not t_final >= 0:
        raise ValueError(f"`t_move` must be > 0 and `t_final` >= 0, got {t_move} and {t_final}")
    if isinstance(n_move, bool) or not isinstance(n_move, int) or n_move < 3:
        raise ValueError(f"`n_move` must be an int >= 3, got {n_move!r}")
    if not min_tilt > 0 or not back_tolerance > 0:
        raise ValueError(f"`min_tilt` and `back_tolerance` must be > 0, got {min_tilt} and "
                         f"{back_tolerance}")
    return ax / ax.norm()


def pouring_task(hand="dexmart", *, cup: Cylinder | None = None,
                 grasp_type: str | int = "quadpodal", angle: float = 0.7,
                 axis: Sequence[float] = (1.0, 0.0, 0.0), t_move: float = 3.0,
                 n_move: int = 61, t_final: float = 0.5, plan: ExecutableGrasp | None = None,
                 seed: int = 0, seeds: Sequence[int] | None = None, n_samples: int = 256,
                 object_mass: float = 0.05, friction: float = 1.0,
                 spinning_friction: float = 0.0, max_force: float | Sequence[float] = 0.3,
                 squeeze: float = 0.001, friction_anchor: bool = True,
                 min_tilt: float = math.radians(30.0), back_tolerance: float = math.radians(5.0),
                 base_orientation: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
                 snapshots: str | Path | None = None, gif: str | Path | None = None,
                 scene_kw: dict | None = None) -> TaskOutcome:
    """Pour: grasp a cup, turn the wrist by ``angle`` about ``axis`` and back (module
    docstring).

    Args:
        hand: hand name or ``Hand``.
        cup: the cup, a :class:`~hand_models.objects.Cylinder` (default radius 20 mm,
            height 60 mm); its pose is replaced by the grasp's placement.
        grasp_type: fingers of the precision grasp (default ``"quadpodal"``).
        angle: peak wrist turn, rad, in (0, pi) (default 0.7, 40 deg).
        axis: (3,) world axis of the turn (through the cup's centre).
        t_move: duration of the turn and the return, s.  n_move: its samples (>= 3).
        t_final: upright hold after the return, s.
        plan: a ready :class:`~experiments.scenes.tasks.ExecutableGrasp` of the cup.
        seed: the scene's seed; planning seeds ``seed .. seed + 7`` unless ``seeds``.
        n_samples: grasp-planning samples.
        object_mass, friction, spinning_friction, max_force: scene parameters (see
            :class:`~experiments.scenes.runner.Scene`; friction is the Coulomb coefficient,
            spinning friction the soft-finger torsional length, m, max_force in N m per
            joint, a number or (Q,)).
        squeeze: how far the fingers' collision shapes are commanded into the cup, m.
        friction_anchor: static friction without creep (module docstring; the Scene's
            ``friction_anchor``).
        min_tilt, back_tolerance: the thresholds of ``peak_tilt`` and ``final_tilt``, rad.
        base_orientation: (4,) world orientation (x, y, z, w) of the hand at the start.
        snapshots, gif: images (see :meth:`~experiments.scenes.runner.Scene.run`).
        scene_kw: more :class:`~experiments.scenes.runner.Scene` arguments.

    Returns:
        :class:`~experiments.scenes.tasks.TaskOutcome`; ``result.info`` holds ``"plan"``,
        ``"trajectory"`` (the fingers' actuator command), ``"base_poses"`` (K, 4, 4) the
        commanded wrist poses at its time stamps, ``"wrist_rotation"`` (3,) the peak turn
        (world axis-angle), ``"tilt"`` and ``"pivot"`` (T - i0,) the two angles per step
        from the pour's start step ``i0``.

    Raises:
        ValueError: a cup that is not a cylinder, a non-positive or too large angle, a zero
            axis, bad durations or thresholds; no executable grasp (the planner's message).
    """
    from hand_models.hand import load_hand

    from .analysis import detect_drop

    cup = Cylinder(0.02, 0.06) if cup is None else cup
    ax = _check_inputs(cup, angle, axis, t_move, t_final, n_move, min_tilt, back_tolerance)
    if isinstance(hand, (str, Path)):
        hand = load_hand(hand)

    def make_scene(o):
        return Scene(hand, o, object_mass=object_mass, friction=friction,
                     spinning_friction=spinning_friction, friction_anchor=friction_anchor,
                     max_force=max_force, movable_base=True,
                     base_orientation=base_orientation, seed=seed, **(scene_kw or {}))

    if plan is None:
        plan = plan_executable_grasp(hand, cup, grasp_type, make_scene, squeeze=squeeze,
                                     n_samples=n_samples,
                                     seeds=range(seed, seed + 8) if seeds is None else seeds)
    base = grasp_trajectory(hand, plan.grasp, pre_shape=plan.pre_shape, a_grasp=plan.a_grasp,
                            t_hold=_T_HOLD)
    dt = base.t.dtype
    t0 = base.duration
    s = torch.linspace(0.0, 1.0, n_move, dtype=dt)[1:]
    end = t0 + t_move + t_final
    t = torch.cat([base.t, t0 + s * t_move, torch.tensor([end], dtype=dt)])
    a = torch.cat([base.a, base.a[-1:].expand(n_move, -1)])
    phases = dict(base.phases)
    phases.update({"pour": (t0, t0 + t_move), "final": (t0 + t_move, end)})
    with make_scene(plan.grasp.object) as scene:
        B0 = scene.base_pose.to(dt)
        c = (B0 @ plan.grasp.object.pose.to(dt))[:3, 3]
        turn = pour_base_poses(B0, c, angle * ax, s)
        base_poses = torch.cat([B0.expand(base.t.shape[0], 4, 4), turn, B0[None]])
        traj = SceneTrajectory(t=t, a=a, phases=phases, release_time=base.release_time,
                               release_duration=base.release_duration,
                               ik_residual=base.ik_residual)
        result = scene.run(t, a=a, phases=phases, release_time=base.release_time,
                           release_duration=base.release_duration, base_poses=base_poses,
                           snapshots=snapshots, gif=gif)
    i0 = result.step_at(t0)
    tilt = axis_deviation(result.object_pose_world, i0)
    pivot = axis_deviation(result.object_pose, i0)
    shift = (result.object_pose[i0:, :3, 3] - result.object_pose[i0, :3, 3]).norm(dim=-1)
    drop = detect_drop(result, i0, distance=_HOLD_DISTANCE)
    criteria = {"peak_tilt": float(tilt.max()), "final_tilt": float(tilt[-1]),
                "held": not drop["dropped"], "max_pivot": float(pivot.max()),
                "final_pivot": float(pivot[-1]), "max_shift": float(shift.max()),
                "commanded_angle": float(angle)}
    thresholds = {"peak_tilt": (">=", float(min_tilt)),
                  "final_tilt": ("<=", float(back_tolerance)), "held": ("==", True)}
    result.info.update({"plan": plan, "trajectory": traj, "base_poses": base_poses,
                        "wrist_rotation": angle * ax, "tilt": tilt, "pivot": pivot})
    return TaskOutcome("pouring", result, criteria, thresholds,
                       judge_criteria(criteria, thresholds))
