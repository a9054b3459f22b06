"""Executable trajectories for scenes and the one-call grasp scene.

Until the kernelized-synergy pipeline feeds the scenes, the joint trajectories are made here
from a kinematic grasp (:func:`hand_models.grasping.precision_grasp`), made executable by
:func:`plan_executable_grasp`: kinematic grasps place fingertip *points* on the surface, but
the links' collision shapes can overlap the object by 5-15 mm (the planner's skeleton has no
thickness), so the planner picks a collision-free pre-shape (:func:`choose_pre_shape`) and
calibrates the squeeze on PyBullet's collision shapes (:func:`calibrate_squeeze`), then
checks the grasp in a short trial hold. The phases:

* **close**: a minimum-jerk profile in actuator space from the pre-shape to the *squeezed*
  grasp, whose fingers reach ``squeeze`` metres into the object, so position control with
  bounded motor forces presses on the object instead of merely touching it;
* **release**: the support that kept the object in place while the fingers closed fades out
  (see :mod:`experiments.scenes.runner`); gravity then acts on a hand-held object;
* **hold**: the command stays;
* **move** (rotation / translation primitives): the squeezed contact targets move rigidly with
  the commanded object motion (a rotation about an axis through the object centre and/or a
  translation, minimum-jerk or there-and-back), solved by fingertip IK per sample (each
  from the previous posture), then a short final hold.

Convention:
    Hand root frame for the grasp, the targets and the commanded motion; times in seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import torch
from torch import Tensor

from hand_models.grasping import GraspResult, precision_grasp
from hand_models.ik import fingertip_ik
from hand_models.objects import Cube, Cylinder, Primitive, Sphere

from ..motion import axis_angle_to_matrix, minimum_jerk, there_and_back
from .runner import Scene, SceneResult

__all__ = ["SceneTrajectory", "grasp_trajectory", "object_motion_trajectory",
           "default_rotation_axis", "pre_shape_candidates", "choose_pre_shape", "calibrate_squeeze", "ExecutableGrasp", "plan_executable_grasp", "TaskOutcome", "judge_criteria",
           "contact_ik", "pouring_task", "make_object", "run_grasp_scene", "TASKS"]

#: Tasks of :func:`run_grasp_scene`.
TASKS = ("hold", "rotate", "translate")


@dataclass
class SceneTrajectory:
    """An actuator trajectory for :meth:`Scene.run` and its timing.

    Attributes:
        t: (T,) time stamps.  a: (T, A) actuator values.
        phases: ``{name: (t_start, t_end)}``.
        release_time, release_duration: the support's fade-out (see the runner).
        commanded_motion: ``{"rotation": (3,), "translation": (3,), "window": (t0, t1)}`` or
            None (hand frame).
        ik_residual: (K,) worst IK residual of each solved sample, m.
    """

    t: Tensor
    a: Tensor
    phases: dict[str, tuple[float, float]]
    release_time: float | None
    release_duration: float
    commanded_motion: dict | None = None
    ik_residual: Tensor = field(default_factory=lambda: torch.zeros(0, dtype=torch.float64))

    @property
    def duration(self) -> float:
        return float(self.t[-1])


def _local_points(hand, grasp: GraspResult) -> Tensor:
    """(C, 3) the grasp's touching points in their link frames."""
    fk = hand.forward_kinematics(grasp.q)
    out = []
    for link, pt in zip(grasp.links, grasp.finger_points):
        T = fk[link]
        out.append(T[:3, :3].mT @ (pt - T[:3, 3]))
    return torch.stack(out)


def contact_ik(hand, grasp: GraspResult, targets: Tensor, q0: Tensor) -> tuple[Tensor, Tensor]:
    """Actuator values that put the grasp's touching points (fixed on their links) on
    ``targets`` (C, 3), hand frame, by :func:`hand_models.ik.fingertip_ik` from ``q0`` (Q,).

    Returns:
        ``(a, residual)``: (A,) actuator values and the largest point residual (m).
    """
    ik = fingertip_ik(hand, targets, links=list(grasp.links),
                      points_local=_local_points(hand, grasp), q0=q0, tol=1e-4, max_iter=200)
    return ik.a, ik.residual.amax(-1)


def grasp_trajectory(hand, grasp: GraspResult, *, squeeze: float = 0.002,
                     pre_shape: float | Tensor = 0.3, t_close: float = 0.8, t_release: float = 0.1,
                     release_duration: float = 0.3, t_settle: float = 0.5, t_hold: float = 2.0,
                     n_close: int = 41, a_grasp: Tensor | None = None) -> SceneTrajectory:
    """Close on the grasp, release the support, hold (module docstring).

    Phases: ``close`` [0, t_close], ``release`` [t_close + t_release, + release_duration],
    ``hold`` [t_close + t_settle, + t_hold] (``t_settle >= t_release + release_duration``).

    Args:
        hand: the hand.  grasp: a kinematic grasp (its object pose is the scene's).
        squeeze: depth of the contact targets inside the object, m (>= 0).
        pre_shape: start posture: a fraction in [0, 1) (0 = open hand, 1 = the grasp
            itself) or actuator values (A,) (e.g. from :func:`choose_pre_shape`).
        n_close: samples of the closing profile.
        a_grasp: the squeezed grasp's actuators (A,), e.g. from :func:`calibrate_squeeze`
            (default: fingertip IK on ``points + squeeze normals``).

    Raises:
        ValueError: bad timing or fractions.
    """
    if not isinstance(pre_shape, Tensor) and not 0.0 <= pre_shape < 1.0:
        raise ValueError(f"`pre_shape` must lie in [0, 1) or be actuator values, got {pre_shape}")
    if squeeze < 0:
        raise ValueError(f"`squeeze` must be >= 0, got {squeeze}")
    if min(t_close, t_hold) <= 0 or t_release < 0 or release_duration < 0:
        raise ValueError("durations must be > 0 (t_close, t_hold) and >= 0 (t_release, "
                         "release_duration)")
    if t_settle < t_release + release_duration:
        raise ValueError(f"`t_settle` ({t_settle}) must be >= t_release + release_duration "
                         f"({t_release + release_duration}): hold starts after the release")
    dt = grasp.q.dtype
    a_open = hand.clamp_actuators(torch.zeros(hand.n_actuators, dtype=dt))
    if isinstance(pre_shape, Tensor):
        if pre_shape.shape != (hand.n_actuators,):
            raise ValueError(f"`pre_shape` expected shape ({hand.n_actuators},), got "
                             f"{tuple(pre_shape.shape)}")
        a_pre = pre_shape.to(dt)
    else:
        a_pre = a_open + pre_shape * (grasp.a - a_open)
    if a_grasp is None:
        a_sq, res = contact_ik(hand, grasp, grasp.points + squeeze * grasp.normals, grasp.q)
    else:
        a_sq, res = a_grasp.to(dt), torch.zeros((), dtype=dt)
    t = torch.linspace(0.0, t_close, n_close, dtype=dt)
    s = minimum_jerk(t / t_close)[:, None]
    a = a_pre + s * (a_sq - a_pre)
    end = t_close + t_settle + t_hold
    t = torch.cat([t, torch.tensor([end], dtype=dt)])
    a = torch.cat([a, a[-1:]])
    rel = t_close + t_release
    return SceneTrajectory(
        t=t, a=a, phases={"close": (0.0, t_close), "release": (rel, rel + release_duration),
                          "hold": (t_close + t_settle, end)},
        release_time=rel, release_duration=release_duration, ik_residual=res.reshape(1))


def default_rotation_axis(grasp: GraspResult, palm_normal: Sequence[float] = (0.0, 0.0, 1.0)
                          ) -> Tensor:
    """The rolling axis of a precision grasp: perpendicular to the opposition direction
    (first contact, the thumb, to the mean of the others) and to the palm normal, so the
    commanded rotation moves the thumb and the opposing fingers along the palm normal in
    opposite senses (flexion of one, extension of the other). Unit (3,), hand frame."""
    pts = grasp.points
    opp = pts[1:].mean(0) - pts[0]
    n = torch.as_tensor(palm_normal, dtype=pts.dtype)
    ax = torch.linalg.cross(opp, n)
    if float(ax.norm()) < 1e-9:
        raise ValueError("the opposition direction is parallel to the palm normal: pass `axis`")
    return ax / ax.norm()


def object_motion_trajectory(hand, grasp: GraspResult, *, rotation: Sequence[float] | Tensor
                             | None = None, translation: Sequence[float] | Tensor | None = None,
                             t_move: float = 1.5, t_final: float = 0.5, n_move: int = 31,
                             squeeze: float = 0.002, t_hold: float = 0.5,
                             targets: Tensor | None = None, profile: str = "minimum_jerk",
                             **grasp_kw) -> SceneTrajectory:
    """Grasp (as :func:`grasp_trajectory`, with a shorter hold), then move the object.

    The squeezed contact targets follow ``x(s) = c + d s + R(theta s) (x0 - c)`` with ``s``
    the minimum-jerk profile over ``t_move``, ``R`` the rotation by the axis-angle vector
    ``rotation`` about the object centre ``c`` and ``d`` the ``translation`` (hand frame);
    then the last command is held for ``t_final``. The commanded motion's window spans the
    move and the final hold. ``targets`` (C, 3) replaces the squeezed contact targets ``x0``
    (e.g. :func:`calibrate_squeeze`'s), and ``a_grasp`` (in ``grasp_kw``) their posture.
    ``profile="there_and_back"`` moves to the commanded motion and back within ``t_move``
    (:func:`experiments.motion.there_and_back`; pouring), the window then spans the move.

    Raises:
        ValueError: neither rotation nor translation given, bad shapes.
    """
    if rotation is None and translation is None:
        raise ValueError("give `rotation` and/or `translation` (hand frame)")
    base = grasp_trajectory(hand, grasp, squeeze=squeeze, t_hold=t_hold, **grasp_kw)
    dt = grasp.q.dtype
    rv = torch.zeros(3, dtype=dt) if rotation is None else torch.as_tensor(rotation, dtype=dt)
    tv = torch.zeros(3, dtype=dt) if translation is None else torch.as_tensor(translation, dtype=dt)
    if rv.shape != (3,) or tv.shape != (3,):
        raise ValueError(f"`rotation` and `translation` expected shape (3,), got "
                         f"{tuple(rv.shape)} and {tuple(tv.shape)}")
    t0 = base.duration
    if profile not in ("minimum_jerk", "there_and_back"):
        raise ValueError(f"`profile` must be 'minimum_jerk' or 'there_and_back', got {profile!r}")
    shape = minimum_jerk if profile == "minimum_jerk" else there_and_back
    s = shape(torch.linspace(0.0, 1.0, n_move, dtype=dt)[1:])
    c = grasp.object.position
    x0 = grasp.points + squeeze * grasp.normals if targets is None else targets
    R = axis_angle_to_matrix(s[:, None] * rv)  # (K, 3, 3)
    targets = c + s[:, None, None] * tv + (x0 - c) @ R.mT
    # warm-started chain of IK solves (each sample from the previous posture)
    a_list, res_list = [], []
    q_prev = hand.joints_from_actuators(base.a[-1])
    for k in range(targets.shape[0]):
        a_k, r_k = contact_ik(hand, grasp, targets[k], q_prev)
        a_list.append(a_k)
        res_list.append(r_k.reshape(()))
        q_prev = hand.joints_from_actuators(a_k)
    a_move = torch.stack(a_list)
    t_m = t0 + torch.linspace(0.0, t_move, n_move, dtype=dt)[1:]
    end = t0 + t_move + t_final
    t = torch.cat([base.t, t_m, torch.tensor([end], dtype=dt)])
    a = torch.cat([base.a, a_move, a_move[-1:]])
    phases = dict(base.phases)
    phases["move"] = (t0, t0 + t_move)
    phases["final"] = (t0 + t_move, end)
    return SceneTrajectory(
        t=t, a=a, phases=phases, release_time=base.release_time,
        release_duration=base.release_duration,
        commanded_motion={"rotation": rv, "translation": tv, "profile": profile,
                          "window": (t0, end) if profile == "minimum_jerk" else
                          (t0, t0 + t_move)},
        ik_residual=torch.cat([base.ik_residual, torch.stack(res_list)]))


def pre_shape_candidates(hand, grasp: GraspResult,
                         retreats: Sequence[float] = (0.02, 0.03, 0.045),
                         fractions: Sequence[float] = (0.3, 0.0)) -> list[Tensor]:
    """Candidate pre-shapes (A,) for a grasp, most closed first: the contacts pulled back
    ``retreats`` metres out of the object along the normals (fingertip IK), then blends
    ``a_open + f (a_grasp - a_open)`` with the open hand."""
    out = []
    for d in retreats:
        a, _ = contact_ik(hand, grasp, grasp.points - float(d) * grasp.normals, grasp.q)
        out.append(a)
    a_open = hand.clamp_actuators(torch.zeros(hand.n_actuators, dtype=grasp.a.dtype))
    out.extend(a_open + float(f) * (grasp.a - a_open) for f in fractions)
    return out


def choose_pre_shape(scene: Scene, grasp: GraspResult, candidates: Sequence[Tensor] | None = None
                     ) -> Tensor:
    """The first candidate pre-shape (default :func:`pre_shape_candidates`) that leaves the
    object clear of the hand in ``scene`` (PyBullet's collision shapes, within the scene's
    ``spawn_tolerance``), as actuator values (A,).

    Raises:
        ValueError: every candidate collides with the object.
    """
    hand = scene.hand
    cands = pre_shape_candidates(hand, grasp) if candidates is None else list(candidates)
    worst = None
    for a in cands:
        depth, link, _ = scene.penetration(hand.joints_from_actuators(a))
        if depth <= scene.spawn_tolerance:
            return a
        if worst is None or depth < worst[0]:
            worst = (depth, link)
    raise ValueError(f"every pre-shape collides with the object (least: {worst[0] * 1e3:.1f} mm "
                     f"into {worst[1]!r}); move the object or pass a pre-shape")


def calibrate_squeeze(scene: Scene, grasp: GraspResult, squeeze: float = 0.002, *,
                      iters: int = 4, targets: Tensor | None = None
                      ) -> tuple[Tensor, Tensor]:
    """Contact targets whose posture makes each finger's *collision shape* reach ``squeeze``
    metres into the object.

    A kinematic grasp puts fingertip points on the surface, but the links' thickness can
    still overlap the object (or leave a gap). Starting from ``points + squeeze normals``
    (or ``targets``), each iteration solves the fingertip IK, asks PyBullet how deep every
    grasping finger reaches into the object (:meth:`Scene.finger_depths`) and moves that
    finger's target back (or on) along the separating normal by the error.

    Returns:
        ``(a, targets)``: the actuator values (A,) of the squeezed grasp and the (C, 3)
        calibrated targets (hand frame).
    """
    hand = scene.hand
    tg = (grasp.points + squeeze * grasp.normals) if targets is None else targets.clone()
    a, _ = contact_ik(hand, grasp, tg, grasp.q)
    for _ in range(int(iters)):
        depths = scene.finger_depths(hand.joints_from_actuators(a), grasp.fingers)
        moved = False
        for i, f in enumerate(grasp.fingers):
            depth, normal = depths[f]
            n = grasp.normals[i] if normal is None else normal
            err = depth - squeeze
            if abs(err) > 2e-4:
                tg[i] = tg[i] - err * n
                moved = True
        if not moved:
            break
        a, _ = contact_ik(hand, grasp, tg, hand.joints_from_actuators(a))
    return a, tg


@dataclass
class ExecutableGrasp:
    """A kinematic grasp made executable in a scene.

    Attributes:
        grasp: the kinematic grasp (:func:`hand_models.grasping.precision_grasp`).
        pre_shape: (A,) collision-free start posture.  a_grasp: (A,) calibrated squeezed
            grasp (:func:`calibrate_squeeze`).  targets: (C, 3) its contact targets.
        seed: the planning seed that produced it.  attempts: seeds tried, with why the
            rejected ones failed.
    """

    grasp: GraspResult
    pre_shape: Tensor
    a_grasp: Tensor
    targets: Tensor
    seed: int
    attempts: list = field(default_factory=list)


def plan_executable_grasp(hand, obj: Primitive, grasp_type: str | int, make_scene, *,
                          seeds: Sequence[int] = range(8), squeeze: float = 0.002,
                          verify: bool = True, verify_hold: float = 1.0,
                          n_samples: int = 256) -> ExecutableGrasp:
    """Plan a precision grasp that a scene can execute.

    For each seed: :func:`hand_models.grasping.precision_grasp`, a collision-free pre-shape
    (:func:`choose_pre_shape`), the squeeze calibrated on PyBullet's collision shapes
    (:func:`calibrate_squeeze`, every finger within 1 mm of ``squeeze``), and with
    ``verify`` a trial (close, release, ``verify_hold`` s hold) that must keep the object in
    the hand (no drop, under 5 mm of motion). The first seed that passes is returned.

    Args:
        make_scene: ``obj -> Scene`` building the scene for the object at a given pose.

    Raises:
        ValueError: no seed passed (the message lists why each failed).
    """
    from .analysis import detect_drop, object_displacement

    attempts = []
    for seed in seeds:
        try:
            grasp = precision_grasp(hand, obj, grasp_type, n_samples=n_samples, seed=int(seed))
        except ValueError as err:
            attempts.append((int(seed), f"planning: {err}"))
            continue
        with make_scene(grasp.object) as scene:
            try:
                pre = choose_pre_shape(scene, grasp)
            except ValueError as err:
                attempts.append((int(seed), str(err)))
                continue
            a_sq, tg = calibrate_squeeze(scene, grasp, squeeze)
            depth = scene.finger_depths(hand.joints_from_actuators(a_sq), grasp.fingers)
            bad = {f: d for f, (d, _) in depth.items() if abs(d - squeeze) > 1e-3}
            if bad:
                attempts.append((int(seed), f"squeeze not reached: {bad}"))
                continue
            if verify:
                tr = grasp_trajectory(hand, grasp, a_grasp=a_sq, pre_shape=pre,
                                      t_hold=verify_hold)
                r = scene.run(tr.t, a=tr.a, phases=tr.phases, release_time=tr.release_time,
                              release_duration=tr.release_duration)
                start = r.step_at(tr.phases["hold"][0])
                moved = object_displacement(r, start)["max_translation"]
                if detect_drop(r, start)["dropped"] or moved > 5e-3:
                    attempts.append((int(seed), f"trial hold failed (moved {moved * 1e3:.1f} mm)"))
                    continue
        return ExecutableGrasp(grasp, pre, a_sq, tg, int(seed), attempts)
    raise ValueError(f"no executable {grasp_type} grasp found; attempts: {attempts}")


def make_object(name: str, size: float | None = None) -> Primitive:
    """A named primitive at the origin: ``"sphere"`` (radius, default 25 mm), ``"cube"`` (edge,
    default 40 mm), ``"cylinder"`` (radius, default 20 mm; height 3 radii)."""
    if name == "sphere":
        return Sphere(0.025 if size is None else size)
    if name == "cube":
        return Cube(0.04 if size is None else size)
    if name == "cylinder":
        r = 0.02 if size is None else size
        return Cylinder(r, 3 * r)
    raise ValueError(f"unknown object {name!r}; choose 'sphere', 'cube' or 'cylinder'")


def run_grasp_scene(hand, obj: str | Primitive = "sphere", task: str = "hold", *,
                    grasp_type: str | int = "tripodal", plan: ExecutableGrasp | None = None,
                    angle: float = 0.4, axis: Sequence[float] | None = None,
                    translation: Sequence[float] = (0.0, 0.0, -0.01),
                    base_orientation: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
                    object_mass: float = 0.05, friction: float = 1.0, max_force: float = 0.3,
                    squeeze: float = 0.002, seed: int = 0, seeds: Sequence[int] | None = None,
                    n_samples: int = 256, snapshots: str | Path | None = None,
                    gif: str | Path | None = None, camera: dict | None = None,
                    scene_kw: dict | None = None, trajectory_kw: dict | None = None
                    ) -> SceneResult:
    """Plan an executable precision grasp, run a task on it in a scene and analyse it.

    Args:
        hand: a hand name (:func:`hand_models.hand.load_hand`) or a ``Hand``.
        obj: an object name (:func:`make_object`) or a primitive (its pose is replaced by the
            grasp's placement).
        task: ``"hold"``, ``"rotate"`` (by ``angle`` rad about ``axis``, default
            :func:`default_rotation_axis`) or ``"translate"`` (by ``translation``, m).
        grasp_type: fingers of the precision grasp.
        plan: a ready :class:`ExecutableGrasp` (skips planning).
        base_orientation: world orientation (x, y, z, w) of the hand.
        object_mass, friction, max_force, seed: scene parameters (see :class:`Scene`).
        squeeze: how far the fingers' collision shapes are commanded into the object, m.
        seeds: planning seeds (default ``seed, seed + 1, ..., seed + 7``).
        n_samples: grasp-planning samples.
        snapshots, gif, camera: images (see :meth:`Scene.run`).
        scene_kw, trajectory_kw: extra keyword arguments for :class:`Scene` and the trajectory
            builder.

    Returns:
        The :class:`SceneResult`; ``info`` holds ``"plan"`` (the :class:`ExecutableGrasp`),
        ``"trajectory"``, the ``"kinematic"`` and ``"simulated"`` grasp evaluations (at the
        planned grasp and at the last step with contacts) and their ``"comparison"``.
    """
    from hand_models.hand import load_hand

    from .analysis import compare_grasps, evaluate_kinematic_grasp, evaluate_step

    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; choose one of {TASKS}")
    if isinstance(hand, (str, Path)):
        hand = load_hand(hand)
    if isinstance(obj, str):
        obj = make_object(obj)

    def make_scene(o):
        return Scene(hand, o, base_orientation=base_orientation, object_mass=object_mass,
                     friction=friction, max_force=max_force, seed=seed, **(scene_kw or {}))

    if plan is None:
        plan = plan_executable_grasp(
            hand, obj, grasp_type, make_scene, squeeze=squeeze, n_samples=n_samples,
            seeds=range(seed, seed + 8) if seeds is None else seeds)
    grasp = plan.grasp
    tkw = {"pre_shape": plan.pre_shape, "a_grasp": plan.a_grasp}
    tkw.update(trajectory_kw or {})
    if task == "hold":
        traj = grasp_trajectory(hand, grasp, squeeze=squeeze, **tkw)
    else:
        if task == "rotate":
            ax = default_rotation_axis(grasp) if axis is None else \
                torch.as_tensor(axis, dtype=torch.float64)
            motion = {"rotation": angle * ax / ax.norm()}
        else:
            motion = {"translation": translation}
        traj = object_motion_trajectory(hand, grasp, squeeze=squeeze, targets=plan.targets,
                                        **motion, **tkw)
    with make_scene(grasp.object) as scene:
        result = scene.run(traj.t, a=traj.a, phases=traj.phases, release_time=traj.release_time,
                           release_duration=traj.release_duration,
                           commanded_motion=traj.commanded_motion, snapshots=snapshots, gif=gif,
                           camera=camera)
    result.info["plan"] = plan
    result.info["trajectory"] = traj
    g_hand = torch.linalg.inv(result.base_pose)[:3, :3] @ result.info["gravity"]
    w = torch.cat([object_mass * g_hand, torch.zeros(3, dtype=torch.float64)])
    kin = evaluate_kinematic_grasp(hand, grasp, w=w, mu=friction)
    result.info["kinematic"] = kin
    with_contacts = torch.nonzero(result.contact_counts() > 0).flatten()
    if with_contacts.numel():
        sim = evaluate_step(result, int(with_contacts[-1]))
        result.info["simulated"] = sim
        result.info["comparison"] = compare_grasps(sim, kin)
    return result


# ----------------------------------------------------------------------------- paper tasks
@dataclass
class TaskOutcome:
    """A task scene's measured success criteria.

    Attributes:
        name: the task.  result: the :class:`SceneResult`.
        criteria: ``{name: measured value}``.  thresholds: ``{name: (op, bound)}`` with
            op ``">="`` or ``"<="`` (booleans must be True).
        success: every criterion met.
    """

    name: str
    result: SceneResult
    criteria: dict
    thresholds: dict
    success: bool


def judge_criteria(criteria: dict, thresholds: dict) -> bool:
    """True when every ``criteria[key]`` meets ``thresholds[key] = (op, bound)`` with op
    ``">="``, ``"<="`` or ``"=="``."""
    ok = True
    for key, (op, bound) in thresholds.items():
        v = criteria[key]
        ok &= (v >= bound) if op == ">=" else (v <= bound) if op == "<=" else (v == bound)
    return bool(ok)


# the pouring task lives in its own module (it imports this one)
from .task_pour import pouring_task  # noqa: E402,F401
