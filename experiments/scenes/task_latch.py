"""Opening a toolbox latch (the paper's translation primitive) as a PyBullet scene.

The latch is a slider (a box, the scene's dynamic object) riding on a **prismatic joint** of
a fixed housing: the housing is a static PyBullet multibody whose one link, the *carriage*
(no collision shape, 0.1 kg), slides along ``axis`` between the joint limits
``[0, travel]``; the slider is welded to the carriage by a fixed constraint, so the slider's
motion is the joint's. The joint resists opening with a Coulomb-like friction force
(a zero-velocity motor bounded by ``resistance`` newtons), the latch's detent.

The hand grasps the slider with an executable tripod
(:func:`experiments.scenes.tasks.plan_executable_grasp`, planned in this very scene), then the
squeezed contact targets are translated along the joint axis by ``overshoot`` times the full
travel (:func:`experiments.scenes.tasks.object_motion_trajectory`): the end stop, not the
command, ends the stroke, as when a latch is pushed open against its stop.

Criteria (:class:`experiments.scenes.tasks.TaskOutcome`):

* ``joint_travel``: the joint's position at the end of the run (PyBullet's
  ``getJointState``), m; ``travel_fraction`` = joint_travel / full travel, ``>= min_fraction``.
  Also reported: ``final_travel`` and ``peak_travel``, the slider's recorded position
  projected on the axis at the last step and at its largest (the joint's position up to the
  weld's compliance, see :func:`add_latch`) and ``stroke_start``, its position when the
  stroke begins (the grasp's squeeze alone creeps it open by about a millimetre);
* ``held``: the grasping fingers touch the slider at ``>= min_contact`` of the move steps;
* ``force_rate``: the fingertip interaction force rate, N/s: the least-squares slope over
  the move phase of ``F(t)``, the summed magnitude of the hand's contact forces on the slider
  (smoothed by a ``smooth`` s moving average, contact forces jump from step to step); and
  ``force_rate_abs``, the mean ``|dF/dt|`` of the smoothed force over the move. Reported
  against the paper's 0.85 to 1.23 N/s, not judged (a rate depends on the latch's stiffness
  and the stroke's speed, which the paper does not state).

Convention:
    ``axis`` in the hand root frame; forces in N, times in s, lengths in m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import pybullet as p
import torch
from torch import Tensor

from hand_models.objects import Cube, Primitive

from .runner import Scene, SceneResult
from .tasks import (ExecutableGrasp, TaskOutcome, judge_criteria, object_motion_trajectory,
                    plan_executable_grasp)

__all__ = ["Latch", "add_latch", "latch_travel", "fingertip_force", "force_rate", "latch_task",
           "PAPER_FORCE_RATE"]

#: The paper's fingertip interaction force rate while opening the latch, N/s.
PAPER_FORCE_RATE = (0.85, 1.23)


@dataclass
class Latch:
    """Handles of a latch built in a scene's PyBullet client.

    Attributes:
        body: the housing multibody (fixed base, one prismatic link).  joint: the joint index.
        constraint: the fixed constraint welding the slider to the carriage.
        axis_world: (3,) unit joint axis, world frame.  origin_world: (3,) the slider's
            closed position, world frame.  travel: full travel, m.  resistance: N.
        client: the physics client id.
    """

    body: int
    joint: int
    constraint: int
    axis_world: Tensor
    origin_world: Tensor
    travel: float
    resistance: float
    client: int

    def position(self) -> float:
        """The joint position now (PyBullet's ``getJointState``), m."""
        return float(p.getJointState(self.body, self.joint, physicsClientId=self.client)[0])

    def reset(self) -> None:
        """Back to closed (position 0, at rest)."""
        p.resetJointState(self.body, self.joint, 0.0, 0.0, physicsClientId=self.client)


def _unit(v, name: str) -> Tensor:
    x = torch.as_tensor(v, dtype=torch.float64)
    if x.shape != (3,) or not bool(torch.isfinite(x).all()) or float(x.norm()) < 1e-12:
        raise ValueError(f"`{name}` must be a finite nonzero vector of shape (3,), got {v!r}")
    return x / x.norm()


def add_latch(scene: Scene, axis: Sequence[float] | Tensor, travel: float, *,
              resistance: float = 0.3, carriage_mass: float = 0.1) -> Latch:
    """Mount the scene's object on a prismatic joint (module docstring).

    Args:
        scene: the scene; its object (at its spawn pose) becomes the slider.
        axis: (3,) opening direction, hand root frame.
        travel: full travel, m (> 0): the joint's upper limit (lower limit 0).
        resistance: friction force of the joint, N (>= 0).
        carriage_mass: kg (> 0). The weld is a constraint solved with the contacts: with a
            0.01 kg carriage the fingers' push stretched it by up to 1.8 mm (slider ahead of
            the joint), with 0.1 kg by under 0.5 mm; 0.3 kg made it rigid but slowed the
            stroke short of the stop (measured on the Dexmart tripod).

    Returns:
        :class:`Latch`.

    Raises:
        ValueError: bad axis, travel, resistance or mass.
    """
    if not travel > 0 or not math.isfinite(travel):
        raise ValueError(f"`travel` must be > 0, got {travel}")
    if not resistance >= 0 or not math.isfinite(resistance):
        raise ValueError(f"`resistance` must be >= 0, got {resistance}")
    if not carriage_mass > 0:
        raise ValueError(f"`carriage_mass` must be > 0, got {carriage_mass}")
    ax_w = scene.base_pose[:3, :3] @ _unit(axis, "axis")
    cid = scene.client
    pos, orn = p.getBasePositionAndOrientation(scene.object_id, physicsClientId=cid)
    # the housing: a static, shapeless base at the slider's closed position
    body = p.createMultiBody(
        baseMass=0.0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=-1,
        basePosition=list(pos),
        linkMasses=[float(carriage_mass)], linkCollisionShapeIndices=[-1],
        linkVisualShapeIndices=[-1], linkPositions=[[0.0, 0.0, 0.0]],
        linkOrientations=[[0.0, 0.0, 0.0, 1.0]], linkInertialFramePositions=[[0.0, 0.0, 0.0]],
        linkInertialFrameOrientations=[[0.0, 0.0, 0.0, 1.0]], linkParentIndices=[0],
        linkJointTypes=[p.JOINT_PRISMATIC], linkJointAxis=[ax_w.tolist()],
        physicsClientId=cid)
    p.changeDynamics(body, 0, jointLowerLimit=0.0, jointUpperLimit=float(travel),
                     physicsClientId=cid)
    p.setJointMotorControl2(body, 0, p.VELOCITY_CONTROL, targetVelocity=0.0,
                            force=float(resistance), physicsClientId=cid)
    con = p.createConstraint(body, 0, scene.object_id, -1, p.JOINT_FIXED, [0, 0, 0],
                             [0, 0, 0], [0, 0, 0], parentFrameOrientation=list(orn),
                             childFrameOrientation=[0, 0, 0, 1], physicsClientId=cid)
    p.changeConstraint(con, maxForce=1e3, physicsClientId=cid)
    # the slider never collides with its own housing
    p.setCollisionFilterPair(body, scene.object_id, -1, -1, 0, physicsClientId=cid)
    p.setCollisionFilterPair(body, scene.object_id, 0, -1, 0, physicsClientId=cid)
    return Latch(body, 0, con, ax_w, torch.tensor(pos, dtype=torch.float64), float(travel),
                 float(resistance), cid)


def latch_travel(result: SceneResult, latch: Latch) -> Tensor:
    """(T,) the latch position at each recorded step: the slider's recorded world position
    minus its closed position, along the joint axis, m."""
    return (result.object_pose_world[:, :3, 3] - latch.origin_world) @ latch.axis_world


def fingertip_force(result: SceneResult, smooth: float = 0.05) -> Tensor:
    """(T,) the fingertip interaction force: at each step the summed magnitude of the hand's
    contact forces on the object (normal plus friction), smoothed by a centred moving average
    over ``smooth`` s (0: raw), N."""
    if not smooth >= 0:
        raise ValueError(f"`smooth` must be >= 0, got {smooth}")
    t = result.contact_table
    f = t[:, 7:8] * t[:, 3:6] + t[:, 8:9] * t[:, 9:12] + t[:, 12:13] * t[:, 13:16]
    F = torch.zeros(result.n_steps, dtype=torch.float64).index_add_(
        0, result.contact_step, f.norm(dim=-1))
    k = int(round(smooth / result.time_step)) // 2
    if k == 0:
        return F
    pad = torch.nn.functional.pad(F[None, None], (k, k), mode="replicate")[0, 0]
    return pad.unfold(0, 2 * k + 1, 1).mean(-1)


def force_rate(times: Tensor, force: Tensor, window: tuple[float, float]) -> tuple[float, float]:
    """The force rate over ``window``: (least-squares slope of ``force`` against ``times``,
    mean ``|dF/dt|`` by finite differences), N/s.

    Raises:
        ValueError: fewer than two samples in the window, mismatched shapes.
    """
    if times.shape != force.shape or times.dim() != 1:
        raise ValueError(f"`times` and `force` must be matching (T,) tensors, got "
                         f"{tuple(times.shape)} and {tuple(force.shape)}")
    sel = (times >= window[0]) & (times <= window[1])
    tt, ff = times[sel], force[sel]
    if tt.shape[0] < 2:
        raise ValueError(f"`window` {window} holds fewer than two samples")
    tc = tt - tt.mean()
    slope = float((tc * (ff - ff.mean())).sum() / (tc * tc).sum())
    mean_abs = float((ff.diff() / tt.diff()).abs().mean())
    return slope, mean_abs


def latch_task(hand="dexmart", *, seed: int = 0, snapshots: str | Path | None = None,
               gif: str | Path | None = None, slider: Primitive | None = None,
               axis: Sequence[float] = (0.0, 0.0, -1.0), travel: float = 0.012,
               overshoot: float = 1.4, resistance: float = 1.0, t_move: float = 2.0,
               n_move: int = 41, plan: ExecutableGrasp | None = None,
               object_mass: float = 0.03, friction: float = 1.0, max_force: float = 0.3,
               seeds: Sequence[int] | None = None, min_fraction: float = 0.95,
               min_contact: float = 0.9, smooth: float = 0.05, squeeze: float = 0.002,
               base_orientation: Sequence[float] = (math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5))
               ) -> TaskOutcome:
    """Open a latch over its full travel (module docstring).

    Args:
        hand: hand name or ``Hand``.  seed: scene seed; planning seeds default to
            ``seed .. seed + 7``.  snapshots, gif: images (see :meth:`Scene.run`).
        slider: the latch body (default a 30 mm cube; its pose is the grasp's placement).
        axis: (3,) opening direction, hand root frame (default: away from the palm).
            travel: full travel, m.
        base_orientation: world orientation (x, y, z, w) of the hand; the default turns it
            by 90 deg about x so the stroke is horizontal (gravity neither helps nor
            resists the opening).
        overshoot: the commanded stroke in units of ``travel`` (>= 1).
        resistance: joint friction, N. The squeeze's imbalance creeps the latch open while
            the hand holds it before the stroke: 2.6 mm with 0.3 N, 1.2 mm with 1 N
            (measured), hence the 1 N default.
        t_move, n_move: stroke duration and IK samples.
        plan: a ready :class:`ExecutableGrasp` for the slider (in a latch scene).
        object_mass, friction, max_force: scene parameters (:class:`Scene`).
        min_fraction, min_contact: thresholds of ``travel_fraction`` and ``held``.
        smooth: moving-average window of the fingertip force, s.

    Returns:
        :class:`TaskOutcome` named ``"latch"``; ``result.info`` holds ``"plan"``,
        ``"trajectory"``, ``"latch_position"`` (T,) and ``"fingertip_force"`` (T,),
        and ``"joint_position_end"`` (PyBullet's joint state after the run).

    Raises:
        ValueError: bad travel, overshoot, resistance, axis or thresholds.
    """
    from hand_models.hand import load_hand

    if not travel > 0:
        raise ValueError(f"`travel` must be > 0, got {travel}")
    if not overshoot >= 1.0:
        raise ValueError(f"`overshoot` must be >= 1 (the stop ends the stroke), got {overshoot}")
    if not 0.0 < min_fraction <= 1.0 or not 0.0 < min_contact <= 1.0:
        raise ValueError(f"`min_fraction` and `min_contact` must lie in (0, 1], got "
                         f"{min_fraction} and {min_contact}")
    ax = _unit(axis, "axis")
    if isinstance(hand, (str, Path)):
        hand = load_hand(hand)
    slider = Cube(0.03) if slider is None else slider

    def make_scene(o, latch_out: list | None = None):
        scene = Scene(hand, o, object_mass=object_mass, friction=friction, max_force=max_force,
                      base_orientation=base_orientation, seed=seed)
        try:
            latch = add_latch(scene, ax, travel, resistance=resistance)
        except Exception:
            scene.close()
            raise
        if latch_out is not None:
            latch_out.append(latch)
        return scene

    if plan is None:
        plan = plan_executable_grasp(hand, slider, "tripodal", make_scene, squeeze=squeeze,
                                     seeds=range(seed, seed + 8) if seeds is None else seeds)
    traj = object_motion_trajectory(hand, plan.grasp, translation=(overshoot * travel) * ax,
                                    t_move=t_move, n_move=n_move, squeeze=squeeze,
                                    targets=plan.targets, pre_shape=plan.pre_shape,
                                    a_grasp=plan.a_grasp)
    holder: list = []
    with make_scene(plan.grasp.object, holder) as scene:
        latch = holder[0]
        latch.reset()
        result = scene.run(traj.t, a=traj.a, phases=traj.phases, release_time=traj.release_time,
                           release_duration=traj.release_duration,
                           commanded_motion=traj.commanded_motion, snapshots=snapshots, gif=gif)
        joint_end = latch.position()
    pos = latch_travel(result, latch)
    force = fingertip_force(result, smooth)
    t0, t1 = traj.phases["move"]
    slope, mean_abs = force_rate(result.times, force, (t0, t1))
    moving = (result.times >= t0) & (result.times <= t1)
    fingers = set(plan.grasp.fingers)
    touching = torch.zeros(result.n_steps, dtype=torch.bool)
    for i in torch.nonzero(moving).flatten().tolist():
        c = result.contacts_at(i)
        got = {hand.finger_of_link(link) for link in c.links}
        touching[i] = fingers <= got
    contact_frac = float(touching[moving].double().mean())
    criteria = {"joint_travel": joint_end, "full_travel": float(travel),
                "travel_fraction": joint_end / float(travel), "final_travel": float(pos[-1]),
                "peak_travel": float(pos.max()), "stroke_start": float(pos[result.step_at(t0)]),
                "contact_fraction": contact_frac, "held": contact_frac >= min_contact,
                "force_rate": slope, "force_rate_abs": mean_abs,
                "force_at_start": float(force[result.step_at(t0)]),
                "force_peak": float(force[moving].max()),
                "paper_force_rate": PAPER_FORCE_RATE}
    thresholds = {"travel_fraction": (">=", float(min_fraction)), "held": ("==", True)}
    result.info.update(plan=plan, trajectory=traj, latch_position=pos, fingertip_force=force,
                       joint_position_end=joint_end, latch=latch)
    return TaskOutcome("latch", result, criteria, thresholds, judge_criteria(criteria, thresholds))
