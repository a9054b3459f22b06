"""The priority task: two objects held by two finger groups, the second turned while the
first stays put (the paper's task priorities).

Scene (Dexmart hand, hand frame: fingers along +y, palm normal -z; palm down in the world):

* **object 1**, a small rod (cylinder, axis along the hand's x, across the ring and little
  fingers) under the palm at the fingers' base. The ring and little fingers close on it
  (their flexion actuators are commanded past contact, so the bounded motor forces press the
  rod into the crook of the fingers and against the palm: a two-finger hook grasp);
* **object 2**, a sphere, taken in a tripod precision grasp by thumb, index and middle,
  planned and calibrated by :func:`experiments.scenes.tasks.plan_executable_grasp` (with the
  rod absent, then checked clear of it);
* the sequence: close ring + little, release the rod's support, close the tripod, release
  the sphere's support, hold, then **rotate** the sphere about the tripod's rolling axis
  (:func:`experiments.scenes.tasks.default_rotation_axis`) by fingertip IK of the thumb,
  index and middle (:func:`experiments.scenes.tasks.object_motion_trajectory`) while the ring
  and little commands stay where they are, then a final hold.

The scene is the runner's :class:`~experiments.scenes.runner.Scene` with the sphere as its
object and the rod as an extra body (:meth:`~experiments.scenes.runner.Scene.add_body`),
each with its own fading support (``body_releases``); the rod's record is
``result.as_seen_from("rod")``.

Criteria (hand frame, over the rotation and final hold, relative to the start of the
rotation): ``first_translation`` (largest displacement of the rod's centre) ``<=
tolerance_translation`` (5 mm), ``first_rotation`` (largest rotation angle of the rod)
``<= tolerance_rotation`` (5 deg), ``second_rotation`` (the sphere's achieved rotation
projected on the commanded axis, at the end) ``>= 0.5`` commanded angle, ``held``
(neither object dropped from the start of the hold: each within 3 cm of its place) and
``groups_separate`` (from the rotation on, the sphere touches only thumb, index and middle,
the rod only ring, little and the palm, and the two objects do not touch).
Reported besides: the sphere's rotation direction error (angle between the achieved and the
commanded rotation vectors), its translation, the rod's contact links, the IK residual.

Planning: the first executable tripod (seeds ``seed .. seed + 15``) whose commanded
rotation the fingertip IK can follow within ``max_ik_residual`` (2 mm): about the default
rolling axis some tripods leave 12-18 mm of residual, and their sphere then turned the wrong
way in every variant tried.

Measured (Dexmart, defaults: 25 mm sphere 50 g, rod 10 mm x 36 mm 10 g, friction 1, 0.3 N m,
split hand, friction anchors, 50 solver iterations; planning seed 5): commanded 0.2 / 0.4 /
0.6 rad, the rod moves 0.0 mm and turns 0.0 deg, the sphere is held and turns 0.62 / 0.69 /
0.56 of the commanded angle about the commanded axis (direction errors 0.9-1.0 rad), but it
rolls from the index and middle fingertips onto the ring finger, so ``groups_separate`` and
the task **fail**.

The first group's part is robust: over every variant below the rod stays within 0.0-1.1 mm
and 0.0-4.2 deg (the friction anchors matter: without them the rod creeps 0.6-1.1 mm and
3-4 deg, and a tripod can let the sphere slide out about 1 s after its support faded). The
second group's rotation is not: a position-controlled tripod squeezes with saturated
motors, so the tangential motion commanded to the fingertips competes with the squeeze,
and what the sphere does depends on the grasp and the parameters (sphere's rotation ratio /
touching fingers during the rotation, at 0.4 rad commanded unless stated):

    ====================================  =========================  =====================
    variant                               split hand, anchors        whole hand, no anchors
    ====================================  =========================  =====================
    defaults (plan seed 5 / 11)           0.69, thumb + ring         -2.61, tripod
    0.2 rad (plan seed 5 / 9)             0.62, thumb + ring         -0.27, tripod
    0.6 rad (plan seed 5 / 11)            0.56, thumb + ring         1.57, tripod: success
    seed 6 (plan seed 11)                 -2.44, thumb + mid + ring  -2.61, tripod
    friction 1.2 (plan seed 5 / 11)       0.91, thumb + ring         3.86, tripod: success
    ====================================  =========================  =====================

(the whole hand with anchors behaves as the split hand: 0.17-0.78, thumb + ring). A rotation
that follows its command and keeps the tripod needs a grip-force or closed-loop controller,
which this module does not have.

Convention:
    Hand root frame for the objects, targets, axes and criteria; world frame z up for the
    simulation; angles in radians, lengths in metres, times in seconds.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import pybullet as p
import torch
from torch import Tensor

from hand_models.objects import Cylinder, Primitive, Sphere

from ..motion import minimum_jerk
from .analysis import detect_drop, object_displacement, rotation_vector
from .runner import Scene
from .tasks import (ExecutableGrasp, TaskOutcome, judge_criteria, default_rotation_axis,
                    object_motion_trajectory, plan_executable_grasp)

__all__ = ["priority_task", "priority_trajectory", "default_rod", "FIRST_GROUP", "SECOND_GROUP"]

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
        0.0, 1.5, 1.6), angle: float = 0.4, axis: Tensor | None = None, t_close: float = 0.8,
        release_duration: float = 0.3, t_hold: float = 0.5, t_move: float = 1.5,
        t_final: float = 0.5, n_move: int = 31, n_close: int = 21) -> dict:
    """The actuator trajectory of the task (module docstring).

    Phases: ``close_first`` [0, t_close], ``release_first`` (+0.1, + release_duration),
    ``close_second`` (after it, + t_close), ``release_second``, ``hold`` (t_hold),
    ``rotate`` (t_move) and ``final`` (t_final).

    Args:
        hand: the hand.  plan: the tripod's :class:`ExecutableGrasp` (object 2).
        first_close: (abd, mcp, pip) commands of the ring and little fingers when closed (rad;
            past contact, so the motor force bound sets the squeeze).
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
    if fc.shape != (3,):
        raise ValueError(f"`first_close` expected shape (3,), got {tuple(fc.shape)}")
    grasp = plan.grasp
    dt = torch.float64
    first = _actuator_index(hand, FIRST_GROUP)
    second = _actuator_index(hand, SECOND_GROUP)
    a_open = hand.clamp_actuators(torch.zeros(hand.n_actuators, dtype=dt))
    a_start = plan.pre_shape.to(dt).clone()
    a_start[first] = a_open[first]
    a_first = a_start.clone()
    a_first[first] = fc.repeat(len(FIRST_GROUP))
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


def _fingers(hand, result, start: int) -> list[str]:
    """The fingers (or "palm") touching a run's object from step ``start`` on."""
    links = {result.link_names[int(k)] for k in result.contact_link[result.contact_step >= start]}
    return sorted({hand.finger_of_link(n) or n for n in links})


def priority_task(hand="dexmart", *, seed: int = 0, snapshots: str | Path | None = None,
                  gif: str | Path | None = None, sphere: Primitive | None = None,
                  rod: Primitive | None = None, plan: ExecutableGrasp | None = None,
                  angle: float = 0.4, axis: Sequence[float] | None = None,
                  first_close: Sequence[float] = (0.0, 1.5, 1.6),
                  object_mass: float = 0.05, rod_mass: float = 0.01, friction: float = 1.0,
                  max_force: float = 0.3, t_move: float = 1.5, t_hold: float = 0.5,
                  tolerance_translation: float = 0.005,
                  tolerance_rotation: float = math.radians(5.0), min_rotation_ratio: float = 0.5,
                  seeds: Sequence[int] | None = None, n_samples: int = 256,
                  camera: dict | None = None, split_fingers: bool = True,
                  friction_anchor: bool = True, max_ik_residual: float = 0.002
                  ) -> TaskOutcome:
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
        first_close: ring / little (abd, mcp, pip) closed commands, rad.
        object_mass, rod_mass: kg.  friction: lateral friction of objects and links.
        max_force: motor force bound of every joint, N m.
        tolerance_translation, tolerance_rotation: object 1's allowed pose change (m, rad).
        min_rotation_ratio: object 2's least achieved fraction of ``angle``.
        split_fingers: the hand as one multibody per finger (the runner's default).
        friction_anchor: the scene's friction anchors (see :class:`Scene`).
        max_ik_residual: the planner skips tripods whose commanded rotation the fingertip IK
            cannot follow within this distance (m; a ready ``plan`` is used as it is).

    Returns:
        :class:`TaskOutcome` (``result``: the run seen from object 2; ``result.info["first"]``
        the run seen from object 1, ``"plan"``, ``"trajectory"``, ``"steps_objects_touching"``).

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
                    ("t_hold", t_hold)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"`{name}` must be a finite number > 0, got {v!r}")
    if not (isinstance(friction, (int, float)) and friction >= 0):
        raise ValueError(f"`friction` must be >= 0, got {friction!r}")
    if not 0.0 < min_rotation_ratio <= 1.0:
        raise ValueError(f"`min_rotation_ratio` must lie in (0, 1], got {min_rotation_ratio}")
    if not (math.isfinite(angle) and angle != 0.0):
        raise ValueError(f"`angle` must be finite and nonzero, got {angle}")
    sphere = Sphere(0.025) if sphere is None else sphere
    rod = default_rod() if rod is None else rod
    if not isinstance(rod, Primitive) or not isinstance(sphere, Primitive):
        raise ValueError("`rod` and `sphere` must be hand_models.objects primitives")

    def make_scene(o):
        return Scene(hand, o, object_mass=object_mass, friction=friction, max_force=max_force,
                     seed=seed, split_fingers=split_fingers, friction_anchor=friction_anchor)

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
    with make_scene(plan.grasp.object) as scene:
        rod_id = scene.add_body(rod, name="rod", mass=rod_mass, friction=friction)
        p.performCollisionDetection(physicsClientId=scene.client)
        if p.getClosestPoints(rod_id, scene.object_id, 0.002, physicsClientId=scene.client):
            raise ValueError("objects overlap at the start (the rod and the sphere are within "
                             "2 mm of each other); move the rod")
        mid = 0.5 * (scene.object_world.position + (scene.base_pose @ rod.pose)[:3, 3])
        cam = {"target": mid.tolist(), "distance": 0.22, "yaw": 60.0, "pitch": 25.0}
        cam.update(camera or {})
        cm = {"rotation": traj["rotation"], "translation": torch.zeros(3, dtype=torch.float64),
              "window": traj["phases"]["rotate"][0:1] + traj["phases"]["final"][1:]}
        (rel1, dur1), (rel2, dur2) = traj["releases"]
        result = scene.run(traj["t"], a=traj["a"], phases=traj["phases"], release_time=rel2,
                           release_duration=dur2, body_releases={"rod": (rel1, dur1)},
                           commanded_motion=cm, snapshots=snapshots, gif=gif, camera=cam)
    first = result.as_seen_from("rod")
    r0 = traj["phases"]["rotate"][0]
    i0, i1 = result.step_at(r0), result.n_steps - 1
    disp1 = object_displacement(first, i0, i1)
    P0, P1 = result.object_pose[i0], result.object_pose[i1]
    rot2 = rotation_vector(P1[:3, :3] @ P0[:3, :3].mT)
    ax = traj["rotation"] / traj["rotation"].norm()
    h0 = result.step_at(traj["phases"]["hold"][0])
    held = not detect_drop(result, h0)["dropped"] and not detect_drop(first, h0)["dropped"]
    criteria = {
        "first_translation": disp1["max_translation"], "first_rotation": disp1["max_rotation"],
        "second_rotation": float(rot2 @ ax), "second_rotation_ratio": float(rot2 @ ax) / angle,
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
                  "held": ("==", True), "groups_separate": ("==", True)}
    result.info.update(first=first, plan=plan, trajectory=traj, rejected_plans=rejected,
                       steps_objects_touching=int(result.bodies["rod"].touching_object.sum()))
    return TaskOutcome("priority", result, criteria, thresholds, judge_criteria(criteria, thresholds))
