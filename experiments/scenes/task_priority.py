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

The runner's :class:`~experiments.scenes.runner.Scene` carries one object, so this module
builds the scene with it (hand and sphere), adds the rod to the same PyBullet client and
steps the simulation with its own loop (position control of every joint to
``coupling @ a + offset``, each coupled joint tracking its ratio times the measured angle of
its master, the runner's default ``coupling="follow"``; two supports,
each a fixed constraint whose force bound fades as ``(1 - s)^3``, as in the runner).

Criteria (hand frame, over the rotation and final hold, relative to the start of the
rotation): ``first_translation`` (largest displacement of the rod's centre) ``<=
tolerance_translation`` (5 mm), ``first_rotation`` (largest rotation angle of the rod)
``<= tolerance_rotation`` (5 deg), ``second_rotation`` (the sphere's achieved rotation
projected on the commanded axis, at the end) ``>= 0.5`` commanded angle, and ``held``
(neither object dropped from the start of the hold: each within 3 cm of its place).
Reported besides: the sphere's rotation direction error (angle between the achieved and the
commanded rotation vectors), its translation, the rod's contact links, the IK residual.

Measured (Dexmart, defaults: 25 mm sphere 50 g, rod 10 mm x 36 mm 10 g, friction 1, 0.3 N m,
0.4 rad commanded): the rod moves 0.8 mm and turns 3.7 deg (it settles in the ring / little
hook at the same rate with the sphere's rotation commanded to zero: the drift is the hook
grasp's, not the tripod's), the sphere turns 0.43 rad along the commanded axis with a 0.22
rad spin about the palm normal besides (a three-point grasp leaves the sphere free to spin
about the thumb's contact: with zero commanded rotation it spins by ~2 rad), so the task
succeeds on its thresholds (0.6 rad commanded: 0.45 rad achieved, also a success) but the
sphere's rotation is only loosely controlled: with ``seed=5`` the planner's first passing
tripod (seed 8) turns the sphere by -0.17 rad (the wrong sense) while the rod still stays put
(0.6 mm, 2.3 deg), so that run fails on ``second_rotation_ratio``. The fingertip IK of the
rotation leaves up to 7-11 mm residual on the commanded contact targets (``ik_residual``).

Convention:
    Hand root frame for the objects, targets, axes and criteria; world frame z up for the
    simulation; angles in radians, lengths in metres, times in seconds.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Sequence

import numpy as np
import pybullet as p
import torch
from torch import Tensor

from hand_models.objects import Cylinder, Primitive, Sphere

from ..motion import minimum_jerk
from .analysis import detect_drop, object_displacement, rotation_vector
from .runner import Scene, SceneResult, _poses_to_matrices, interpolate_trajectory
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


def _body_pose(body: int, cid: int) -> tuple[list[float], list[float]]:
    pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=cid)
    return list(pos), list(orn)


def _contact_row(c) -> list[float]:
    # object = body A, hand = body B; normal on B points into the object; friction on the
    # object is minus PyBullet's lateral friction (the runner's sign, see its docstring)
    return [*c[5], *c[7], c[8], c[9], -c[10], *c[11], -c[12], *c[13]]


def _simulate(scene: Scene, rod_id: int, traj: dict, max_force: float) -> dict:
    """Step the two-object scene (module docstring); records poses, joints and contacts."""
    hand, cid = scene.hand, scene.client
    body, joints = scene.pb_hand.body_id, scene.pb_hand.joint_indices
    dt = scene.time_step
    t, a = traj["t"], traj["a"]
    n_steps = max(int(round(float(t[-1]) / dt)), 1)
    sim_t = torch.arange(n_steps, dtype=torch.float64) * dt
    a_cmd = interpolate_trajectory(t, a, sim_t)
    q_cmd = a_cmd @ hand.coupling.mT + hand.coupling_offset
    bodies = [scene.object_id, rod_id]
    g = float(scene.gravity.norm())
    supports = []
    for b, (t0, dur) in zip([rod_id, scene.object_id], traj["releases"]):
        pos, orn = _body_pose(b, cid)
        c = p.createConstraint(b, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], pos,
                               childFrameOrientation=orn, physicsClientId=cid)
        f0 = 1e3 * max(g, 1.0) * float(p.getDynamicsInfo(b, -1, physicsClientId=cid)[0])
        p.changeConstraint(c, maxForce=f0, physicsClientId=cid)
        supports.append([c, f0, float(t0), float(dur)])
    n_q = hand.n_joints
    forces, zeros = [float(max_force)] * n_q, [0.0] * n_q
    kp, kv = [scene.position_gain] * n_q, [scene.velocity_gain] * n_q
    targets = q_cmd.tolist()
    follow = scene._followers if scene.coupling_mode == "follow" else []
    q_now = [s[0] for s in p.getJointStates(body, joints, physicsClientId=cid)]
    poses = np.empty((2, n_steps, 7))
    q_meas = np.empty((n_steps, n_q))
    rows = [[], []]
    steps = [[], []]
    links = [[], []]
    between = 0
    start, cpu_start = time.perf_counter(), time.process_time()
    for i in range(n_steps):
        tgt = list(targets[i])
        for j, m, _k, ratio, off_j, off_m in follow:  # rigid linkage to the measured master
            tgt[j] = ratio * (q_now[m] - off_m) + off_j
        p.setJointMotorControlArray(body, joints, p.POSITION_CONTROL, targetPositions=tgt,
                                    targetVelocities=zeros, forces=forces, positionGains=kp,
                                    velocityGains=kv, physicsClientId=cid)
        tc = i * dt
        for sup in supports:
            c, f0, t0, dur = sup
            if c is None or tc < t0:
                continue
            frac = 0.0 if dur == 0 else max(0.0, 1.0 - (tc - t0) / dur)
            if frac <= 0.0:
                p.removeConstraint(c, physicsClientId=cid)
                sup[0] = None
            else:
                p.changeConstraint(c, maxForce=f0 * frac ** 3, physicsClientId=cid)
        p.stepSimulation(physicsClientId=cid)
        for k, b in enumerate(bodies):
            pos, orn = _body_pose(b, cid)
            poses[k, i, :3], poses[k, i, 3:] = pos, orn
            raw = p.getContactPoints(bodyA=b, bodyB=body, physicsClientId=cid)
            rows[k].extend(_contact_row(c) for c in raw)
            steps[k].extend([i] * len(raw))
            links[k].extend(c[4] for c in raw)
        between += len(p.getContactPoints(bodyA=bodies[0], bodyB=bodies[1],
                                          physicsClientId=cid)) > 0
        q_now = [s[0] for s in p.getJointStates(body, joints, physicsClientId=cid)]
        q_meas[i] = q_now
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    for sup in supports:
        if sup[0] is not None:
            p.removeConstraint(sup[0], physicsClientId=cid)
    return {"wall_time": wall, "cpu_time": cpu, "times": sim_t + dt, "a_cmd": a_cmd,
            "q_cmd": q_cmd, "q": torch.as_tensor(q_meas),
            "poses": [_poses_to_matrices(poses[k]) for k in range(2)],
            "contacts": [(torch.tensor(rows[k], dtype=torch.float64).reshape(-1, 16),
                          torch.tensor(steps[k], dtype=torch.int64),
                          torch.tensor(links[k], dtype=torch.int64)) for k in range(2)],
            "steps_objects_touching": int(between)}


def _result(scene: Scene, sim: dict, k: int, traj: dict, mass: float, friction: float,
            commanded: dict | None) -> SceneResult:
    pose_w = sim["poses"][k]
    table, step, link = sim["contacts"][k]
    rel = traj["releases"][1 - k]
    res = SceneResult(
        hand_name=scene.hand.name, times=sim["times"], object_pose_world=pose_w,
        object_pose=torch.linalg.inv(scene.base_pose) @ pose_w, q=sim["q"],
        q_target=sim["q_cmd"], a_command=sim["a_cmd"], contact_table=table,
        contact_step=step, contact_link=link,
        link_names={i: n for n, i in scene.pb_hand.link_indices.items()},
        broken_away=torch.zeros(sim["q"].shape[0], scene.hand.n_actuators, dtype=torch.bool),
        base_pose=scene.base_pose.clone(), phases=dict(traj["phases"]),
        release_time=rel[0], release_end=rel[0] + rel[1], object_mass=mass, friction=friction,
        time_step=scene.time_step, hand=scene.hand, commanded_motion=commanded,
        wall_time=sim["wall_time"], cpu_time=sim["cpu_time"])
    res.info["gravity"] = scene.gravity.clone()
    return res


def _render(scene: Scene, rod_id: int, results: list[SceneResult], steps: Sequence[int],
            camera: dict | None) -> list[np.ndarray]:
    from hand_models.pybullet_io import render_png

    mid = 0.5 * (results[0].object_pose_world[0, :3, 3] + results[1].object_pose_world[0, :3, 3])
    cam = {"target": mid.tolist(), "distance": 0.22, "yaw": 60.0, "pitch": 25.0,
           "width": 480, "height": 360}
    cam.update(camera or {})
    state = p.saveState(physicsClientId=scene.client)
    images = []
    try:
        for i in steps:
            scene.set_state(results[0].q[i], results[0].object_pose_world[i])
            T = results[1].object_pose_world[i]
            x, y, z, w = _wxyz_to_xyzw(T[:3, :3])
            p.resetBasePositionAndOrientation(rod_id, T[:3, 3].tolist(), [x, y, z, w],
                                              physicsClientId=scene.client)
            images.append(render_png(scene.client, None, **cam)[0])
    finally:
        p.restoreState(stateId=state, physicsClientId=scene.client)
        p.removeState(state, physicsClientId=scene.client)
    return images


def _wxyz_to_xyzw(R: Tensor) -> list[float]:
    from hand_models.objects import _quaternion_wxyz

    w, x, y, z = _quaternion_wxyz(R.to(torch.float64)).tolist()
    return [x, y, z, w]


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
                  camera: dict | None = None) -> TaskOutcome:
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
                     seed=seed)

    if plan is None:
        plan = plan_executable_grasp(hand, sphere, "tripodal", make_scene,
                                     seeds=range(seed, seed + 16) if seeds is None else seeds,
                                     n_samples=n_samples)
    traj = priority_trajectory(hand, plan, first_close=first_close, angle=angle,
                               axis=None if axis is None else torch.as_tensor(axis,
                                                                             dtype=torch.float64),
                               t_move=t_move, t_hold=t_hold)
    with make_scene(plan.grasp.object) as scene:
        rod_w = rod.with_pose(scene.base_pose @ rod.pose)
        rod_id = rod_w.to_pybullet(scene.client, mass=rod_mass, friction=friction,
                                   rgba=(0.2, 0.4, 0.8, 1.0))
        q0 = hand.joints_from_actuators(traj["a"][0])
        depth, link, _ = scene.penetration(q0)
        p.performCollisionDetection(physicsClientId=scene.client)
        near = p.getClosestPoints(rod_id, scene.pb_hand.body_id, 0.0,
                                  physicsClientId=scene.client)
        gap = p.getClosestPoints(rod_id, scene.object_id, 0.002, physicsClientId=scene.client)
        d_rod = max([0.0] + [-c[8] for c in near])
        if max(depth, d_rod) > scene.spawn_tolerance or gap:
            raise ValueError(f"objects overlap at the start (sphere into hand {depth * 1e3:.1f} mm,"
                             f" rod into hand {d_rod * 1e3:.1f} mm, rod and sphere within 2 mm: "
                             f"{bool(gap)}); move the rod")
        sim = _simulate(scene, rod_id, traj, max_force)
        cm = {"rotation": traj["rotation"], "translation": torch.zeros(3, dtype=torch.float64),
              "window": traj["phases"]["rotate"][0:1] + traj["phases"]["final"][1:]}
        result = _result(scene, sim, 0, traj, object_mass, friction, cm)
        first = _result(scene, sim, 1, traj, rod_mass, friction, None)
        if snapshots is not None or gif is not None:
            from hand_models.pybullet_io import write_png

            from .media import save_gif

            if snapshots is not None:
                out = Path(snapshots)
                out.mkdir(parents=True, exist_ok=True)
                items = sorted(traj["phases"].items(), key=lambda kv: kv[1][0])
                labels = [f"{k:02d}_{n}" for k, (n, _) in enumerate(items)] + ["end"]
                st = [result.step_at(v[0]) for _, v in items] + [result.n_steps - 1]
                for lab, img in zip(labels, _render(scene, rod_id, [result, first], st, camera)):
                    result.snapshots[lab] = write_png(out / f"{lab}.png", img)
            if gif is not None:
                st = np.unique(np.linspace(0, result.n_steps - 1, 60).round().astype(int))
                result.gif = save_gif(_render(scene, rod_id, [result, first], st.tolist(),
                                              camera), gif, fps=10.0)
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
        "ik_residual": float(traj["ik_residual"].max())}
    thresholds = {"first_translation": ("<=", float(tolerance_translation)),
                  "first_rotation": ("<=", float(tolerance_rotation)),
                  "second_rotation_ratio": (">=", float(min_rotation_ratio)),
                  "held": ("==", True)}
    result.info.update(first=first, plan=plan, trajectory=traj,
                       steps_objects_touching=sim["steps_objects_touching"])
    return TaskOutcome("priority", result, criteria, thresholds, judge_criteria(criteria, thresholds))
